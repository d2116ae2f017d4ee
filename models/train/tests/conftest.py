"""Shared fixtures: the training directory on sys.path, and the Rust reference binary
`murmur-features` (built with cargo into $CARGO_TARGET_DIR, default /work/target-py)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

TRAIN = Path(__file__).resolve().parents[1]
REPO = TRAIN.parents[1]
sys.path.insert(0, str(TRAIN))


@pytest.fixture(scope="session")
def features_bin() -> Path:
    exe = os.environ.get("MURMUR_FEATURES_BIN")
    if exe:
        return Path(exe)
    target = Path(os.environ.get("CARGO_TARGET_DIR", "/work/target-py"))
    # `cargo build` is a no-op when up to date; it must not link libpython (no `python` feature).
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "murmur-py", "--no-default-features", "--bin", "murmur-features"],
        cwd=REPO, check=True, env={**os.environ, "CARGO_TARGET_DIR": str(target)},
    )
    return target / "release" / "murmur-features"
