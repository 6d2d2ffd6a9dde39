#!/usr/bin/env bash
# The Node client tests (tests/node): a training log read with @mcap/core, and `train --live`
# watched with @foxglove/ws-protocol's FoxgloveClient, both against the release binary.
# Installs the pinned npm packages (package-lock.json) with `npm ci` first.
set -euo pipefail
cd "$(dirname "$0")/.."
for tool in node npm; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "error: '$tool' not found: the Node client tests (tests/node) need Node.js >= 18 and npm;" \
      "run scripts/install-deps.sh (Debian packages nodejs npm)" >&2
    exit 1
  fi
done
cargo build --release --locked --bin offbpg
(cd tests/node && npm ci --no-audit --no-fund --loglevel=error)
cd tests/node
OFFBPG_BIN="$PWD/../../target/release/offbpg" node --test --test-reporter=spec
