"""What an external game's gold objects have to do with its pixels: ``python -m orla.audit SPEC``.

The extractor is measured against the objects a game lists (OCAtari reads them from RAM), but it
can only find what is drawn and differs from the background. This audit plays random actions on
the preprocessed instance orla sees (``orla.envserver.build``), models the background as the
per-pixel median of those frames (the experts' own background model), and counts per type:

- *listed, not drawn*: gold boxes (grown by one pixel) holding no foreground pixel, i.e. objects
  that are invisible, hidden, or sit where the background model has absorbed them;
- *drawn, not listed*: connected foreground regions that touch no gold box (score digits,
  decorations, sprites OCAtari does not list).

It needs SciPy (the Atari venv has it, through OCAtari).
"""

import argparse
import json
import sys

import numpy as np


def frames_and_objects(spec, frames, seed):
    """``frames`` random-policy frames of ``spec`` with their gold objects, over whole episodes."""
    from orla.envserver import build

    env = build(spec)
    rng = np.random.default_rng(seed)
    actions = len(env.source.action_names)
    out_frames, out_objects = [], []
    episode = 0
    frame, objects = env.reset(seed)
    while len(out_frames) < frames:
        out_frames.append(frame)
        out_objects.append(objects)
        frame, objects, _, terminated, truncated = env.step(int(rng.integers(actions)))
        if terminated or truncated:
            episode += 1
            frame, objects = env.reset(seed + episode)
    return np.stack(out_frames), out_objects, list(env.source.type_names)


def audit(frames, objects, type_names, threshold=24):
    """The per-type counts described in the module doc, as a dict."""
    from scipy import ndimage

    background = np.median(frames, axis=0)
    listed = {t: 0 for t in type_names}
    not_drawn = {t: 0 for t in type_names}
    regions = unlisted = 0
    unlisted_px = []
    height, width = frames.shape[1:3]
    for frame, objs in zip(frames, objects):
        fg = np.abs(frame.astype(np.int32) - background).sum(axis=2) > threshold
        covered = np.zeros_like(fg)
        for t, x0, y0, x1, y1 in objs:
            name = type_names[t]
            listed[name] += 1
            r0, r1 = max(int(np.floor(y0)) - 1, 0), min(int(np.ceil(y1)) + 1, height)
            c0, c1 = max(int(np.floor(x0)) - 1, 0), min(int(np.ceil(x1)) + 1, width)
            covered[r0:r1, c0:c1] = True
            if not fg[r0:r1, c0:c1].any():
                not_drawn[name] += 1
        labels, count = ndimage.label(fg)
        regions += count
        for k in range(1, count + 1):
            region = labels == k
            if not (region & covered).any():
                unlisted += 1
                unlisted_px.append(int(region.sum()))
    return {
        "frames": int(len(frames)),
        "listed": listed,
        "listed_not_drawn": not_drawn,
        "regions": regions,
        "drawn_not_listed": unlisted,
        "drawn_not_listed_median_px": float(np.median(unlisted_px)) if unlisted_px else 0.0,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m orla.audit", description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", help="an external instance, e.g. ocatari:Pong")
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    args = parser.parse_args(argv)
    if args.frames < 2:
        parser.error("--frames must be at least 2")
    frames, objects, type_names = frames_and_objects(args.spec, args.frames, args.seed)
    result = audit(frames, objects, type_names)
    result["spec"] = args.spec
    if args.json:
        print(json.dumps(result))
        return 0
    print("%s: %d frames, background = per-pixel median" % (args.spec, result["frames"]))
    for t in type_names:
        n, missing = result["listed"][t], result["listed_not_drawn"][t]
        share = missing / n if n else 0.0
        print("  %-14s listed %7d  listed, not drawn %6d (%.3f)" % (t, n, missing, share))
    print(
        "  foreground regions %d, drawn but not listed %d (median %.0f px)"
        % (result["regions"], result["drawn_not_listed"], result["drawn_not_listed_median_px"])
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
