"""Where training runs live: one definition for train.py, export.py and plot.py.

Kept in its own module without torch, so that plot.py (and the scripts that call it) can find a
run without importing the trainer."""

from __future__ import annotations

from pathlib import Path

TRAIN_ROOT = Path.home() / ".cache" / "murmur" / "train"


def run_dir(run_name: str, explicit: str | Path | None = "") -> Path:
    """The run directory: `explicit` (a --run-dir) if given, else TRAIN_ROOT/run_name."""
    return Path(explicit or TRAIN_ROOT / run_name).expanduser()
