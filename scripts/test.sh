#!/usr/bin/env bash
# The test command (README, CI): formatting, lints as errors, then every test.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}
echo "== ONNX Runtime library (from PyPI's onnxruntime wheel, cached outside the repo)"
MURMUR_ORT_DYLIB=$(scripts/setup_ort.sh)
export MURMUR_ORT_DYLIB
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy -D warnings (default members; the transport bench and the Python binding build on their own)"
cargo clippy --all-targets --locked -- -D warnings
echo "== cargo build --bins (the swarm tests spawn murmur-world and murmur-agent)"
cargo build --bins --locked
echo "== cargo test"
cargo test --all-targets --locked
echo "== training smoke test (Python env and binding cached under ~/.cache/murmur)"
MURMUR_SMOKE_REQUIRE_RUST=1 MURMUR_BIN_DIR="${CARGO_TARGET_DIR:-$(pwd)/target}/debug" scripts/train.sh --smoke
echo "== all tests passed"
