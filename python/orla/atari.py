"""The preprocessing every external environment gets before orla sees it, and the sources under it.

A *source* is the raw environment: Gymnasium's frames (``GymSource``) or an Atari game through
OCAtari or HackAtari with its RAM-read objects (``OcAtariSource``). ``Preprocess`` turns a source
into what an orla instance is, with the wrappers people know from Stable-Baselines3 and CleanRL:

- frame skip: the action is repeated ``frameskip`` times, the rewards summed, and the frame is the
  pixel-wise max of the last two (Atari sprites flicker between frames); the objects are those of
  the last frame;
- no-op starts: after each reset, 1..``noop_max`` no-op steps, drawn from the episode's seed;
- episodic life: with ``episodic_life``, a lost life ends the episode (``terminated``, so no
  bootstrapping across it) and the next reset continues the same game with a no-op step; only a
  game over resets the emulator. This makes an episode depend on the one before it, so it is off
  by default and should be turned on for training instances only (evaluate on whole games);
- a step limit (``max_steps`` agent steps, then ``truncated``);
- resizing to ``width`` × ``height`` by nearest neighbour on pixel centres: colours stay exact
  (the extractor clusters colours) and an object at least as large as the scale factor is never
  lost. Object boxes are scaled the same way.

Sticky actions are the emulator's own (ALE's ``repeat_action_probability``).
"""

import random

import numpy as np


def resize_indices(src, dst):
    """Source index of each destination pixel centre (nearest neighbour)."""
    return np.minimum(((np.arange(dst) + 0.5) * src / dst).astype(np.intp), src - 1)


class GymSource:
    """Any Gymnasium environment with a Discrete action space, its frames from ``render()``."""

    def __init__(self, env_id, max_steps):
        import gymnasium as gym

        if env_id.startswith("ALE/"):
            import ale_py

            gym.register_envs(ale_py)
        kwargs = {} if max_steps == 0 else {"max_episode_steps": max_steps}
        self.env = gym.make(env_id, render_mode="rgb_array", **kwargs)
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Discrete):
            raise ValueError("`%s` has action space %s: orla takes Discrete actions only" % (env_id, space))
        meanings = getattr(self.env.unwrapped, "get_action_meanings", None)
        self.action_names = list(meanings()) if meanings else [str(i) for i in range(int(space.n))]
        self.type_names = []
        self.agent_type = None

    def reset(self, seed):
        self.env.reset(seed=int(seed) % (2**63))
        return self._frame()

    def step(self, action):
        _, reward, terminated, truncated, _ = self.env.step(action)
        return self._frame(), float(reward), bool(terminated), bool(truncated)

    def _frame(self):
        frame = self.env.render()
        if frame is None or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError("render() gave %r, not an RGB frame" % (None if frame is None else frame.shape,))
        return frame

    def objects(self):
        return []

    def lives(self):
        return None


# The object OCAtari calls the agent's, by game (the first category listed that the game has).
AGENT_CATEGORIES = ("Player", "Chicken")


