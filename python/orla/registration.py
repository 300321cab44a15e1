"""Registers every domain with Gymnasium as ``orla/<Domain>-v0`` (``orla.GYM_IDS``).

The domain's parameters are the id's keyword arguments (``gymnasium.make("orla/Navigation-v0",
goal="any")``), and ``gymnasium.make_vec`` builds an ``OrlaVectorEnv`` that steps every instance in
Rust in one call. The domains end their own episodes (``max_steps``), so no ``TimeLimit`` is added.
"""

import gymnasium

from orla.domains import GYM_IDS


def register_all() -> None:
    """Register the ids (again importing the package is harmless)."""
    for name, gym_id in GYM_IDS.items():
        if gym_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=gym_id,
            entry_point="orla.env:OrlaEnv",
            vector_entry_point="orla.vector:OrlaVectorEnv",
            kwargs={"domain": name},
        )
