"""Steps per second through Python, beside the Rust figure of the same sitting.

    python -m orla.bench --rust target/release/orla [--json] [--seconds 1]

For each instance of ``orla bench envs`` it times a uniformly random policy, resetting at episode
ends, with every frame drawn: the raw extension (``orla._orla.Env``), the Gymnasium env (numpy
observation and ``info["objects"]`` each step), and the vector env (16 instances a call, steps
counted per instance). With ``--rust`` it runs ``orla bench envs`` first and gives each Python
figure as a fraction of the Rust one. Each figure is the median of ``--repeats`` timings.

With ``--external SPEC`` (repeatable: ``gym:...``, ``ocatari:...``, ``hackatari:...``) it times
that environment instead, with orla's preprocessing, in this process (``in-process``), beside
``orla bench envs --env SPEC`` (the same environment through its server process and the pipe), so
the difference is what the process boundary costs a step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time

import numpy as np

from orla import _orla
from orla.env import OrlaEnv
from orla.vector import OrlaVectorEnv

# The instances `orla bench envs` measures (src/cmd/bench/mod.rs, BENCH_SPECS).
SPECS = [
    "column-balls:balls=5,columns=random",
    "diagonal-balls:balls=5",
    "multitype-balls:green=3,red=2",
    "navigation:goal=any",
    "pizza:pizzas=5",
]
VECTOR_ENVS = 16


def _timed(step_block, seconds: float) -> float:
    """Steps/s of repeated `step_block()` calls (each returns the steps it took) over `seconds`."""
    start, steps = time.perf_counter(), 0
    while True:
        steps += step_block()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def raw_extension(spec: str, seconds: float) -> float:
    env = _orla.Env(spec)
    actions = np.random.default_rng(0).integers(0, env.num_actions, size=1024).tolist()
    seed = 0
    env.reset(seed)

    def block() -> int:
        nonlocal seed
        for a in actions:
            if any(env.step(a)[1:]):
                seed += 1
                env.reset(seed)
            env.render()
        return len(actions)

    return _timed(block, seconds)


def gymnasium_env(spec: str, seconds: float) -> float:
    env = OrlaEnv(spec)
    actions = np.random.default_rng(0).integers(0, env.action_space.n, size=1024).tolist()
    env.reset(seed=0)

    def block() -> int:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return len(actions)

    return _timed(block, seconds)


def vector_env(spec: str, seconds: float) -> float:
    env = OrlaVectorEnv(spec, VECTOR_ENVS)
    actions = np.random.default_rng(0).integers(0, env.single_action_space.n, size=(64, VECTOR_ENVS))
    env.reset(seed=0)

    def block() -> int:
        for a in actions:
            env.step(a)
        return actions.size

    return _timed(block, seconds)


def in_process(spec: str, seconds: float) -> float:
    """An external environment's steps/s with orla's preprocessing, without the server's pipe."""
    from orla.envserver import build

    env = build(spec)
    n = len(env.source.action_names)
    actions = np.random.default_rng(0).integers(0, n, size=256).tolist()
    seed = 0
    env.reset(seed)

    def block() -> int:
        nonlocal seed
        for a in actions:
            _, _, _, terminated, truncated = env.step(a)
            if terminated or truncated:
                seed += 1
                env.reset(seed)
        return len(actions)

    return _timed(block, seconds)


def rust_figures(orla_bin: str, seconds: float, repeats: int, specs: list[str] = ()) -> dict[str, float]:
    extra = [arg for spec in specs for arg in ("--env", spec)]
    out = subprocess.run(
        [orla_bin, "bench", "envs", "--json", "--seconds", str(seconds), "--repeats", str(repeats), *extra],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    figures = {}
    for line in out.splitlines():
        row = json.loads(line)
        figures[row["bench"]] = row["value"]
    return figures


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rust", help="the orla binary (a release build) to run `orla bench envs` beside")
    parser.add_argument("--seconds", type=float, default=1.0, help="seconds per timing")
    parser.add_argument("--repeats", type=int, default=3, help="timings per figure (the median is reported)")
    parser.add_argument("--json", action="store_true", help='one {"bench", "value", "unit"} object a line')
    parser.add_argument("--external", action="append", default=[], help="time this external spec instead")
    args = parser.parse_args(argv)

    if args.external:
        rust = rust_figures(args.rust, args.seconds, args.repeats, args.external) if args.rust else {}
        for spec in args.external:
            value = statistics.median(in_process(spec, args.seconds) for _ in range(max(1, args.repeats)))
            reference = rust.get(f"envs/{spec}/step+render")
            report(args.json, f"python/{spec}/in-process", value, reference, "through orla")
        return
    rust = rust_figures(args.rust, args.seconds, args.repeats) if args.rust else {}
    for spec in SPECS:
        reference = rust.get(f"envs/{spec}/step+render")
        for name, bench in (("extension", raw_extension), ("gymnasium", gymnasium_env), (f"vector{VECTOR_ENVS}", vector_env)):
            value = statistics.median(bench(spec, args.seconds) for _ in range(max(1, args.repeats)))
            report(args.json, f"python/{spec}/{name}", value, reference, "Rust")


def report(as_json: bool, key: str, value: float, reference, against: str) -> None:
    """One figure, and its ratio to `reference` (steps/s) where there is one."""
    if as_json:
        print(json.dumps({"bench": key, "value": value, "unit": "steps/s"}))
        if reference:
            print(json.dumps({"bench": key + "/vs-rust", "value": value / reference, "unit": "ratio"}))
    else:
        ratio = f"  {value / reference:5.2f}× {against} ({reference:,.0f})" if reference else ""
        print(f"{key:<60} {value:>11,.0f} steps/s{ratio}")


if __name__ == "__main__":
    main()
