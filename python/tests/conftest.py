"""Shared fixtures: the `orla` binary the equality tests compare against."""

import os
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def orla_bin() -> pathlib.Path:
    """The `orla` CLI: $ORLA_BIN, else the workspace's debug or release build."""
    candidates = [os.environ.get("ORLA_BIN")] if os.environ.get("ORLA_BIN") else []
    candidates += [REPO / "target" / "debug" / "orla", REPO / "target" / "release" / "orla"]
    for c in candidates:
        if c and pathlib.Path(c).is_file():
            return pathlib.Path(c)
    pytest.fail("no orla binary: run `cargo build` (or set ORLA_BIN) before these tests")


@pytest.fixture(scope="session")
def trace(orla_bin):
    """`trace(spec, seed, actions)`: the Rust environment's episode as `orla envs trace` prints it."""
    import json

    def run(spec: str, seed: int, actions: list[int]) -> list[dict]:
        out = subprocess.run(
            [str(orla_bin), "envs", "trace", "--env", spec, "--seed", str(seed), "--actions", ",".join(map(str, actions))],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        return [json.loads(line) for line in out.splitlines()]

    return run