class OcAtariSource:
    """An Atari game through OCAtari (or HackAtari with ``modifs``), one emulator frame a step.

    A bare game name means its ALE v5 environment (``Pong``: ``ALE/Pong-v5``; OCAtari alone would
    take the older ``Pong-v4``); orla's preprocessing replaces v5's frame skip, and its sticky
    actions are ``sticky``. Objects of the categories in ``hidden`` are left out of the gold list
    (the frames keep them), so that an evaluation can ask which objects a policy reads.
    """

    def __init__(self, game, sticky, modifs=None, hidden=()):
        from ocatari.ram.extract_ram_info import get_max_objects

        if "/" not in game and "-v" not in game:
            game = "ALE/%s-v5" % game
        kwargs = dict(
            mode="ram",
            hud=False,
            obs_mode="ori",
            render_mode="rgb_array",
            frameskip=1,
            repeat_action_probability=sticky,
        )
        if modifs is None:
            from ocatari.core import OCAtari

            self.env = OCAtari(game, **kwargs)
        else:
            from hackatari import HackAtari

            self.env = HackAtari(game, modifs=modifs, **kwargs)
        self.action_names = list(self.env.unwrapped.get_action_meanings())
        self.type_names = list(get_max_objects(self.env.game_name, False).keys())
        self.agent_type = next(
            (self.type_names.index(c) for c in AGENT_CATEGORIES if c in self.type_names), None
        )
        unknown = [c for c in hidden if c not in self.type_names]
        if unknown:
            raise ValueError(
                "hide=%s: %s lists no %s (its categories: %s)"
                % ("+".join(hidden), self.env.game_name, ", ".join(unknown), ", ".join(self.type_names))
            )
        self.hidden = set(hidden)

    def reset(self, seed):
        # HackAtari's modifications draw from Python's global `random` (Tennis' wind, Freeway's
        # random cars), which nothing else seeds: seeding it from the episode's seed makes a
        # variant's episode as repeatable as the game's.
        random.seed(int(seed))
        frame, _ = self.env.reset(seed=int(seed) % (2**31))
        return frame

    def step(self, action):
        frame, reward, terminated, truncated, _ = self.env.step(action)
        return frame, float(reward), bool(terminated), bool(truncated)

    def objects(self):
        """(type, x, y, w, h) of every visible object OCAtari lists, in source pixels."""
        out = []
        for o in self.env.objects:
            if o.category not in self.type_names or o.category in self.hidden or not getattr(o, "visible", True):
                continue
            (x, y), (w, h) = o.xy, o.wh
            if w <= 0 or h <= 0:
                continue
            out.append((self.type_names.index(o.category), x, y, w, h))
        return out

    def lives(self):
        return int(self.env._env.unwrapped.ale.lives())


class Preprocess:
    """A source as an orla instance: skip, no-op starts, episodic life, step limit, resizing."""

    def __init__(self, source, width, height, frameskip=1, noop_max=0, episodic_life=False, max_steps=0):
        self.source = source
        self.width, self.height = width, height
        self.frameskip, self.noop_max = frameskip, noop_max
        self.episodic_life, self.max_steps = episodic_life, max_steps
        self.steps = 0
        self.game_over = True
        self._lives = None
        self._rows = self._cols = None
        self._src_shape = None

    def reset(self, seed):
        """The first observation of an episode: ``(frame, objects)``."""
        rng = np.random.default_rng(seed)
        if self.episodic_life and not self.game_over:
            frame, _, terminated, truncated = self.source.step(0)
            if terminated or truncated:
                frame = self.source.reset(seed)
        else:
            frame = self.source.reset(seed)
        noops = int(rng.integers(1, self.noop_max + 1)) if self.noop_max > 0 else 0
        for _ in range(noops):
            frame, _, terminated, truncated = self.source.step(0)
            if terminated or truncated:
                frame = self.source.reset(seed + 1)
        self.steps = 0
        self.game_over = False
        self._lives = self.source.lives()
        return self._out(frame)

    def step(self, action):
        """``(frame, objects, reward, terminated, truncated)``."""
        total = 0.0
        last = previous = None
        terminated = truncated = False
        for _ in range(self.frameskip):
            previous = last
            last, reward, terminated, truncated = self.source.step(action)
            total += reward
            if terminated or truncated:
                break
        frame = last if previous is None else np.maximum(last, previous)
        self.steps += 1
        self.game_over = terminated or truncated
        if self.episodic_life:
            lives = self.source.lives()
            if lives is not None and self._lives is not None and 0 < lives < self._lives:
                terminated = True
            self._lives = lives
        if self.max_steps > 0 and self.steps >= self.max_steps and not terminated:
            truncated = True
            self.game_over = True
        frame, objects = self._out(frame)
        return frame, objects, total, terminated, truncated

    def _out(self, frame):
        frame = np.asarray(frame, dtype=np.uint8)
        if frame.shape[:2] != self._src_shape:
            self._src_shape = frame.shape[:2]
            self._rows = resize_indices(frame.shape[0], self.height)
            self._cols = resize_indices(frame.shape[1], self.width)
        small = frame[self._rows][:, self._cols]
        sy = self.height / frame.shape[0]
        sx = self.width / frame.shape[1]
        objects = []
        for t, x, y, w, h in self.source.objects():
            x0 = min(max(x * sx, 0.0), self.width)
            y0 = min(max(y * sy, 0.0), self.height)
            x1 = min(max((x + w) * sx, 0.0), self.width)
            y1 = min(max((y + h) * sy, 0.0), self.height)
            if x1 > x0 and y1 > y0:
                objects.append((t, x0, y0, x1, y1))
        return np.ascontiguousarray(small), objects
