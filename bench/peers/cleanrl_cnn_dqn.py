"""A CleanRL-style PyTorch DQN over orla's Column-Balls pixels: the peer of `orla train` with
configs/column-balls/cnn-dqn.toml, for frames/s side by side.

Written the way CleanRL's `dqn_atari.py` is (one file, a Gymnasium vector env, a replay buffer,
ε-greedy acting on the vector, an update every `train_frequency` steps, a hard target copy), but
with orla's hyperparameters, so that both do the same work per frame. Where CleanRL's defaults
differ they are noted (`CLEANRL`); they would change what is learnt, not the cost of a frame,
except the network, which is orla's (Nature CNN with a dueling head; stride 2 first on 48×48
frames, see models/src/cnn.rs).

    python bench/peers/cleanrl_cnn_dqn.py --frames 40000 --threads 2

The environments are orla's own, through the Python package (`orla.OrlaVectorEnv` over the three
training instances, stepped in Rust); frames/s counts instance steps, as `orla train` does. It
prints one JSON object: frames, seconds, frames/s, updates, updates/s, and the episodes' mean
return, so a run can be checked for learning as well as for speed.
"""

from __future__ import annotations

import argparse
import json
import random
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import orla

# orla's [dqn] defaults and cnn-dqn.toml, beside CleanRL dqn_atari.py's where they differ.
LR = 2.5e-4  # CLEANRL: 1e-4
GAMMA = 0.99
BATCH = 32
BUFFER = 50_000  # per instance in orla (150k for three); here one buffer of 50k (memory only)
LEARNING_STARTS = 2_000  # CLEANRL: 80_000
TRAIN_EVERY = 4  # CLEANRL: train_frequency 4
TARGET_SYNC = 1_000  # updates; CLEANRL: target_network_frequency 1000 steps, tau 1
EPS_START, EPS_DECAY, EPS_MIN = 1.0, 0.01, 0.05  # per episode; CLEANRL: linear 1 -> 0.01 over 10% of steps
GRAD_CLIP = 10.0  # CLEANRL: none
HUBER = 1.0  # CLEANRL: mse_loss
N_STEP = 3  # CLEANRL: 1 (and no double or dueling Q)
STACK = 4  # CLEANRL: FrameStack 4 of 84x84 grey; here 4 RGB 48x48 frames, 12 channels


class DuelingNatureCnn(nn.Module):
    """orla's CNN (models/src/cnn.rs): convs 32/8/2, 64/4/2, 64/3/1, fc 512, dueling MLPs of 128."""

    def __init__(self, channels: int, size: int, actions: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(channels, 32, 8, stride=2 if size < 84 else 4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, channels, size, size)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, 512), nn.ReLU())
        self.value = nn.Sequential(nn.Linear(512, 128), nn.LeakyReLU(0.01), nn.Linear(128, 1))
        self.advantage = nn.Sequential(nn.Linear(512, 128), nn.LeakyReLU(0.01), nn.Linear(128, actions))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.fc(self.conv(x.float() / 255.0))
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


class ReplayBuffer:
    """n-step transitions of stacked uint8 frames in preallocated numpy arrays (what SB3's
    ReplayBuffer, which CleanRL uses, does for 1-step ones)."""

    def __init__(self, size: int, shape: tuple[int, ...]) -> None:
        self.obs = np.zeros((size, *shape), np.uint8)
        self.next_obs = np.zeros((size, *shape), np.uint8)
        self.actions = np.zeros(size, np.int64)
        self.returns = np.zeros(size, np.float32)
        self.discounts = np.zeros(size, np.float32)
        self.size, self.pos, self.full = size, 0, False

    def add(self, obs, action, ret, discount, next_obs) -> None:
        i = self.pos
        self.obs[i], self.actions[i], self.returns[i], self.discounts[i], self.next_obs[i] = obs, action, ret, discount, next_obs
        self.pos = (self.pos + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, batch: int):
        idx = np.random.randint(0, self.size if self.full else self.pos, size=batch)
        return (
            torch.from_numpy(self.obs[idx]),
            torch.from_numpy(self.actions[idx]),
            torch.from_numpy(self.returns[idx]),
            torch.from_numpy(self.discounts[idx]),
            torch.from_numpy(self.next_obs[idx]),
        )


