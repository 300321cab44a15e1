"""External environments: orla's preprocessing (``orla.atari``) on a scripted source, and any
Gymnasium environment as an orla instance through ``orla.envserver`` (the toy environment of
``toy_env.py``): the same episode in-process and through the orla binary, failures named, and a
training run on it. The Atari families are tested in ``test_atari.py``."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from orla import canonical_spec
from orla.atari import Preprocess, resize_indices
from orla.envserver import build, parse_spec

TESTS = pathlib.Path(__file__).resolve().parent
TOY = "gym:toy_env:Toy-v0,height=32,width=32"


class Scripted:
    """A source whose frame at step t is filled with t, reward t, lives dropping at given steps."""

    action_names = ["noop", "go"]
    type_names = ["thing"]
    agent_type = 0

    def __init__(self, life_lost_at=(), game_over_at=1000, size=(20, 30)):
        self.size, self.life_lost_at, self.game_over_at = size, life_lost_at, game_over_at
        self.t, self.resets, self.actions = 0, 0, []
        self.lives_left = len(life_lost_at) + 1

    def reset(self, seed):
        self.t, self.resets = 0, self.resets + 1
        self.lives_left = len(self.life_lost_at) + 1
        return self._frame()

    def step(self, action):
        self.t += 1
        self.actions.append(action)
        if self.t in self.life_lost_at:
            self.lives_left -= 1
        return self._frame(), float(self.t), self.t >= self.game_over_at, False

    def _frame(self):
        frame = np.zeros(self.size + (3,), np.uint8)
        frame[:, :, 0] = self.t % 256
        frame[0, 0, 1] = (self.t * 7) % 256  # differs between consecutive frames
        return frame

    def objects(self):
        return [(0, 3.0, 2.0, 6.0, 4.0)]

    def lives(self):
        return self.lives_left


def test_frame_skip_sums_rewards_and_maxes_the_last_two_frames():
    src = Scripted()
    env = Preprocess(src, width=30, height=20, frameskip=4)
    env.reset(0)
    frame, _, reward, terminated, truncated = env.step(1)
    assert reward == 1 + 2 + 3 + 4 and src.actions == [1, 1, 1, 1]
    assert frame[5, 5, 0] == 4, "the max of frames 3 and 4"
    assert frame[0, 0, 1] == max(3 * 7, 4 * 7), "pixel-wise max, not the last frame"
    assert not terminated and not truncated


def test_no_op_starts_are_drawn_from_the_seed():
    def noops(seed):
        src = Scripted()
        Preprocess(src, 30, 20, noop_max=30).reset(seed)
        return len(src.actions), set(src.actions)

    counts = {noops(s)[0] for s in range(20)}
    assert noops(5) == noops(5), "the same seed, the same start"
    assert all(1 <= c <= 30 for c in counts) and len(counts) > 5
    assert noops(3)[1] == {0}, "no-ops only"


def test_episodic_life_ends_on_a_lost_life_and_continues_the_game():
    src = Scripted(life_lost_at=(2,), game_over_at=5)
    env = Preprocess(src, 30, 20, episodic_life=True)
    env.reset(0)
    assert env.step(1)[3] is False
    assert env.step(1)[3] is True, "life lost: terminated"
    env.reset(1)
    assert src.resets == 1 and src.t == 3, "continued with a no-op step, not reset"
    env.step(1)
    assert env.step(1)[3] is True, "game over"
    env.reset(2)
    assert src.resets == 2, "a game over resets the emulator"


def test_the_step_limit_truncates():
    env = Preprocess(Scripted(), 30, 20, max_steps=3)
    env.reset(0)
    flags = [env.step(1)[3:] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


def test_resizing_is_nearest_on_pixel_centres_and_scales_boxes():
    assert resize_indices(210, 128).max() == 209 and resize_indices(160, 96)[:3].tolist() == [0, 2, 4]
    assert resize_indices(4, 8).tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    env = Preprocess(Scripted(size=(20, 30)), width=15, height=10)
    frame, objects = env.reset(0)
    assert frame.shape == (10, 15, 3) and frame.dtype == np.uint8
    assert objects == [(0, 1.5, 1.0, 4.5, 3.0)]


def test_specs_fill_in_the_family_defaults():
    family, env_id, p = parse_spec("hackatari:Pong,best_return=21,modifs=lazy_enemy+up_drift")
    assert (family, env_id, p["modifs"], p["frameskip"], p["width"]) == ("hackatari", "Pong", "lazy_enemy+up_drift", "4", "96")
    assert "best_return" not in p, "orla's key, not the environment's"
    with pytest.raises(ValueError, match="not an external family"):
        parse_spec("column-balls:balls=2")


@pytest.fixture()
def server_env(monkeypatch):
    """The environment variables orla needs to start this Python's servers with the toy env."""
    env = dict(os.environ)
    env["ORLA_PYTHON"] = sys.executable
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    monkeypatch.syspath_prepend(str(TESTS))
    return env


