#!/usr/bin/env bash
# The checks CI runs, and the ones to run before pushing: formatting, lints with warnings denied,
# then the whole test suite (the README's test command).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --locked
