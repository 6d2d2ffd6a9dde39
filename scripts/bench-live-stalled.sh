#!/usr/bin/env bash
# What stalled live clients cost training: the same run with `--live` and no client, then with
# N clients that subscribe to every topic and never read (crates/episode-log/examples/
# stalled_clients.rs), alternating, REPEATS rounds; with MAX set, a third run per round with
# N stalled clients and `--live-max-clients MAX` (e.g. 1024 to serve all of them, as before
# the cap). The training time of each run is its summary.json `wall_seconds`. Prints the ratios
# stalled/no-client of the medians and writes runs.csv (with how many clients had subscribed
# when the run ended) and ratio.json to OUT. Every run's
# episodes.mcap must be byte-identical to the no-client run's (checked; the script fails if not).
#
#   scripts/bench-live-stalled.sh OUT [REPEATS] [N] [MAX] [extra train flags...]
#   e.g. scripts/bench-live-stalled.sh /tmp/bench-stalled 3 200 1024 --env reacher --budget 300 --log-every 1
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/bench-live-stalled.sh OUT [REPEATS] [N] [MAX] [train flags...]}
repeats=${2:-3}
n=${3:-200}
max=${4:-}
shift $(( $# >= 4 ? 4 : $# ))
flags=("$@")
[ ${#flags[@]} -gt 0 ] || flags=(--env reacher --budget 300 --log-every 1 --seed 0)
for v in "$repeats" "$n"; do
  case $v in '' | *[!0-9]* | 0) echo "error: REPEATS and N must be positive integers, got '$v'" >&2; exit 1 ;; esac
done
case $max in '' | -) max= ;; *[!0-9]* | 0) echo "error: MAX must be a positive integer or '-', got '$max'" >&2; exit 1 ;; esac
cargo build --release --locked --bin offbpg >&2
cargo build --release --locked -p episode-log --example stalled_clients >&2
bin=target/release/offbpg
clients=target/release/examples/stalled_clients
mkdir -p "$out"
csv="$out/runs.csv"
echo "round,mode,clients,wall_seconds,subscribed" >"$csv"
modes=(none stalled)
[ -n "$max" ] && modes+=(uncapped)
# A free port for each run: bind port 0, read what the system chose, release it.
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
for i in $(seq 1 "$repeats"); do
  for mode in "${modes[@]}"; do
    run="$out/run-$mode"
    port=$(free_port)
    extra=(--live "127.0.0.1:$port")
    [ "$mode" = uncapped ] && extra+=(--live-max-clients "$max")
    pid=
    if [ "$mode" != none ]; then
      "$clients" "127.0.0.1:$port" "$n" 900 >"$out/clients-$mode.txt" &
      pid=$!
    fi
    "$bin" train "${flags[@]}" "${extra[@]}" --out "$run" --force -q >"$out/train-$mode.txt" 2>&1
    if [ -n "$pid" ]; then
      kill "$pid" 2>/dev/null || true
      wait "$pid" 2>/dev/null || true
    fi
    subscribed=$(sed -n 's/^subscribed \([0-9]*\) of .*/\1/p' "$out/clients-$mode.txt" 2>/dev/null || true)
    [ "$mode" = none ] && subscribed=0
    secs=$(sed -n 's/.*"wall_seconds": *\([0-9.eE+-]*\).*/\1/p' "$run/summary.json")
    [ "$mode" = none ] || cmp -s "$out/run-none/episodes.mcap" "$run/episodes.mcap" ||
      { echo "error: the $mode run's episodes.mcap differs from the no-client run's" >&2; exit 1; }
    echo "$i,$mode,$([ "$mode" = none ] && echo 0 || echo "$n"),$secs,${subscribed:-0}" >>"$csv"
    echo "round $i $mode: ${secs} s ($([ "$mode" = none ] && echo "no client" || cat "$out/clients-$mode.txt"))" >&2
  done
done
awk -F, -v out="$out/ratio.json" -v flags="${flags[*]}" -v n="$repeats" -v clients="$n" -v max="$max" '
  NR > 1 { v[$2, ++c[$2]] = $4 }
  function med(m,   k, i, j, t, a) {
    k = c[m]; for (i = 1; i <= k; i++) a[i] = v[m, i]
    for (i = 1; i <= k; i++) for (j = i + 1; j <= k; j++) if (a[j] < a[i]) { t = a[i]; a[i] = a[j]; a[j] = t }
    return (k % 2) ? a[(k + 1) / 2] : (a[k / 2] + a[k / 2 + 1]) / 2
  }
  END {
    r = med("stalled") / med("none")
    printf "stalled/no-client training time, %d rounds, %d stalled clients (%s): median ratio %.3f (%.2f s / %.2f s)\n", n, clients, flags, r, med("stalled"), med("none")
    json = sprintf("{\"rounds\": %d, \"stalled_clients\": %d, \"train_flags\": \"%s\", \"median_none_s\": %.4f, \"median_stalled_s\": %.4f, \"stalled_ratio\": %.4f", n, clients, flags, med("none"), med("stalled"), r)
    if (c["uncapped"] > 0) {
      u = med("uncapped") / med("none")
      printf "with --live-max-clients %s: median ratio %.3f (%.2f s)\n", max, u, med("uncapped")
      json = json sprintf(", \"max_clients\": %s, \"median_uncapped_s\": %.4f, \"uncapped_ratio\": %.4f", max, med("uncapped"), u)
    }
    print json "}" > out
  }' "$csv"
