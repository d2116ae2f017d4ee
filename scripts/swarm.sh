#!/usr/bin/env bash
# Runs a swarm: builds murmur in release on first use, then runs it with the given arguments.
# Until the multi-process `murmur run` lands this runs the in-process evaluation; with no
# arguments, a 16-agent ORCA circle (one seed) with its table, results.json and plot.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked --bin murmur >&2
if [ $# -eq 0 ]; then
  set -- --scenario circle --agents 16 --policy orca --seeds 1 --out runs/swarm
fi
exec target/release/murmur eval "$@"
