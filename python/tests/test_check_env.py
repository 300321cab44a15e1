"""Gymnasium's own environment checker passes on every domain, warning-free."""

import warnings

import gymnasium
import pytest
from gymnasium.utils.env_checker import check_env

import orla

INSTANCES = sorted({s for d in orla.domains() for s in orla.train_suite(d) + orla.test_suite(d)})


@pytest.mark.parametrize("spec", INSTANCES)
def test_check_env_passes_without_warnings_on_every_train_and_test_instance(spec):
    # Through gymnasium.make (its id and keywords), so the checker also tries the render modes.
    domain, _, rest = spec.partition(":")
    params = dict(kv.split("=", 1) for kv in rest.split(",") if kv)
    env = gymnasium.make(orla.GYM_IDS[domain], render_mode="rgb_array", **params)
    assert env.unwrapped.orla_spec == spec
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("name", orla.domains())
def test_every_domain_has_a_gymnasium_id(name):
    env = gymnasium.make(orla.GYM_IDS[name], render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    assert env.unwrapped.orla_spec == name
    obs, info = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape and obs.dtype == "uint8"
    assert env.render().shape == obs.shape


def test_kwargs_name_the_same_instance_as_the_spec_string():
    env = gymnasium.make("orla/ColumnBalls-v0", balls=4, columns="random")
    assert env.unwrapped.orla_spec == "column-balls:balls=4,columns=random"
    nav = gymnasium.make("orla/Navigation-v0", goal=(3, 7))
    assert nav.unwrapped.orla_spec == "navigation:goal=3:7"
    a, _ = env.reset(seed=5)
    b, _ = orla.make("column-balls:columns=random,balls=4").reset(seed=5)
    assert (a == b).all()
