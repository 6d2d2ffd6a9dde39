#!/usr/bin/env bash
# Installs the system packages offbpg needs on Debian: MuJoCo 2.2.2 (headers + libmujoco.so),
# slurm-wlm (munged, slurmctld, slurmd) for the Slurm integration test (tests/slurm_cli.rs), and
# Node.js with npm for the Node client tests (tests/node; skipped when node and npm are already on
# the PATH, e.g. from NodeSource, whose nodejs package conflicts with Debian's npm).
# Idempotent; run as root (or with sudo available).
set -euo pipefail
need=()
dpkg -s libmujoco-dev >/dev/null 2>&1 || need+=(libmujoco-dev)
dpkg -s slurm-wlm >/dev/null 2>&1 || need+=(slurm-wlm)
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  need+=(nodejs npm)
fi
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}"
fi