def to_chw(stack: np.ndarray) -> np.ndarray:
    """(N, STACK, H, W, 3) frames as (N, STACK*3, H, W), the channel order orla's CNN reads."""
    n, s, h, w, c = stack.shape
    return stack.transpose(0, 1, 4, 2, 3).reshape(n, s * c, h, w)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=40_000, help="instance steps in all")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eps-start", type=float, default=EPS_START, help="initial ε (0.05: the steady state, a forward every step)")
    p.add_argument("--window-from", type=int, default=4_000, help="frames/s is measured from this frame to the end")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)

    envs = orla.OrlaVectorEnv(specs=orla.train_suite("column-balls"))
    n, (h, w, _) = envs.num_envs, envs.single_observation_space.shape
    actions_n = int(envs.single_action_space.n)
    q = DuelingNatureCnn(STACK * 3, h, actions_n)
    target = DuelingNatureCnn(STACK * 3, h, actions_n)
    target.load_state_dict(q.state_dict())
    optimizer = torch.optim.Adam(q.parameters(), lr=LR)
    buffer = ReplayBuffer(BUFFER, (STACK * 3, h, w))

    obs, _ = envs.reset(seed=args.seed)
    stack = np.repeat(obs[:, None], STACK, axis=1)
    pending: list[list[tuple[np.ndarray, int, float]]] = [[] for _ in range(n)]
    restarting = np.zeros(n, bool)
    episode_returns, current = [], np.zeros(n)
    eps, frames, updates, since_update = args.eps_start, 0, 0, 0
    start = time.perf_counter()
    window = None  # (time, frames, updates) when the measured window opened
    while frames < args.frames:
        if window is None and frames >= args.window_from:
            window = (time.perf_counter(), frames, updates)
        state = to_chw(stack)
        if random.random() < eps:
            actions = np.random.randint(0, actions_n, size=n)
        else:
            with torch.no_grad():
                actions = q(torch.from_numpy(state)).argmax(dim=1).numpy()
        obs, rewards, terminated, truncated, _ = envs.step(actions)
        for i in range(n):
            if restarting[i]:  # NEXT_STEP autoreset: this step only reset instance i
                stack[i] = obs[i]
                restarting[i] = False
                continue
            frames += 1
            since_update += frames > LEARNING_STARTS
            stack[i] = np.roll(stack[i], -1, axis=0)
            stack[i, -1] = obs[i]
            current[i] += rewards[i]
            pending[i].append((state[i], int(actions[i]), float(rewards[i])))
            done = terminated[i] or truncated[i]
            next_state = to_chw(stack[i : i + 1])[0]
            # Emit n-step transitions: full windows, and every tail at an episode's end.
            while len(pending[i]) >= N_STEP or (done and pending[i]):
                ret = sum(r * GAMMA**k for k, (_, _, r) in enumerate(pending[i][:N_STEP]))
                steps = min(N_STEP, len(pending[i]))
                discount = 0.0 if terminated[i] and len(pending[i]) <= N_STEP else GAMMA**steps
                s0, a0, _ = pending[i].pop(0)
                buffer.add(s0, a0, ret, discount, next_state)
                if not done:
                    break
            if done:
                episode_returns.append(current[i])
                current[i] = 0.0
                eps = max(EPS_MIN, eps - EPS_DECAY)
                restarting[i] = True
        while frames >= LEARNING_STARTS and since_update >= TRAIN_EVERY:
            since_update -= TRAIN_EVERY
            s, a, ret, disc, s_next = buffer.sample(BATCH)
            with torch.no_grad():
                best = q(s_next).argmax(dim=1, keepdim=True)  # double DQN
                y = ret + disc * target(s_next).gather(1, best).squeeze(1)
            loss = F.huber_loss(q(s).gather(1, a[:, None]).squeeze(1), y, delta=HUBER)
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(q.parameters(), GRAD_CLIP)
            optimizer.step()
            updates += 1
            if updates % TARGET_SYNC == 0:
                target.load_state_dict(q.state_dict())
    end = time.perf_counter()
    seconds = end - start
    w_time, w_frames, w_updates = window if window else (start, 0, 0)
    print(
        json.dumps(
            {
                "peer": "cleanrl-style cnn-dqn (torch)",
                "torch": torch.__version__,
                "threads": args.threads,
                "frames": frames,
                "seconds": round(seconds, 2),
                "frames_per_s": round(frames / seconds, 1),
                "updates": updates,
                "updates_per_s": round(updates / seconds, 1),
                "window_from": w_frames,
                "window_frames_per_s": round((frames - w_frames) / (end - w_time), 1),
                "window_updates_per_s": round((updates - w_updates) / (end - w_time), 1),
                "episodes": len(episode_returns),
                "mean_return_last_10": float(np.mean(episode_returns[-10:])) if episode_returns else None,
            }
        )
    )


if __name__ == "__main__":
    main()
