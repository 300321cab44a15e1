"""orla: the five ORLA domains (paper §4) as Gymnasium environments, stepped in Rust.

    import orla
    env = orla.make("column-balls:balls=4,columns=random", render_mode="rgb_array")
    obs, info = env.reset(seed=0)          # obs: 48×48×3 uint8; info["objects"]: the gold objects

    import gymnasium
    env = gymnasium.make("orla/ColumnBalls-v0", balls=4, columns="random")
    envs = gymnasium.make_vec("orla/ColumnBalls-v0", num_envs=16)   # stepped in Rust in one call

Importing the package registers one Gymnasium id per domain (``orla.GYM_IDS``). The frames,
rewards and objects are those of the Rust environments orla trains on (``orla envs trace`` prints
the same episode), so a result measured here and one measured by ``orla train`` are comparable.
"""

from orla._orla import canonical_spec
from orla.domains import GYM_IDS, domain_info, domains, spec_string, test_suite, train_suite
from orla.env import OrlaEnv, make
from orla.registration import register_all
from orla.vector import OrlaVectorEnv, make_vec

__all__ = [
    "GYM_IDS",
    "OrlaEnv",
    "OrlaVectorEnv",
    "canonical_spec",
    "domain_info",
    "domains",
    "make",
    "make_vec",
    "spec_string",
    "test_suite",
    "train_suite",
]

register_all()
