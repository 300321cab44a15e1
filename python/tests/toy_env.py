"""A tiny Gymnasium environment for the external-environment tests (``gym:toy_env:Toy-v0``).

A 3-px white square on a black 32×24 frame moves left or right (actions 0, 1) from a start drawn
from the reset seed; reaching a wall ends the episode with reward +1 (right) or -1 (left).
``crash_at`` / ``hang_at`` make the environment raise or hang at that step, ``die_after`` kill its
process (exit status 9, as a crash would) after that many steps in all, for the failure tests.
"""

import time

import gymnasium as gym
import numpy as np


class Toy(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode=None, crash_at=-1, hang_at=-1, exit_at=-1, die_after=-1):
        self.render_mode = render_mode
        self.action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.spaces.Box(0, 31, (1,), dtype=np.int64)
        self.crash_at, self.hang_at, self.exit_at = crash_at, hang_at, exit_at
        self.x, self.t = 0, 0
        self.die_after, self.steps = die_after, 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = int(self.np_random.integers(4, 28))
        self.t = 0
        return np.array([self.x]), {}

    def step(self, action):
        self.t += 1
        self.steps += 1
        if self.steps == self.die_after:
            import os

            os._exit(9)
        if self.t == self.crash_at:
            raise RuntimeError("toy environment crashed on purpose at step %d" % self.t)
        if self.t == self.hang_at:
            time.sleep(3600)
        if self.t == self.exit_at:
            import os

            os._exit(7)
        self.x += 1 if action == 1 else -1
        done = self.x <= 0 or self.x >= 29
        reward = (1.0 if self.x >= 29 else -1.0) if done else 0.0
        return np.array([self.x]), reward, done, False, {}

    def render(self):
        frame = np.zeros((24, 32, 3), dtype=np.uint8)
        frame[10:13, self.x : self.x + 3] = 255
        return frame


gym.register("Toy-v0", entry_point=Toy, max_episode_steps=200)
gym.register("ToyCrash-v0", entry_point=Toy, kwargs={"crash_at": 3})
gym.register("ToyHang-v0", entry_point=Toy, kwargs={"hang_at": 3})
gym.register("ToyExit-v0", entry_point=Toy, kwargs={"exit_at": 3})
gym.register("ToyDies-v0", entry_point=Toy, kwargs={"die_after": 450}, max_episode_steps=200)
