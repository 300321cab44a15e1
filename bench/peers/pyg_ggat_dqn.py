"""A PyTorch Geometric DQN over orla's Column-Balls gold objects: the peer of `orla train` with
configs/column-balls/ggat-dqn.toml (G-GAT), for frames/s side by side.

The loop has the structure of CleanRL's `dqn.py` (one file, a Gymnasium vector env, a replay
buffer, ε-greedy acting on the vector, an update every `train_frequency` steps, a hard target
copy), with orla's hyperparameters. The network is written the way a PyG user writes it:
`GATConv` layers over each state's complete graph (`add_self_loops=True`), ELU, `global_max_pool`,
a dueling head; states are `torch_geometric.data.Data` graphs in the replay buffer and a sampled
batch is `Batch.from_data_list`. That is what orla's G-GAT computes (models/src/gat.rs holds its
semantics to PyG's `GATConv`), so both do the same work per frame.

    python bench/peers/pyg_ggat_dqn.py --frames 40000 --threads 2

The node features are orla's (envs/src/symbolic.rs): `[x, y, dx, dy, θ, x − x_a, y − y_a,
one-hot(type)]`, positions over the frame size, velocities against the nearest object of the same
type in the previous frame, times 10. The environments are orla's own, through the Python package
(`orla.OrlaVectorEnv` over the three training instances, stepped in Rust; its gold objects read with
`objects(i)`); frames/s counts instance steps, as `orla train` does. It prints one JSON object:
frames, seconds, frames/s, updates, updates/s, and the episodes' mean return.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch_geometric
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GATConv, global_max_pool

import orla

# orla's [dqn] and [model] defaults and ggat-dqn.toml, beside CleanRL dqn.py's where they differ.
LR = 2.5e-4  # CLEANRL: 2.5e-4
GAMMA = 0.99
BATCH = 32  # CLEANRL: 128
BUFFER = 100_000  # per instance in orla; here one buffer (memory only)
LEARNING_STARTS = 2_000  # CLEANRL: 10_000
TRAIN_EVERY = 4  # CLEANRL: train_frequency 10
TARGET_SYNC = 1_000  # updates; CLEANRL: target_network_frequency 500 steps, tau 1
EPS_START, EPS_DECAY, EPS_MIN = 1.0, 0.01, 0.05  # per episode; CLEANRL: linear over half the steps
GRAD_CLIP = 10.0  # CLEANRL: none
HUBER = 1.0  # CLEANRL: mse_loss
N_STEP = 3  # CLEANRL: 1 (and no double or dueling Q)
HIDDEN, HEADS = 128, 4  # orla's [model]: two GAT layers of 4 concatenated heads of 32
VELOCITY_SCALE = 10.0


class GatDuelingDqn(nn.Module):
    """orla's G-GAT (models/src/gat_models.rs): two GATConv layers, ELU, max-pool, dueling MLPs."""

    def __init__(self, features: int, actions: int) -> None:
        super().__init__()
        self.gat0 = GATConv(features, HIDDEN // HEADS, heads=HEADS, concat=True, add_self_loops=True)
        self.gat1 = GATConv(HIDDEN, HIDDEN // HEADS, heads=HEADS, concat=True, add_self_loops=True)
        self.value = nn.Sequential(nn.Linear(HIDDEN, 128), nn.LeakyReLU(0.01), nn.Linear(128, 1))
        self.advantage = nn.Sequential(nn.Linear(HIDDEN, 128), nn.LeakyReLU(0.01), nn.Linear(128, actions))

    def forward(self, batch: Batch) -> torch.Tensor:
        h = F.elu(self.gat0(batch.x, batch.edge_index))
        h = F.elu(self.gat1(h, batch.edge_index))
        g = global_max_pool(h, batch.batch)
        a = self.advantage(g)
        return self.value(g) + a - a.mean(dim=1, keepdim=True)


_EDGES: dict[int, torch.Tensor] = {}


def complete_edges(n: int) -> torch.Tensor:
    """The complete directed graph on `n` nodes without self loops (GATConv adds them)."""
    if n not in _EDGES:
        src, dst = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        keep = src != dst
        _EDGES[n] = torch.from_numpy(np.stack([src[keep], dst[keep]]).astype(np.int64))
    return _EDGES[n]


class GraphBuilder:
    """orla's node features for one instance, remembering the previous frame's objects."""

    def __init__(self, num_types: int, agent_type: int, size: tuple[int, int]) -> None:
        self.num_types, self.agent_type = num_types, agent_type
        self.scale = np.array([size[1], size[0]], np.float32)  # (width, height)
        self.prev: dict | None = None

    def reset(self) -> None:
        self.prev = None

    def build(self, objects: dict) -> Data:
        types, pos = objects["type"], objects["center"] / self.scale
        n = len(types)
        x = np.zeros((n, 7 + self.num_types), np.float32)
        x[:, 0:2] = pos
        if self.prev is not None:
            for i in range(n):
                same = self.prev["type"] == types[i]
                if same.any():
                    prev = self.prev["pos"][same]
                    p = prev[np.argmin(((prev - pos[i]) ** 2).sum(axis=1))]
                    dx, dy = (pos[i] - p) * VELOCITY_SCALE
                    x[i, 2:5] = dx, dy, math.atan2(dy, dx)
        agent = np.flatnonzero(types == self.agent_type)
        if agent.size:
            x[:, 5:7] = pos - pos[agent[0]]
        x[np.arange(n), 7 + np.minimum(types, self.num_types - 1)] = 1.0
        self.prev = {"type": types, "pos": pos}
        return Data(x=torch.from_numpy(x), edge_index=complete_edges(n))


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
    info = orla.domain_info("column-balls")
    n, (h, w, _) = envs.num_envs, envs.single_observation_space.shape
    actions_n = int(envs.single_action_space.n)
    num_types = len(info["types"])
    builders = [GraphBuilder(num_types, info["agent_type"], (h, w)) for _ in range(n)]
    q = GatDuelingDqn(7 + num_types, actions_n)
    target = GatDuelingDqn(7 + num_types, actions_n)
    target.load_state_dict(q.state_dict())
    optimizer = torch.optim.Adam(q.parameters(), lr=LR)
    buffer: list[tuple[Data, int, float, float, Data]] = []
    buffer_pos = 0

    envs.reset(seed=args.seed)
    states = [builders[i].build(envs.objects(i)) for i in range(n)]
    pending: list[list[tuple[Data, int, float]]] = [[] for _ in range(n)]
    restarting = np.zeros(n, bool)
    episode_returns, current = [], np.zeros(n)
    eps, frames, updates, since_update = args.eps_start, 0, 0, 0
    start = time.perf_counter()
    window = None  # (time, frames, updates) when the measured window opened
    while frames < args.frames:
        if window is None and frames >= args.window_from:
            window = (time.perf_counter(), frames, updates)
        if random.random() < eps:
            actions = np.random.randint(0, actions_n, size=n)
        else:
            with torch.no_grad():
                actions = q(Batch.from_data_list(states)).argmax(dim=1).numpy()
        _, rewards, terminated, truncated, _ = envs.step(actions)
        for i in range(n):
            if restarting[i]:  # NEXT_STEP autoreset: this step only reset instance i
                builders[i].reset()
                states[i] = builders[i].build(envs.objects(i))
                restarting[i] = False
                continue
            frames += 1
            since_update += frames > LEARNING_STARTS
            next_state = builders[i].build(envs.objects(i))
            current[i] += rewards[i]
            pending[i].append((states[i], int(actions[i]), float(rewards[i])))
            states[i] = next_state
            done = terminated[i] or truncated[i]
            # Emit n-step transitions: full windows, and every tail at an episode's end.
            while len(pending[i]) >= N_STEP or (done and pending[i]):
                ret = sum(r * GAMMA**k for k, (_, _, r) in enumerate(pending[i][:N_STEP]))
                steps = min(N_STEP, len(pending[i]))
                discount = 0.0 if terminated[i] and len(pending[i]) <= N_STEP else GAMMA**steps
                s0, a0, _ = pending[i].pop(0)
                if len(buffer) < BUFFER:
                    buffer.append((s0, a0, ret, discount, next_state))
                else:
                    buffer[buffer_pos] = (s0, a0, ret, discount, next_state)
                buffer_pos = (buffer_pos + 1) % BUFFER
                if not done:
                    break
            if done:
                episode_returns.append(current[i])
                current[i] = 0.0
                eps = max(EPS_MIN, eps - EPS_DECAY)
                restarting[i] = True
        while frames >= LEARNING_STARTS and since_update >= TRAIN_EVERY:
            since_update -= TRAIN_EVERY
            sample = [buffer[j] for j in np.random.randint(0, len(buffer), size=BATCH)]
            s = Batch.from_data_list([t[0] for t in sample])
            s_next = Batch.from_data_list([t[4] for t in sample])
            a = torch.tensor([t[1] for t in sample])
            ret = torch.tensor([t[2] for t in sample], dtype=torch.float32)
            disc = torch.tensor([t[3] for t in sample], dtype=torch.float32)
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
                "peer": "cleanrl-style ggat-dqn (torch_geometric)",
                "torch": torch.__version__,
                "torch_geometric": torch_geometric.__version__,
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
