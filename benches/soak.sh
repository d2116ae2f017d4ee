#!/usr/bin/env bash
# Soak: one long realtime swarm (default 50 agents, orca-intent, selective, 10 minutes of wall
# time) with the memory (PSS, from /proc/PID/smaps_rollup), the open descriptors and the
# deadline misses of the world and every agent sampled every 10 s, so that a leak or a slow
# drift shows as a slope instead of hiding in an end-of-run total (issue 35, item 7).
#
#   benches/soak.sh [--agents N] [--minutes M] [--every S] [--out DIR]
#
# The episode is a circle whose robots drive at 1/30 of a metre per second, so that it lasts M
# minutes: a TOML scenario with the built-in circle's layout (noise-free) and max_ticks M*600.
# Writes DIR/samples.csv (time, pss_kb, fds, processes, misses), DIR/soak.png (the three curves),
# DIR/summary.json of the run and DIR/conditions.txt. Needs the release binaries (cargo build
# --release) and python3 with matplotlib (the training venv has it: scripts/train.sh --test).
set -euo pipefail
AGENTS=50 MINUTES=10 EVERY=10 OUT=""
while [ $# -gt 0 ]; do
  case "$1" in
    --agents) AGENTS=$2; shift 2 ;;
    --minutes) MINUTES=$2; shift 2 ;;
    --every) EVERY=$2; shift 2 ;;
    --out) OUT=$2; shift 2 ;;
    *) echo "usage: benches/soak.sh [--agents N] [--minutes M] [--every S] [--out DIR]" >&2; exit 2 ;;
  esac
done
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${OUT:-$ROOT/benches/results/$(date +%F)-soak}"
mkdir -p "$OUT"
BIN="${MURMUR_BIN:-$ROOT/target/release/murmur}"
[ -x "$BIN" ] || { echo "soak: $BIN missing: cargo build --release --bins" >&2; exit 2; }
PY="${MURMUR_CACHE:-$HOME/.cache/murmur}/venv/bin/python"
[ -x "$PY" ] || PY=python3
RUN="soak-$$"
TICKS=$((MINUTES * 600))
SCEN="$OUT/circle-slow.toml"
# The circle of architecture §5 (radius max(7, 1.25 n 2r / 2 pi)), antipodal goals, slow.
"$PY" - "$AGENTS" "$TICKS" > "$SCEN" <<'EOF'
import math, sys
n, ticks = int(sys.argv[1]), int(sys.argv[2])
r = max(7.0, 1.25 * n * 1.0 / (2 * math.pi))
print(f'name = "circle-slow"\nmax_ticks = {ticks}\n[defaults]\nradius = 0.5\nv_pref = {1/30:.6f}')
for k in range(n):
    a = 2 * math.pi * k / n
    print(f"[[agents]]\nstart = [{r*math.cos(a):.4f}, {r*math.sin(a):.4f}]\ngoal = [{-r*math.cos(a):.4f}, {-r*math.sin(a):.4f}]")
EOF
{
  echo "$(date -u '+%F %T') UTC: benches/soak.sh --agents $AGENTS --minutes $MINUTES --every $EVERY"
  echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(nproc) cores"
  echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "commit: $(git -C "$ROOT" rev-parse --short HEAD)"
} > "$OUT/conditions.txt"
"$BIN" run --scenario "$SCEN" --policy orca-intent --comm selective --mode realtime \
  --run-id "$RUN" --out "$OUT/run" > "$OUT/run.log" 2>&1 &
PID=$!
trap 'kill "$PID" 2>/dev/null || true' EXIT
echo "time_s,pss_kb,fds,processes,misses" > "$OUT/samples.csv"
START=$(date +%s)
while kill -0 "$PID" 2>/dev/null; do
  pss=0 fds=0 procs=0
  for p in $(pgrep -f -- "--run-id $RUN" || true); do
    [ "$p" = "$PID" ] && continue
    kb=$(awk '/^Pss:/ { print $2 }' "/proc/$p/smaps_rollup" 2>/dev/null || echo 0)
    n=$(ls "/proc/$p/fd" 2>/dev/null | wc -l)
    pss=$((pss + ${kb:-0})) fds=$((fds + n)) procs=$((procs + 1))
  done
  # The world's progress line (every 5 s) ends in "N deadline misses".
  misses=$({ grep -o '[0-9]* deadline misses' "$OUT/run.log" 2>/dev/null || true; } | tail -1 | cut -d' ' -f1)
  echo "$(( $(date +%s) - START )),$pss,$fds,$procs,${misses:-0}" >> "$OUT/samples.csv"
  sleep "$EVERY"
done
wait "$PID" && rc=0 || rc=$?
echo "exit code: $rc" >> "$OUT/conditions.txt"
cp "$OUT/run/summary.json" "$OUT/summary.json" 2>/dev/null || true
cp "$OUT/run/agent-0.log" "$OUT/agent-0.log" 2>/dev/null || true
# Keep the figures, not the 50 agent logs and the 6 000-frame recording.
rm -rf "$OUT/run"
"$PY" - "$OUT" <<'EOF' || echo "soak: no plot (matplotlib missing)" >&2
import csv, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
out = sys.argv[1]
rows = [r for r in csv.DictReader(open(f"{out}/samples.csv")) if int(r["processes"]) > 0]
t = [int(r["time_s"]) / 60 for r in rows]
fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
for a, key, label in zip(ax, ["pss_kb", "fds", "misses"], ["PSS, MB (all processes)", "open descriptors", "deadline misses (cumulative)"]):
    v = [int(r[key]) / (1024 if key == "pss_kb" else 1) for r in rows]
    a.plot(t, v)
    a.set_ylabel(label)
    a.grid(alpha=0.3)
ax[-1].set_xlabel("minutes")
fig.suptitle("soak: realtime swarm, orca-intent selective")
fig.tight_layout()
fig.savefig(f"{out}/soak.png", dpi=80)
EOF
echo "soak: wrote $OUT (exit code $rc)"
exit "$rc"
