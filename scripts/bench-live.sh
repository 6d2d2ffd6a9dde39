#!/usr/bin/env bash
# What `train --live` costs with no client connected: the same training run without and with
# `--live 127.0.0.1:0`, alternating, REPEATS pairs; the training time of each run is its
# summary.json `wall_seconds`. Prints the ratio live/plain of the medians and of the minima
# (goal: at most 1.05) and writes runs.csv and ratio.json to OUT.
#
#   scripts/bench-live.sh OUT [REPEATS] [extra train flags...]
#   e.g. scripts/bench-live.sh /tmp/bench-live 5 --env reacher --budget 200 --log-every 1
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/bench-live.sh OUT [REPEATS] [train flags...]}
repeats=${2:-5}
shift $(( $# >= 2 ? 2 : 1 ))
flags=("$@")
[ ${#flags[@]} -gt 0 ] || flags=(--env reacher --budget 200 --log-every 1 --seed 0)
case $repeats in '' | *[!0-9]* | 0) echo "error: REPEATS must be a positive integer, got '$repeats'" >&2; exit 1 ;; esac
bin=target/release/offbpg
cargo build --release --locked --bin offbpg >&2
mkdir -p "$out"
csv="$out/runs.csv"
echo "pair,mode,wall_seconds" >"$csv"
for i in $(seq 1 "$repeats"); do
  for mode in plain live; do
    run="$out/run-$mode"
    extra=()
    [ "$mode" = live ] && extra=(--live 127.0.0.1:0)
    "$bin" train "${flags[@]}" "${extra[@]}" --out "$run" --force -q >/dev/null
    secs=$(sed -n 's/.*"wall_seconds": *\([0-9.eE+-]*\).*/\1/p' "$run/summary.json")
    echo "$i,$mode,$secs" >>"$csv"
    echo "pair $i $mode: ${secs} s" >&2
  done
done
awk -F, -v out="$out/ratio.json" -v flags="${flags[*]}" -v n="$repeats" '
  NR > 1 { v[$2, ++c[$2]] = $3 }
  function med(m,   k, i, j, t, a) {
    k = c[m]; for (i = 1; i <= k; i++) a[i] = v[m, i]
    for (i = 1; i <= k; i++) for (j = i + 1; j <= k; j++) if (a[j] < a[i]) { t = a[i]; a[i] = a[j]; a[j] = t }
    return (k % 2) ? a[(k + 1) / 2] : (a[k / 2] + a[k / 2 + 1]) / 2
  }
  function mn(m,   i, x) { x = v[m, 1]; for (i = 2; i <= c[m]; i++) if (v[m, i] < x) x = v[m, i]; return x }
  END {
    rmed = med("live") / med("plain"); rmin = mn("live") / mn("plain")
    printf "live/plain training time, %d alternating pairs (%s): median ratio %.3f, min ratio %.3f\n", n, flags, rmed, rmin
    printf "{\"pairs\": %d, \"train_flags\": \"%s\", \"median_plain_s\": %.4f, \"median_live_s\": %.4f, \"median_ratio\": %.4f, \"min_ratio\": %.4f}\n", n, flags, med("plain"), med("live"), rmed, rmin > out
  }' "$csv"
