#!/usr/bin/env bash
# Installs the system packages offbpg needs on Debian: MuJoCo 2.2.2 (headers + libmujoco.so),
# and slurm-wlm (munged, slurmctld, slurmd) for the Slurm integration test (tests/slurm_cli.rs).
# Idempotent; run as root (or with sudo available).
set -euo pipefail
need=()
dpkg -s libmujoco-dev >/dev/null 2>&1 || need+=(libmujoco-dev)
dpkg -s slurm-wlm >/dev/null 2>&1 || need+=(slurm-wlm)
if [ ${#need[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}"
fi
