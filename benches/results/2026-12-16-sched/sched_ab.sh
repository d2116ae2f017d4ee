#!/usr/bin/env bash
# Realtime swarms with --sched default against --sched realtime, interleaved, one episode each
# (circle, seed 1, dt 100 ms, comm deadline 20 ms), then lockstep against the in-process runner.
# Run from the repository root after `cargo build --release --bins`; nothing else running.
#   benches/results/2026-12-16-sched/sched_ab.sh > benches/results/2026-12-16-sched/results.md
set -euo pipefail
B=target/release
OUT=${OUT:-/tmp/sched-ab}
mkdir -p "$OUT"
row() { python3 - "$1" "$2" <<'PY'
import json, sys
s = json.load(open(sys.argv[1] + "/summary.json"))
l, r = s["latency_us"], s["requests"]
f = lambda v: "-" if v is None else f"{v / 1000:.2f}"
print(f"| {sys.argv[2]} | {s['sched']['server']} | {s['sr']:.2f} | {r['sent']} | {r['timed_out']} | "
      f"{f(l['p50'])} | {f(l['p90'])} | {f(l['p99'])} | {f(l['max'])} | {s['deadline_misses']} |")
PY
}
echo "| run | server class | SR | requests | timed out | RTT p50 ms | p90 | p99 | max | deadline misses |"
echo "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
for cfg in "50 learned broadcast" "50 orca-intent selective" "64 orca-intent selective" \
           "32 orca-intent broadcast" "16 orca-intent selective"; do
  set -- $cfg
  for sched in default realtime; do
    d="$OUT/$1-$2-$3-$sched"
    $B/murmur run --scenario circle --agents "$1" --policy "$2" --comm "$3" --mode realtime \
      --sched "$sched" --seed 1 --out "$d" >/dev/null 2>&1
    row "$d" "$1 $2 $3, --sched $sched"
  done
done
echo
echo "| lockstep vs in-process (wall s) | in-process | lockstep | ratio |"
echo "|---|---:|---:|---:|"
for p in orca-intent learned; do
  for n in 16 50; do
    t0=$(date +%s.%N)
    $B/murmur eval --scenario circle --agents "$n" --policy "$p" --seed 1 --seeds 1 --no-plot \
      --out "$OUT/eval-$p-$n" >/dev/null 2>&1
    t1=$(date +%s.%N)
    $B/murmur run --scenario circle --agents "$n" --policy "$p" --comm selective --mode lockstep \
      --seed 1 --out "$OUT/lock-$p-$n" >/dev/null 2>&1
    t2=$(date +%s.%N)
    python3 -c "a=$t1-$t0; b=$t2-$t1; print(f'| circle $n $p | {a:.2f} | {b:.2f} | {b/a:.1f}x |')"
  done
done
