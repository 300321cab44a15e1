#!/usr/bin/env python3
"""Read the scalars of a TensorBoard log directory with TensorBoard's own tooling.

Used by orla's integration tests to check that the event files written by
`learner/src/tensorboard.rs` load in the real readers, not just in our own.

    tensorboard_check.py DIR [--reader auto|tbparse|accumulator]

Prints `{tag: [[step, value], ...], ...}` as JSON on stdout, tags sorted, each
tag's points sorted by step (stable, so equal steps keep file order). Values are
the stored float32s widened to float; NaN and infinities are written as the
strings "nan", "inf" and "-inf" so that the output stays strict JSON.

Readers: `tbparse.SummaryReader(DIR).scalars` (reads DIR and its
subdirectories) when tbparse is importable, else TensorBoard's
`EventAccumulator(DIR)` (the event files directly in DIR), keeping every point.
`--reader` forces one. Exit code 3, with a message on stderr, when the reader
asked for (for `auto`: either) cannot be imported; 2 for bad arguments or a
missing directory. An empty directory prints `{}`.
"""

import argparse
import contextlib
import json
import math
import os
import sys

EXIT_NO_READER = 3


def _json_value(value):
    value = float(value)
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _with_tbparse(directory):
    from tbparse import SummaryReader

    frame = SummaryReader(directory).scalars
    points = {}
    if frame.empty:
        return points
    for step, tag, value in zip(frame["step"], frame["tag"], frame["value"]):
        points.setdefault(str(tag), []).append([int(step), _json_value(value)])
    return points


def _with_accumulator(directory):
    from tensorboard.backend.event_processing import event_accumulator as ea

    # Size guidance 0 keeps every point (the default samples scalars down to 10,000).
    accumulator = ea.EventAccumulator(directory, size_guidance={ea.SCALARS: 0})
    accumulator.Reload()
    return {
        tag: [[int(e.step), _json_value(e.value)] for e in accumulator.Scalars(tag)]
        for tag in accumulator.Tags()[ea.SCALARS]
    }


def _importable(module):
    try:
        with contextlib.redirect_stdout(sys.stderr):
            __import__(module)
    except Exception:  # noqa: BLE001 - a broken install counts as missing
        return False
    return True


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", help="the TensorBoard log directory")
    parser.add_argument(
        "--reader",
        choices=("auto", "tbparse", "accumulator"),
        default="auto",
        help="which reader to use (default: tbparse if importable, else EventAccumulator)",
    )
    args = parser.parse_args(argv)
    if not os.path.isdir(args.directory):
        parser.error(f"not a directory: {args.directory}")

    readers = {
        "tbparse": ("tbparse", _with_tbparse),
        "accumulator": ("tensorboard.backend.event_processing.event_accumulator", _with_accumulator),
    }
    wanted = ("tbparse", "accumulator") if args.reader == "auto" else (args.reader,)
    chosen = next((readers[name][1] for name in wanted if _importable(readers[name][0])), None)
    if chosen is None:
        modules = " or ".join(readers[name][0] for name in wanted)
        print(
            f"tensorboard_check.py: cannot import {modules}; install tbparse or tensorboard",
            file=sys.stderr,
        )
        return EXIT_NO_READER

    # Keep stdout for the JSON alone: TensorBoard may print notices while it loads.
    with contextlib.redirect_stdout(sys.stderr):
        points = chosen(args.directory)
    for series in points.values():
        series.sort(key=lambda point: point[0])
    json.dump(points, sys.stdout, sort_keys=True)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
