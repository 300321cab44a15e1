"""Seeding, errors and the vector API behave as documented."""

import gymnasium
import numpy as np
import pytest

import orla


def test_reset_with_a_seed_is_reproducible_and_unseeded_resets_follow_np_random():
    a, b = orla.make("pizza:pizzas=3"), orla.make("pizza:pizzas=3")
    first, _ = a.reset(seed=3)
    again, info = a.reset(seed=3)
    assert (first == again).all() and info["episode_seed"] == 3
    # Unseeded resets continue the seeded generator: the same sequence in both envs.
    b.reset(seed=3)
    seeds_a = [a.reset()[1]["episode_seed"] for _ in range(5)]
    seeds_b = [b.reset()[1]["episode_seed"] for _ in range(5)]
    assert seeds_a == seeds_b and len(set(seeds_a)) == 5


def test_bad_specs_and_actions_are_errors_that_name_the_problem():
    with pytest.raises(ValueError, match="unknown key `bals`"):
        orla.make("column-balls:bals=4")
    with pytest.raises(ValueError, match="unknown domain `colum-balls`"):
        orla.make("colum-balls")
    with pytest.raises(ValueError, match="bad value `9` for key `balls`"):
        gymnasium.make("orla/ColumnBalls-v0", balls=9)
    env = orla.make("column-balls")
    with pytest.raises(RuntimeError, match="call reset first"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 3 is out of range"):
        env.step(3)
    with pytest.raises(ValueError, match="action -1 is negative"):
        env.step(-1)
    with pytest.raises(TypeError, match="not an integer"):
        env.step(1.5)
    env.step(np.int64(2))  # numpy integers are actions


def test_an_ended_episode_must_be_reset():
    env = orla.make("navigation:max_steps=2")
    env.reset(seed=0)
    env.step(0)
    *_, truncated, _ = env.step(0)
    assert truncated
    with pytest.raises(RuntimeError, match="call reset first"):
        env.step(0)


def test_objects_lie_on_the_frame_where_the_sprites_are_drawn():
    env = orla.make("multitype-balls:green=2,red=2")
    obs, info = env.reset(seed=4)
    background = obs[0, 0]
    objects = info["objects"]
    assert list(objects["type"]).count(0) == 1 and len(objects["type"]) == 5
    for (x, y) in objects["center"].astype(int):
        assert (obs[min(y, 47), min(x, 47)] != background).any()


def test_vector_refuses_mismatched_instances_and_bad_action_batches_without_moving():
    with pytest.raises(ValueError, match="cannot share a vector"):
        orla.OrlaVectorEnv(specs=["column-balls", "column-balls:width=64"])
    vec = orla.make_vec("column-balls:balls=2", 3)
    with pytest.raises(RuntimeError, match="before reset"):
        vec.step(np.zeros(3, dtype=np.int64))
    before, _ = vec.reset(seed=0)
    before = before.copy()
    for bad in (np.array([0, 1]), np.array([0, 1, 3]), np.array([0.0, 1.0, 2.0])):
        with pytest.raises(ValueError):
            vec.step(bad)
    # A refused batch moved nothing: the next good step equals a fresh vector's first step.
    fresh = orla.make_vec("column-balls:balls=2", 3)
    fresh.reset(seed=0)
    np.testing.assert_array_equal(vec.step(np.array([0, 1, 2]))[0], fresh.step(np.array([0, 1, 2]))[0])


def test_make_vec_through_gymnasium_builds_the_rust_vector():
    envs = gymnasium.make_vec("orla/DiagonalBalls-v0", num_envs=4, balls=3)
    assert isinstance(envs.unwrapped, orla.OrlaVectorEnv)
    obs, info = envs.reset(seed=9)
    assert obs.shape == (4, 48, 48, 3) and list(info["episode_seed"]) == [9, 10, 11, 12]
    obs, rewards, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert rewards.shape == (4,) and terminated.dtype == bool and truncated.dtype == bool
    single = orla.make("diagonal-balls:balls=3")
    np.testing.assert_array_equal(single.reset(seed=11)[0], envs.reset(seed=9)[0][2])