def orla_trace(orla_bin, env, spec, seed, actions):
    return subprocess.run(
        [str(orla_bin), "envs", "trace", "--env", spec, "--seed", str(seed), "--actions", ",".join(map(str, actions))],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def test_a_gymnasium_env_through_orla_equals_it_in_process(orla_bin, server_env):
    actions = [1] * 12 + [0] * 40
    out = orla_trace(orla_bin, server_env, TOY, 3, actions)
    assert out.returncode == 0, out.stderr
    rust = [json.loads(line) for line in out.stdout.splitlines()]

    env = build(TOY)
    frame, _ = env.reset(3)
    assert bytes.fromhex(rust[0]["frame"]) == frame.tobytes()
    rewards = []
    for action, expected in zip(actions, rust[1:]):
        frame, _, reward, terminated, truncated = env.step(action)
        assert bytes.fromhex(expected["frame"]) == frame.tobytes()
        assert (expected["reward"], expected["terminated"], expected["truncated"]) == (reward, terminated, truncated)
        rewards.append(reward)
    assert rust[-1]["terminated"], "the episode reached a wall"
    assert 1.0 in rewards or -1.0 in rewards, "the comparison saw a reward"


@pytest.mark.parametrize(
    "env_id, needle",
    [
        ("toy_env:ToyCrash-v0", "RuntimeError: toy environment crashed on purpose at step 3"),
        ("toy_env:ToyExit-v0", "exited with exit status: 7"),
        ("toy_env:NoSuchToy-v0", "could not start external environment"),
    ],
)
def test_a_failing_server_is_an_error_that_names_it(orla_bin, server_env, env_id, needle):
    out = orla_trace(orla_bin, server_env, f"gym:{env_id},height=32,width=32", 0, [1] * 6)
    assert out.returncode != 0
    assert needle in out.stderr and "orla.envserver" in out.stderr, out.stderr


def test_the_extractor_refuses_a_game_that_lists_no_objects(orla_bin, server_env, tmp_path):
    out = subprocess.run(
        [str(orla_bin), "extractor", "collect", "--train", TOY, "--root", str(tmp_path / "x")],
        capture_output=True, text=True, env=server_env, timeout=120,
    )
    assert out.returncode != 0
    assert "names no object types" in out.stderr, out.stderr
    assert not (tmp_path / "x" / "data" / "dataset.json").exists()


def toy_config(tmp_path, name, train, test, frames):
    """A CNN-DQN run of ``frames`` frames on the toy instances, evaluated at the middle and end."""
    config = tmp_path / f"{name}.toml"
    config.write_text(
        f"""
[run]
name = "{name}"
seed = 0
out_dir = "{tmp_path}"
[env]
domain = "gym"
train = {json.dumps(train)}
test = {json.dumps(test)}
[method]
kind = "cnn"
algo = "dqn"
[train]
frames = {frames}
eval_every = {frames // 2}
eval_episodes = 2
baseline_episodes = 2
[dqn]
learning_starts = 100
"""
    )
    return config


@pytest.mark.parametrize("mode", [["--serial"], []], ids=["serial", "distributed"])
def test_training_on_a_gymnasium_env(orla_bin, server_env, tmp_path, mode):
    config = toy_config(tmp_path, "toy-cnn-dqn", [f"{TOY},best_return=1"], [f"{TOY},best_return=1,frameskip=2"], 600)
    out = subprocess.run(
        # Distributed: the in-process cluster, each actor and the eval actor with its own server.
        [str(orla_bin), "train", "--config", str(config), *mode, "--threads", "1"],
        capture_output=True,
        text=True,
        env=server_env,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    records = [json.loads(line) for line in (tmp_path / "toy-cnn-dqn" / "eval.jsonl").read_text().splitlines()]
    expected = {canonical_spec(f"{TOY},best_return=1"), canonical_spec(f"{TOY},best_return=1,frameskip=2")}
    assert {r["env"] for r in records} == expected
    assert all(r["frames"] > 0 and r["oracle"] == 1.0 for r in records)


# An actor's server that dies (exit status 9) after 450 steps: the baselines and evaluations of
# 2 episodes of at most 200 steps each stay below that, the actor's 1,200 frames do not.
DIES = "gym:toy_env:ToyDies-v0,best_return=1"
TOY_TEST = "gym:toy_env:Toy-v0,best_return=1"


def test_an_actor_whose_server_dies_ends_a_one_process_run_with_an_error_that_names_it(orla_bin, server_env, tmp_path):
    config = toy_config(tmp_path, "toy-dies", [DIES], [TOY_TEST], 1200)
    out = subprocess.run(
        [str(orla_bin), "train", "--config", str(config), "--threads", "1"],
        capture_output=True, text=True, env=server_env, timeout=300,
    )
    assert out.returncode != 0
    assert "every training actor failed" in out.stderr, out.stderr[-3000:]
    assert DIES in out.stderr and "orla.envserver" in out.stderr and "exit status: 9" in out.stderr, out.stderr[-3000:]


def test_an_actor_process_whose_server_dies_is_restarted_and_the_run_finishes(orla_bin, server_env, tmp_path):
    config = toy_config(tmp_path, "toy-dies", [DIES], [TOY_TEST], 1200)
    run_dir = tmp_path / "launched"
    launch = TESTS.parents[1] / "deploy" / "launch.sh"
    out = subprocess.run(
        [str(launch), str(config), "--run-dir", str(run_dir)],
        capture_output=True, text=True, env={**server_env, "ORLA": str(orla_bin)}, timeout=400,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    restarts = (run_dir / "logs" / "launch.log").read_text()
    assert "actor 0 exited with status 1: restart 1" in restarts, restarts
    actor_log = (run_dir / "logs" / "actor-0.log").read_text()
    assert "exit status: 9" in actor_log and DIES in actor_log, actor_log[-3000:]
    records = [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines()]
    assert max(r["frames"] for r in records) >= 1200, records
    assert {r["env"] for r in records if r["frames"] >= 1200} == {canonical_spec(DIES), canonical_spec(TOY_TEST)}
