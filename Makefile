# Developer entry points. `make help` lists them.
.PHONY: help test fmt lint unit bench-envs

help:   ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | sed 's/:.*##/\t/'

test:   ## the full check CI runs: format, clippy with warnings denied, every test
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets --locked -- -D warnings
	cargo test --workspace --locked

fmt:    ## format the workspace
	cargo fmt --all

unit:   ## tests only
	cargo test --workspace --locked

bench-envs: ## environment throughput (release build)
	cargo run --release --locked -- bench envs
