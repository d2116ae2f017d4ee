#!/usr/bin/env bash
# Lockstep swarm wall time against the in-process runner on the same episode (circle, seed 1),
# under both agent scheduling policies: --sched realtime (SCHED_FIFO message servers and reply
# waits, the lockstep default until 2026-12-17) and --sched default (the lockstep default now).
# Columns: wall s (in-process, then each swarm), ratio to in-process, start-up / ticking s
# (summary.json), CPU s of the whole run (user + sys of the world and its agents, GNU time).
# Run from the repository root after `cargo build --release --bins`, nothing else running:
#   benches/results/2026-12-17-lockstep-sched/lockstep.sh [REPS] > benches/results/2026-12-17-lockstep-sched/results.md
set -euo pipefail
REPS=${1:-2}
B=target/release
OUT=${OUT:-/tmp/lockstep-sched}; mkdir -p "$OUT"
echo "| episode | rep | in-process s | sched | lockstep s | ratio | start-up s | ticking s | CPU s (user + sys) |"
echo "|---|---:|---:|---|---:|---:|---:|---:|---:|"
for rep in $(seq 1 "$REPS"); do
  for p in orca-intent learned; do
    for n in 16 50; do
      t0=$(date +%s.%N)
      $B/murmur eval --scenario circle --agents "$n" --policy "$p" --seed 1 --seeds 1 --no-plot --out "$OUT/eval-$p-$n" >/dev/null 2>&1
      t1=$(date +%s.%N)
      inproc=$(python3 -c "print(f'{$t1-$t0:.2f}')")
      for sched in realtime default; do
        d="$OUT/lock-$p-$n-$sched"
        /usr/bin/time -f "%e %U %S" -o "$OUT/time.txt" $B/murmur run --scenario circle --agents "$n" --policy "$p" \
          --comm selective --mode lockstep --sched "$sched" --seed 1 --out "$d" >/dev/null 2>&1
        python3 - "$d/summary.json" "$OUT/time.txt" "$p" "$n" "$rep" "$inproc" "$sched" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); wall, user, sys_ = map(float, open(sys.argv[2]).read().split())
p, n, rep, inproc, sched = sys.argv[3:8]; inproc = float(inproc)
print(f"| circle {n} {p} | {rep} | {inproc:.2f} | {sched} | {wall:.2f} | {wall / inproc:.1f}x | {s['startup_s']:.2f} | "
      f"{s['ticking_s']:.2f} | {user + sys_:.2f} ({user:.2f} + {sys_:.2f}) |")
PY
      done
    done
  done
done
