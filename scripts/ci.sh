#!/usr/bin/env bash
# The checks CI runs, and the ones to run before pushing: formatting, lints with warnings denied,
# then the whole test suite (the README's test command), with the Slurm test run on its own so
# that its output (ran, with timings, or skipped and why) shows in the log, and last the Node
# client tests (the TypeScript MCAP reader and Foxglove WebSocket client; they need node and npm).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --locked -- --skip slurm_
cargo test --locked --test slurm_cli -- --nocapture
bash scripts/node-tests.sh
