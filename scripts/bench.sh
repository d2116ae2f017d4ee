#!/usr/bin/env bash
# Whole-system benchmarks. Results go to benches/results/<YYYY-MM-DD>/ (or $BENCH_OUT).
#
#   scripts/bench.sh                  # all of the below
#   scripts/bench.sh transport [ARGS] # request/reply and observation transports side by side
#                                     # (iceoryx2, UDS, TCP, Zenoh; ~1-2 min); ARGS go to
#                                     # murmur-transport-bench, e.g. --blocks 20
#   scripts/bench.sh scaling [ARGS]   # the real swarm in realtime, circle, 4..64 agents,
#                                     # orca-intent selective vs broadcast (~8 min); ARGS go to
#                                     # benches/swarm_scaling.rs, e.g. --agents 4,16, or
#                                     # --policies orca-intent,learned (~13 min)
#   scripts/bench.sh latency [ARGS]   # per-agent decision latency of every policy (~1 min)
#   scripts/bench.sh soak [ARGS]      # one 10-minute realtime swarm of 50 agents with memory,
#                                     # descriptors and misses sampled every 10 s (~11 min; not
#                                     # in `all`); ARGS go to benches/soak.sh, e.g. --minutes 2
#
# CARGO_TARGET_DIR defaults to /work/target-transport (outside the repo, so these release builds
# do not block other builds); override it in the environment.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/work/target-transport}"
OUT="${BENCH_OUT:-$ROOT/benches/results/$(date +%F)}"
JOBS="${BENCH_JOBS:-2}"

machine() {
    # Which invocation ran when and under what load (transport also writes machine.txt).
    {
        echo "== $(date -u '+%F %T') UTC: scripts/bench.sh $*"
        echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(nproc) cores"
        echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
        echo "kernel: $(uname -r)"
    } >> "$OUT/runs.txt"
}

transport() {
    echo "== building murmur-transport-bench (release, CARGO_TARGET_DIR=$CARGO_TARGET_DIR)" >&2
    local t0=$SECONDS
    nice -n 10 cargo build --release -j "$JOBS" -p murmur-transport-bench >&2
    local build_s=$((SECONDS - t0))
    echo "== transport (results -> $OUT)" >&2
    "$CARGO_TARGET_DIR/release/murmur-transport-bench" --out "$OUT" "$@"
    {
        echo "build (cargo build --release -j $JOBS, this invocation): ${build_s} s"
        echo "crate versions (Cargo.lock):"
        grep -A1 -E '^name = "(iceoryx2|zenoh|hdrhistogram|plotters)"$' Cargo.lock \
            | grep -E '^(name|version)' | paste - - | sed 's/^/  /'
    } >> "$OUT/machine.txt"
}

scaling() {
    scripts/setup_ort.sh >&2
    echo "== building the swarm (release) and benches/swarm_scaling.rs" >&2
    nice -n 10 cargo build --release -j "$JOBS" --bins >&2
    echo "== swarm scaling (results -> $OUT)" >&2
    cargo bench -j "$JOBS" --bench swarm_scaling -- --out "$OUT" "$@"
}

latency() {
    scripts/setup_ort.sh >&2
    echo "== decision latency (results -> $OUT)" >&2
    cargo bench -j "$JOBS" --bench decision_latency -- --out "$OUT" "$@"
}

soak() {
    scripts/setup_ort.sh >&2
    echo "== building the swarm (release)" >&2
    nice -n 10 cargo build --release -j "$JOBS" --bins >&2
    echo "== soak (results -> $OUT/soak)" >&2
    MURMUR_BIN="$CARGO_TARGET_DIR/release/murmur" benches/soak.sh --out "$OUT/soak" "$@"
}

mkdir -p "$OUT"
what="${1:-all}"
[ $# -gt 0 ] && shift
machine "$what" "$@"
case "$what" in
    transport) transport "$@" ;;
    scaling) scaling "$@" ;;
    latency) latency "$@" ;;
    soak) soak "$@" ;;
    all) transport; scaling; latency ;;
    *) echo "bench.sh: unknown benchmark \"$what\" (expected transport, scaling, latency, soak or nothing for all but soak)" >&2; exit 2 ;;
esac
