"""One orla instance as a ``gymnasium.Env``.

Observations are the ``height × width × 3`` uint8 RGB frames the Rust environment draws (48×48 by
default); actions are ``Discrete`` indices into ``action_names``. ``reset(seed=s)`` starts the
episode the Rust ``Env::reset(s)`` starts, so an episode is a pure function of its seed and its
actions; ``reset()`` with no seed draws the next episode seed from the env's ``np_random``.
``info`` holds the gold objects (``info["objects"]``, see ``orla.objects``), the episode seed and
the step count.
"""

from __future__ import annotations

import operator
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from orla import _orla
from orla.domains import domain_info, spec_string
from orla.objects import objects_dict

# Episode seeds drawn by `reset()` without a seed stay below 2**63 (any u64 is valid in Rust).
_SEED_BOUND = 2**63


class OrlaEnv(gymnasium.Env):
    """An orla domain instance, named by a spec string or by a domain and its parameters.

    ``OrlaEnv("column-balls:balls=4")`` and ``OrlaEnv(domain="column-balls", balls=4)`` are the
    same instance; ``orla envs list`` (or ``orla.domain_info``) lists every parameter.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        spec: str | None = None,
        *,
        domain: str | None = None,
        render_mode: str | None = None,
        **params: Any,
    ) -> None:
        if (spec is None) == (domain is None):
            raise TypeError("give either a spec string or domain=NAME (with its parameters as keywords)")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported (only 'rgb_array')")
        self.orla_spec = spec_string(spec if spec is not None else domain, **params)
        self._env = _orla.Env(self.orla_spec)
        info = domain_info(self._env.domain)
        self.action_names: list[str] = info["actions"]
        self.type_names: list[str] = info["types"]
        height, width = self._env.frame_shape
        self.observation_space = spaces.Box(0, 255, (height, width, 3), np.uint8)
        self.action_space = spaces.Discrete(self._env.num_actions)
        self.render_mode = render_mode
        self._shape = (height, width, 3)
        self._episode_seed: int | None = None

    def _observation(self) -> np.ndarray:
        return np.frombuffer(self._env.render(), np.uint8).reshape(self._shape)

    def _info(self) -> dict[str, Any]:
        return {
            "objects": objects_dict(self._env.objects()),
            "episode_seed": self._episode_seed,
            "steps": self._env.steps,
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, _SEED_BOUND))
        self._episode_seed = seed
        self._env.reset(seed)
        return self._observation(), self._info()

    def step(self, action):
        try:
            index = operator.index(action)
        except TypeError:
            raise TypeError(f"action {action!r} is not an integer index") from None
        reward, terminated, truncated = self._env.step(index)
        return self._observation(), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode: make the env with render_mode='rgb_array'")
            return None
        return self._observation()

    def oracle_action(self) -> int:
        """The action the domain's scripted oracle (the normalised score's upper end) takes now."""
        return self._env.oracle_action()


def make(spec: str, *, render_mode: str | None = None, **params: Any) -> OrlaEnv:
    """The instance ``spec`` names (``"column-balls:balls=4,columns=random"``), parameters added."""
    return OrlaEnv(spec, render_mode=render_mode, **params)
