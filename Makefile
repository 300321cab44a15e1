# Developer entry points. `make help` lists them.
.PHONY: help test fmt lint unit bench-envs venv python python-test venv-atari atari-test

VENV ?= .venv
PY := $(VENV)/bin/python
ATARI_VENV ?= .venv-atari
ATARI_PY := $(ATARI_VENV)/bin/python

help:   ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | sed 's/:.*##/\t/'

# `make test` builds once for clippy and the tests: cargo runs clippy-driver in place of rustc on
# orla's own crates (the lints `cargo clippy --all-targets` runs, warnings denied) and builds each
# dependency once, where `cargo clippy` then `cargo test` would build every dependency twice
# (metadata, then code). Every cargo call under `make test` sees the same two variables, so none
# rebuilds. orla-python is the one crate `cargo test` does not build: `cargo clippy` checks it.
CLIPPY_DRIVER := $(shell rustup which clippy-driver 2>/dev/null || command -v clippy-driver)
test: export RUSTC_WORKSPACE_WRAPPER = $(CLIPPY_DRIVER)
test: export CLIPPY_ARGS = -Dwarnings

test:   ## the full check CI runs: format, clippy with warnings denied, every test
	@test -n "$(CLIPPY_DRIVER)" || { echo "no clippy-driver: rustup component add clippy"; exit 1; }
	cargo fmt --all -- --check
	cargo clippy -p orla-python --all-targets --locked -- -D warnings
	cargo test --workspace --locked
	$(MAKE) python-test
	$(MAKE) atari-test

lint:   ## clippy alone, warnings denied (what `make test` lints, without building the tests)
	cargo clippy --workspace --all-targets --locked -- -D warnings

venv:   ## the Python venv (.venv): maturin, gymnasium, pytest, TensorBoard's readers (requirements-dev.txt)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements-dev.txt

python: ## build the Python package (python/) and install it into .venv
	@test -x $(PY) || { echo "no $(VENV): run \`make venv\` first"; exit 1; }
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(PY) -m pip install --quiet --disable-pip-version-check \
		--no-build-isolation --no-deps --force-reinstall ./python

python-test: python ## the Python package's tests (pytest), compared against target/debug/orla
	cargo build --locked
	ORLA_BIN="$(CURDIR)/target/debug/orla" $(PY) -m pytest -q python/tests

venv-atari: ## the Atari venv (.venv-atari): OCAtari, HackAtari, ALE (requirements-atari.txt) and the orla package
	test -x $(ATARI_PY) || python3 -m venv $(ATARI_VENV)
	$(ATARI_PY) -m pip install --quiet --disable-pip-version-check -r requirements-atari.txt
	PATH="$(CURDIR)/$(ATARI_VENV)/bin:$$PATH" $(ATARI_PY) -m pip install --quiet --disable-pip-version-check \
		--no-build-isolation --no-deps --force-reinstall ./python

atari-test: venv-atari ## the real-game tests (python/tests/test_atari.py) in .venv-atari
	cargo build --locked
	ORLA_BIN="$(CURDIR)/target/debug/orla" ORLA_PYTHON="$(CURDIR)/$(ATARI_PY)" $(ATARI_PY) -m pytest -q python/tests/test_atari.py

fmt:    ## format the workspace
	cargo fmt --all

unit:   ## tests only
	cargo test --workspace --locked

bench-envs: ## environment throughput (release build)
	cargo run --release --locked -- bench envs
