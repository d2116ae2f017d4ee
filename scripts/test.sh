#!/usr/bin/env bash
# The test command (README, CI): formatting, lints as errors, then every test.
#   scripts/test.sh           everything CI runs (Rust, then the Python training smoke test)
#   scripts/test.sh --quick   Rust only: fmt, clippy, build, cargo test (no Python env needed)
set -euo pipefail
QUICK=0
case "${1:-}" in
  --quick) QUICK=1 ;;
  "") ;;
  *) echo "usage: scripts/test.sh [--quick]" >&2; exit 2 ;;
esac
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}
echo "== ONNX Runtime library (from PyPI's onnxruntime wheel, cached outside the repo)"
MURMUR_ORT_DYLIB=$(scripts/setup_ort.sh)
export MURMUR_ORT_DYLIB
echo "== network tools for the cross-host tests (iproute2 and nftables, from Debian)"
if ! command -v nft >/dev/null || ! command -v ip >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q iproute2 nftables >/dev/null || { apt-get update -q >/dev/null && apt-get install -y -q iproute2 nftables >/dev/null; }
  else
    echo "tests/swarm_hosts.rs needs ip and nft (root: apt-get install iproute2 nftables)" >&2
  fi
fi
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy -D warnings (default members; the transport bench and the Python binding build on their own)"
cargo clippy --all-targets --locked -- -D warnings
echo "== cargo build --bins (the swarm tests spawn murmur-world and murmur-agent)"
cargo build --bins --locked
echo "== cargo test"
cargo test --all-targets --locked
echo "== cargo test -p murmur-py (the binding's own tests, without pyo3: it is not a default member)"
cargo test -p murmur-py --no-default-features --locked
if [ "$QUICK" = 1 ]; then
  echo "== Rust tests passed (--quick: the training smoke test was skipped)"
  exit 0
fi
echo "== training smoke test (Python env and binding cached under ~/.cache/murmur)"
MURMUR_SMOKE_REQUIRE_RUST=1 MURMUR_BIN_DIR="${CARGO_TARGET_DIR:-$(pwd)/target}/debug" scripts/train.sh --smoke
echo "== all tests passed"
