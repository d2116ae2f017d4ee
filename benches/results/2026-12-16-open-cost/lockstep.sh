#!/usr/bin/env bash
# Lockstep swarm against the in-process runner on the same episode (circle, seed 1), wall
# seconds, and the swarm's start-up / ticking split (summary.json startup_s, ticking_s); then
# the realtime request path (--sched realtime, dt 100 ms, comm deadline 20 ms).
# Run from the repository root after `cargo build --release --bins`, nothing else running:
#   benches/results/2026-12-16-open-cost/lockstep.sh > benches/results/2026-12-16-open-cost/results.md
set -euo pipefail
echo "| episode | in-process s | lockstep s | ratio | start-up s | ticking s | ticks | SR |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|"
B=target/release
OUT=${OUT:-/tmp/lockratio}; mkdir -p $OUT
for p in orca-intent learned; do
  for n in 16 50; do
    t0=$(date +%s.%N)
    $B/murmur eval --scenario circle --agents "$n" --policy "$p" --seed 1 --seeds 1 --no-plot --out "$OUT/eval-$p-$n" >/dev/null 2>&1
    t1=$(date +%s.%N)
    $B/murmur run --scenario circle --agents "$n" --policy "$p" --comm selective --mode lockstep --seed 1 --out "$OUT/lock-$p-$n" >/dev/null 2>&1
    t2=$(date +%s.%N)
    python3 - "$OUT/lock-$p-$n/summary.json" "$OUT/eval-$p-$n/results.json" <<PY
import json, sys
s = json.load(open(sys.argv[1])); a=$t1-$t0; b=$t2-$t1
print(f"| circle $n $p | {a:.2f} | {b:.2f} | {b/a:.1f}x | {s['startup_s']:.2f} | {s['ticking_s']:.2f} | {s['ticks']} | {s['sr']:.2f} |")
PY
  done
done
echo
echo "| realtime run | SR | requests | timed out | RTT p50 ms | p90 | p99 | max | deadline misses | start-up s |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
for cfg in "50 learned broadcast" "50 orca-intent selective" "64 orca-intent selective" "32 orca-intent broadcast"; do
  set -- $cfg
  d="$OUT/rt-$1-$2-$3"
  $B/murmur run --scenario circle --agents "$1" --policy "$2" --comm "$3" --mode realtime \
    --sched realtime --seed 1 --out "$d" >/dev/null 2>&1
  python3 - "$d/summary.json" "$1 $2 $3" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
l, r = s["latency_us"], s["requests"]
f = lambda v: "-" if v is None else f"{v / 1000:.2f}"
print(f"| {sys.argv[2]} | {s['sr']:.2f} | {r['sent']} | {r['timed_out']} | {f(l['p50'])} | {f(l['p90'])} | "
      f"{f(l['p99'])} | {f(l['max'])} | {s['deadline_misses']} | {s['startup_s']:.2f} |")
PY
done
