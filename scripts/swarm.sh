#!/usr/bin/env bash
# Runs a swarm: a world process and one OS process per robot (`murmur run ARGS`).
# Sets itself up on a fresh machine: release build of the three binaries, and the ONNX Runtime
# library (from PyPI's onnxruntime wheel) that model-backed policies load.
# With no arguments: a 16-agent ORCA circle in realtime mode.
set -euo pipefail
cd "$(dirname "$0")/.."
MURMUR_ORT_DYLIB=$(scripts/setup_ort.sh)
export MURMUR_ORT_DYLIB
cargo build --release --locked --bins >&2
if [ $# -eq 0 ]; then
  set -- --scenario circle --agents 16 --policy orca --comm none --mode realtime --seed 0 --out runs/swarm
fi
exec target/release/murmur run "$@"
