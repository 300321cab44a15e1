"""How closely Pong's opponent follows the ball, plain against HackAtari's ``lazy_enemy``.

Random play (uniform actions, one emulator frame a step, no sticky actions), 8,000 steps each,
OCAtari's objects: the correlation of the opponent's and the ball's vertical centres, their mean
gap, and on what share of frames the opponent moves while the ball comes towards it or goes away.
Run in the Atari venv: ``.venv-atari/bin/python docs/results/atari/pong/enemy_tracking.py``.
Quoted in ../transfer.md.
"""

import numpy as np
from hackatari import HackAtari


def probe(modifs, steps=8000):
    env = HackAtari("ALE/Pong-v5", modifs=modifs, mode="ram", obs_mode="ori", render_mode=None,
                    frameskip=1, repeat_action_probability=0.0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    enemy_y, ball_y, moved, coming = [], [], [], []
    prev_enemy, prev_ball_x = None, None
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(6)))
        objects = {o.category: o for o in env.objects if getattr(o, "visible", True)}
        enemy, ball = objects.get("Enemy"), objects.get("Ball")
        if enemy is not None and ball is not None and ball.w > 0:
            enemy_y.append(enemy.y + enemy.h / 2)
            ball_y.append(ball.y + ball.h / 2)
            if prev_enemy is not None:
                moved.append(enemy.y != prev_enemy)
                coming.append(ball.x < prev_ball_x)  # the opponent plays on the left
            prev_enemy, prev_ball_x = enemy.y, ball.x
        else:
            prev_enemy = None
        if terminated or truncated:
            env.reset()
            prev_enemy = None
    enemy_y, ball_y, moved, coming = map(np.array, (enemy_y, ball_y, moved, coming))
    return (np.corrcoef(enemy_y, ball_y)[0, 1], np.mean(np.abs(enemy_y - ball_y)),
            moved[coming].mean(), moved[~coming].mean())


if __name__ == "__main__":
    for modifs in ([], ["lazy_enemy"]):
        corr, gap, when_coming, when_going = probe(modifs)
        print(f"{'+'.join(modifs) or 'plain'}: corr(enemy y, ball y) {corr:.3f}; mean gap {gap:.1f} px; "
              f"the enemy moves on {when_coming:.2f} of frames with the ball coming, {when_going:.2f} going away")
