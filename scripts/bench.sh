#!/usr/bin/env bash
# Benchmarks. Writes into benches/results/<YYYY-MM-DD>/.
#
#   scripts/bench.sh                 # transport benchmark with its defaults (~1-2 min)
#   scripts/bench.sh --blocks 20     # extra arguments go to murmur-transport-bench
#
# CARGO_TARGET_DIR defaults to /work/target-transport (outside the repo, so this build does
# not block other builds); override it in the environment. BENCH_OUT overrides the output dir.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/work/target-transport}"
OUT="${BENCH_OUT:-$ROOT/benches/results/$(date +%F)}"
JOBS="${BENCH_JOBS:-2}"

transport() {
    echo "== building murmur-transport-bench (release, CARGO_TARGET_DIR=$CARGO_TARGET_DIR)" >&2
    local t0=$SECONDS
    nice -n 10 cargo build --release -j "$JOBS" -p murmur-transport-bench >&2
    local build_s=$((SECONDS - t0))
    mkdir -p "$OUT"
    echo "== running (results -> $OUT)" >&2
    "$CARGO_TARGET_DIR/release/murmur-transport-bench" --out "$OUT" "$@"
    {
        echo "build (cargo build --release -j $JOBS, this invocation): ${build_s} s"
        echo "crate versions (Cargo.lock):"
        grep -A1 -E '^name = "(iceoryx2|zenoh|hdrhistogram|plotters)"$' Cargo.lock \
            | grep -E '^(name|version)' | paste - - | sed 's/^/  /'
    } >> "$OUT/machine.txt"
}

swarm_scaling() {
    # TODO: swarm scaling benchmark (N agent processes, world tick and request latency vs N).
    echo "swarm scaling: not yet: needs murmur run"
    return 0
}

transport "$@"
swarm_scaling
