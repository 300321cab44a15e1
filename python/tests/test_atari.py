"""Real Atari games as orla instances (``ocatari:GAME``, ``hackatari:GAME,modifs=...``).

Needs OCAtari and HackAtari: ``make atari-test`` runs these in ``.venv-atari``; in the main venv,
which lacks them, they are skipped (``make test`` runs both).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("ocatari")
pytest.importorskip("hackatari")

from orla.envserver import build  # noqa: E402


def trace(orla_bin, spec, seed, actions):
    env = dict(os.environ, ORLA_PYTHON=sys.executable)
    out = subprocess.run(
        [str(orla_bin), "envs", "trace", "--env", spec, "--seed", str(seed), "--actions", ",".join(map(str, actions))],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return [json.loads(line) for line in out.stdout.splitlines()]


def rows(objects):
    """(type, x0, y0, x1, y1) rows as `orla envs trace` prints them (type, centre, box)."""
    return [(o[0], o[3], o[4], o[5], o[6]) for o in objects]


def test_pong_through_orla_equals_it_in_process(orla_bin):
    spec = "ocatari:Pong,sticky=0"
    rng = np.random.default_rng(0)
    actions = [int(a) for a in rng.integers(0, 6, size=60)]
    rust = trace(orla_bin, spec, 7, actions)
    env = build(spec)
    frame, objects = env.reset(7)
    assert frame.shape == (128, 96, 3)
    assert bytes.fromhex(rust[0]["frame"]) == frame.tobytes()
    for action, expected in zip(actions, rust[1:]):
        frame, objects, reward, terminated, truncated = env.step(action)
        assert bytes.fromhex(expected["frame"]) == frame.tobytes()
        assert expected["reward"] == reward and expected["terminated"] == terminated
        np.testing.assert_allclose(rows(expected["objects"]), objects, rtol=0, atol=1e-4)
    types = {o[0] for line in rust for o in line["objects"]}
    assert types == {0, 1, 2}, "Player, Ball and Enemy all seen"
    for line in rust:
        for t, cx, cy, x0, y0, x1, y1 in line["objects"]:
            assert 0 <= x0 < x1 <= 96 and 0 <= y0 < y1 <= 128


def test_the_same_seed_gives_the_same_episode_and_sticky_actions_follow_it():
    actions = [2, 3] * 40
    runs = []
    for _ in range(2):
        env = build("ocatari:Pong")
        env.reset(11)
        runs.append([env.step(a)[0].tobytes() for a in actions])
    assert runs[0] == runs[1]


def test_a_hackatari_modification_changes_the_game():
    actions = [0] * 80
    plain, lazy = build("ocatari:Pong,sticky=0"), build("hackatari:Pong,sticky=0,modifs=lazy_enemy")
    plain.reset(3)
    lazy.reset(3)
    enemy = plain.source.type_names.index("Enemy")

    def enemy_ys(env):
        ys = []
        for a in actions:
            _, objects, *_ = env.step(a)
            ys += [o[2] for o in objects if o[0] == enemy]
        return ys

    assert enemy_ys(plain) != enemy_ys(lazy)


def test_a_hidden_category_leaves_the_gold_objects_and_not_the_frames():
    actions = [int(a) for a in np.random.default_rng(1).integers(0, 6, size=60)]
    plain, hidden = build("ocatari:Pong,sticky=0"), build("ocatari:Pong,sticky=0,hide=Enemy")
    enemy = plain.source.type_names.index("Enemy")
    assert hidden.source.type_names == plain.source.type_names, "the types keep their numbers"
    plain.reset(3)
    hidden.reset(3)
    seen = 0
    for a in actions:
        frame, objects, *_ = plain.step(a)
        frame_h, objects_h, *_ = hidden.step(a)
        assert frame.tobytes() == frame_h.tobytes()
        assert objects_h == [o for o in objects if o[0] != enemy]
        seen += sum(o[0] == enemy for o in objects)
    assert seen > 0, "the enemy was there to hide"
    with pytest.raises(ValueError, match="lists no Shark"):
        build("ocatari:Pong,hide=Shark")


def test_a_modification_that_draws_random_numbers_repeats_with_the_seed():
    # Tennis' wind moves the ball by a coin flip from Python's `random` on every frame.
    actions = [int(a) for a in np.random.default_rng(0).integers(0, 18, size=300)]

    def frames(spec, seed):
        env = build(spec)
        env.reset(seed)
        return [env.step(a)[0].tobytes() for a in actions]

    windy = frames("hackatari:Tennis,modifs=wind_effect", 5)
    assert frames("hackatari:Tennis,modifs=wind_effect", 5) == windy
    assert frames("ocatari:Tennis", 5) != windy, "the wind changes the game"


def test_freeway_declares_its_agent():
    env = build("ocatari:Freeway")
    assert env.source.type_names == ["Chicken", "Car"] and env.source.agent_type == 0
    _, objects = env.reset(0)
    assert sum(o[0] == 1 for o in objects) == 10, "ten cars"


def test_the_extractor_pipeline_collects_a_game_named_by_its_spec(orla_bin, tmp_path):
    env = dict(os.environ, ORLA_PYTHON=sys.executable)
    root = tmp_path / "pong"
    out = subprocess.run(
        [str(orla_bin), "extractor", "collect", "--train", "ocatari:Pong", "--root", str(root),
         "--train-episodes", "1", "--val-episodes", "1", "--max-frames", "12"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    meta = json.loads((root / "data" / "dataset.json").read_text())
    assert meta["domain"] == "ocatari-pong" and (meta["width"], meta["height"]) == (96, 128)
    [instance] = meta["instances"]
    assert instance["spec"].startswith("ocatari:Pong") and instance["train_frames"] == 12
    assert 1 <= instance["max_objects"] <= 3, "at most Player, Ball and Enemy"


def test_the_audit_counts_listed_and_drawn_objects():
    from orla.audit import audit, frames_and_objects

    frames, objects, types = frames_and_objects("ocatari:Pong,sticky=0", 120, 0)
    result = audit(frames, objects, types)
    assert result["frames"] == 120 and set(result["listed"]) == {"Player", "Ball", "Enemy"}
    assert result["listed"]["Player"] == 120, "the player is listed on every frame"
    for t in types:
        assert 0 <= result["listed_not_drawn"][t] <= result["listed"][t]
    assert 0 <= result["drawn_not_listed"] <= result["regions"]
