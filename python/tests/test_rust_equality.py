"""Frames, rewards, flags and gold objects through Python equal the Rust environment's
(`orla envs trace`) for the same seed and actions, single and vector, across episode restarts."""

import zlib

import numpy as np
import pytest

import orla

INSTANCES = sorted({s for d in orla.domains() for s in orla.train_suite(d) + orla.test_suite(d)})
MASK64 = (1 << 64) - 1


def splitmix64_successor(seed: int) -> int:
    """The vector env's documented next episode seed, computed independently of the Rust code."""
    z = (seed + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def frame_of(line: dict, shape) -> np.ndarray:
    return np.frombuffer(bytes.fromhex(line["frame"]), np.uint8).reshape(shape)


def objects_of(line: dict) -> np.ndarray:
    return np.array(line["objects"], dtype=np.float64).reshape(-1, 7)


def as_rows(objects: dict) -> np.ndarray:
    return np.column_stack([objects["type"], objects["center"], objects["bbox"]]).astype(np.float64).reshape(-1, 7)


@pytest.mark.parametrize("spec", INSTANCES)
def test_single_env_equals_the_rust_episode(spec, trace):
    env = orla.make(spec)
    rng = np.random.default_rng(zlib.crc32(spec.encode()))
    seed = int(rng.integers(0, 2**63))
    actions = [int(a) for a in rng.integers(0, env.action_space.n, size=80)]
    rust = trace(spec, seed, actions)
    assert rust[0]["spec"] == env.orla_spec

    obs, info = env.reset(seed=seed)
    np.testing.assert_array_equal(obs, frame_of(rust[0], obs.shape))
    np.testing.assert_array_equal(as_rows(info["objects"]), objects_of(rust[0]))
    for action, expected in zip(actions, rust[1:]):
        obs, reward, terminated, truncated, info = env.step(action)
        assert (reward, terminated, truncated) == (expected["reward"], expected["terminated"], expected["truncated"])
        np.testing.assert_array_equal(obs, frame_of(expected, obs.shape))
        np.testing.assert_array_equal(as_rows(info["objects"]), objects_of(expected))
    assert len(rust) == 1 + min(len(actions), len(rust) - 1)


def test_rewards_are_compared_on_steps_that_have_them(trace):
    # The equality above must see nonzero rewards somewhere, or it compares zeros only.
    spec = "column-balls:balls=3"
    env = orla.make(spec)
    env.reset(seed=11)
    actions = []
    for _ in range(400):
        actions.append(env.oracle_action())
        if env.step(actions[-1])[1] != 0:
            break
    rewards = [line["reward"] for line in trace(spec, 11, actions)[1:]]
    assert any(r != 0 for r in rewards)
    env.reset(seed=11)
    assert [env.step(a)[1] for a in actions] == rewards


def test_vector_env_equals_the_rust_episodes_across_restarts(trace):
    # Short episodes, so every instance restarts within the test; the three training instances.
    specs = [f"column-balls:balls={b},max_steps=6" for b in (1, 2, 3)]
    vec = orla.OrlaVectorEnv(specs=specs)
    rng = np.random.default_rng(7)
    steps = 20
    actions = rng.integers(0, 3, size=(steps, len(specs)))
    obs, info = vec.reset(seed=100)
    frames = [obs.copy()]
    rewards, flags, seeds = [], [], [list(info["episode_seed"])]
    for a in actions:
        obs, r, te, tr, _ = vec.step(a)
        frames.append(obs.copy())
        rewards.append(r)
        flags.append(te | tr)
        seeds.append(vec.episode_seeds)
    shape = frames[0][0].shape
    for i, spec in enumerate(specs):
        # Instance i's episodes: frames[start] opens one, step t (1-based) gives frames[t]; the
        # step after the one that ended it restarts the instance with the successor seed.
        start, seed = 0, 100 + i
        while True:
            episode_actions, t, ended = [], start, False
            while t < steps and not ended:
                t += 1
                episode_actions.append(int(actions[t - 1][i]))
                ended = bool(flags[t - 1][i])
            rust = trace(spec, seed, episode_actions)
            assert len(rust) == 1 + len(episode_actions)
            np.testing.assert_array_equal(frames[start][i], frame_of(rust[0], shape))
            for k, line in enumerate(rust[1:]):
                np.testing.assert_array_equal(frames[start + 1 + k][i], frame_of(line, shape))
                assert rewards[start + k][i] == line["reward"]
                assert flags[start + k][i] == (line["terminated"] or line["truncated"])
            if not ended or t == steps:
                break
            assert rewards[t][i] == 0.0 and not flags[t][i], "the restart step returns reward 0, no flag"
            seed = splitmix64_successor(seed)
            assert seeds[t + 1][i] == seed
            start = t + 1
    assert sum(f.sum() for f in flags) >= 6, "every instance ended at least twice"
