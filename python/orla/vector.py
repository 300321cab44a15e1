"""N orla instances as one ``gymnasium.vector.VectorEnv``, stepped in Rust in one call.

Episodes restart as Gymnasium's default autoreset (``NEXT_STEP``) says: the step after an episode
ended resets that instance, ignores its action and returns reward 0 with neither flag set. The
instances may differ (a whole training suite in one vector) as long as their frames and action sets
agree. ``reset(seed=s)`` seeds instance ``i`` with ``s + i``; each restarted episode's seed is the
SplitMix64 successor of the instance's last one (``episode_seeds``), so a vector run is a pure
function of its reset seed and its actions.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from orla import _orla
from orla.domains import domain_info, spec_string
from orla.objects import objects_dict

_SEED_BOUND = 2**63


class OrlaVectorEnv(VectorEnv):
    """``num_envs`` copies of one instance, or one instance per spec of ``specs``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        spec: str | None = None,
        num_envs: int = 1,
        *,
        specs: Sequence[str] | None = None,
        domain: str | None = None,
        render_mode: str | None = None,
        **params: Any,
    ) -> None:
        if specs is not None:
            if spec is not None or domain is not None or params:
                raise TypeError("give specs=[...] alone, or one spec (or domain=NAME) with num_envs")
            specs = [spec_string(s) for s in specs]
        else:
            if (spec is None) == (domain is None):
                raise TypeError("give a spec string, domain=NAME with its parameters, or specs=[...]")
            if num_envs < 1:
                raise ValueError(f"num_envs must be at least 1, got {num_envs}")
            specs = [spec_string(spec if spec is not None else domain, **params)] * num_envs
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported (only 'rgb_array')")
        self._vec = _orla.VecEnv(list(specs))
        self.orla_specs: list[str] = self._vec.specs
        self.num_envs = self._vec.num_envs
        info = domain_info(self.orla_specs[0].split(":", 1)[0])
        self.action_names: list[str] = info["actions"]
        self.type_names: list[str] = info["types"]
        height, width = self._vec.frame_shape
        self._shape = (self.num_envs, height, width, 3)
        self.single_observation_space = spaces.Box(0, 255, (height, width, 3), np.uint8)
        self.single_action_space = spaces.Discrete(self._vec.num_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self._last: np.ndarray | None = None

    def _observations(self, raw: bytearray) -> np.ndarray:
        self._last = np.frombuffer(raw, np.uint8).reshape(self._shape)
        return self._last

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            super().reset(seed=None)
            seeds = [int(s) for s in self.np_random.integers(0, _SEED_BOUND, size=self.num_envs)]
        elif isinstance(seed, int):
            super().reset(seed=seed)
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = [int(s) for s in seed]
            super().reset(seed=seeds[0] if seeds else None)
        obs = self._observations(self._vec.reset(seeds))
        return obs, {"episode_seed": np.array(self._vec.episode_seeds, dtype=np.uint64)}

    def step(self, actions):
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be {self.num_envs} integers, got shape {actions.shape} of {actions.dtype}")
        raw, rewards, terminated, truncated = self._vec.step(actions.tolist())
        return (
            self._observations(raw),
            np.frombuffer(rewards, "<f4").astype(np.float64),
            np.frombuffer(terminated, np.uint8).astype(bool),
            np.frombuffer(truncated, np.uint8).astype(bool),
            {},
        )

    @property
    def episode_seeds(self) -> list[int]:
        """The seed of each instance's current episode."""
        return self._vec.episode_seeds

    def objects(self, index: int) -> dict[str, np.ndarray]:
        """The gold objects of instance ``index`` now (as ``OrlaEnv``'s ``info["objects"]``)."""
        return objects_dict(self._vec.objects(index))

    def oracle_actions(self) -> np.ndarray:
        """The scripted oracle's action in every instance."""
        return np.array(self._vec.oracle_actions(), dtype=np.int64)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None or self._last is None:
            return None
        return tuple(self._last)


def make_vec(spec: str, num_envs: int, **params: Any) -> OrlaVectorEnv:
    """``num_envs`` copies of the instance ``spec`` names, stepped in Rust in one call."""
    return OrlaVectorEnv(spec, num_envs, **params)
