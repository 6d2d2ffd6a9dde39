#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for tests and for trying the sbatch scripts:
#
#   scripts/slurm/local-cluster.sh start DIR   # install slurm-wlm if missing, write DIR/slurm.conf,
#                                              # start munged, slurmctld and slurmd, wait for the
#                                              # node to be idle
#   export SLURM_CONF=DIR/slurm.conf           # then sbatch, squeue, sinfo talk to it
#   scripts/slurm/local-cluster.sh stop DIR    # stop exactly the daemons that start started
#
# Needs root (slurmd runs jobs as their submitting user and is run as root here; so is
# slurmctld, SlurmUser=root). Everything lives in DIR: the configuration, the state and spool
# directories, the logs, the pid files, and a munged of its own on its own socket (it does not
# touch a munged or a Slurm that already runs). Ports: $SLURM_LOCAL_PORT (slurmctld, default
# 16817) and the next one (slurmd).
set -euo pipefail

usage() {
  echo "usage: $0 start|stop DIR" >&2
  exit 2
}
[ $# -eq 2 ] || usage
cmd=$1
S=$2

log() { echo "local-cluster: $*" >&2; }

stop_pidfile() {
  # stop_pidfile NAME FILE: SIGTERM the PID in FILE, wait up to 10 s, then SIGKILL
  local name=$1 file=$2 pid
  [ -s "$file" ] || return 0
  pid=$(cat "$file")
  if kill -0 "$pid" 2>/dev/null; then
    kill -TERM "$pid" 2>/dev/null || true
    for _ in $(seq 100); do
      kill -0 "$pid" 2>/dev/null || break
      sleep 0.1
    done
    if kill -0 "$pid" 2>/dev/null; then
      log "$name (pid $pid) ignored SIGTERM, killing it"
      kill -KILL "$pid" 2>/dev/null || true
    fi
    log "stopped $name (pid $pid)"
  fi
  rm -f "$file"
}

case "$cmd" in
start)
  if [ "$(id -u)" -ne 0 ]; then
    echo "local-cluster: must run as root (slurmd and slurmctld run as root here)" >&2
    exit 3
  fi
  if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    log "installing slurm-wlm"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm >/dev/null
  fi
  [ -s /etc/munge/munge.key ] || { echo "local-cluster: /etc/munge/munge.key is missing (reinstall munge)" >&2; exit 3; }
  mkdir -p "$S"
  S=$(cd "$S" && pwd)
  if [ -e "$S/slurmctld.pid" ] || [ -e "$S/slurmd.pid" ] || [ -e "$S/munge/munged.pid" ]; then
    echo "local-cluster: $S already holds pid files (a cluster running? run '$0 stop $S' first)" >&2
    exit 3
  fi
  port=${SLURM_LOCAL_PORT:-16817}
  host=$(hostname)
  cpus=$(nproc)
  mkdir -p "$S/slurmd" "$S/state" "$S/munge"
  chown munge:munge "$S/munge"
  chmod 0755 "$S/munge"
  cat >"$S/slurm.conf" <<CONF
# One-node cluster written by scripts/slurm/local-cluster.sh
ClusterName=local
SlurmctldHost=$host
SlurmctldPort=$port
SlurmdPort=$((port + 1))
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$S/munge/munge.socket,cred_expire=10
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
ReturnToService=2
SlurmUser=root
SlurmdUser=root
MpiDefault=none
SchedulerType=sched/backfill
SchedulerParameters=kill_invalid_depend
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SlurmctldPidFile=$S/slurmctld.pid
SlurmdPidFile=$S/slurmd.pid
SlurmdSpoolDir=$S/slurmd
StateSaveLocation=$S/state
SlurmctldLogFile=$S/slurmctld.log
SlurmdLogFile=$S/slurmd.log
NodeName=$host CPUs=$cpus State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
  export SLURM_CONF=$S/slurm.conf
  runuser -u munge -- munged --socket="$S/munge/munge.socket" \
    --pid-file="$S/munge/munged.pid" --log-file="$S/munge/munged.log" \
    --seed-file="$S/munge/munged.seed" --force
  log "started munged (pid $(cat "$S/munge/munged.pid"))"
  slurmctld
  for _ in $(seq 100); do [ -s "$S/slurmctld.pid" ] && break; sleep 0.1; done
  log "started slurmctld (pid $(cat "$S/slurmctld.pid" 2>/dev/null || echo '?'))"
  slurmd
  for _ in $(seq 100); do [ -s "$S/slurmd.pid" ] && break; sleep 0.1; done
  log "started slurmd (pid $(cat "$S/slurmd.pid" 2>/dev/null || echo '?'))"
  state=""
  for _ in $(seq 300); do
    state=$(sinfo -h -N -o '%t' 2>/dev/null | head -1 || true)
    [ "$state" = "idle" ] && break
    sleep 0.1
  done
  if [ "$state" != "idle" ]; then
    echo "local-cluster: node $host is '${state:-unreachable}' after 30 s; logs in $S (slurmctld.log, slurmd.log)" >&2
    exit 4
  fi
  log "node $host idle; export SLURM_CONF=$S/slurm.conf"
  ;;
stop)
  [ -d "$S" ] || { echo "local-cluster: no such directory $S" >&2; exit 3; }
  stop_pidfile slurmd "$S/slurmd.pid"
  stop_pidfile slurmctld "$S/slurmctld.pid"
  stop_pidfile munged "$S/munge/munged.pid"
  ;;
*)
  usage
  ;;
esac
