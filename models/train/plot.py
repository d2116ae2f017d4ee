"""Training curves as a PNG with nothing but numpy and zlib (matplotlib is not in the venv).

`write_curves(csv_path, png_path)` (or a list of CSVs, parent runs first: `python plot.py OUT.png
PARENT.csv FORK.csv`, or `python plot.py OUT.png --lineage CKPT` to find them from a checkpoint)
draws one panel per metric group against agent-steps:
episode return; SR / CR / TR; NCR and link rate; policy / value loss. Each panel has a frame,
the min and max of its y range and the x range written in a 3×5 pixel font, and a legend of
coloured names.
"""

from __future__ import annotations

import csv
import math
import struct
import sys
import zlib
from pathlib import Path

import numpy as np

import runs  # beside this file, on sys.path whether plot.py is run or imported

# 3×5 glyphs, rows top to bottom, 3 bits per row (MSB = left).
_FONT = {
    "0": [7, 5, 5, 5, 7], "1": [2, 6, 2, 2, 7], "2": [7, 1, 7, 4, 7], "3": [7, 1, 7, 1, 7],
    "4": [5, 5, 7, 1, 1], "5": [7, 4, 7, 1, 7], "6": [7, 4, 7, 5, 7], "7": [7, 1, 1, 1, 1],
    "8": [7, 5, 7, 5, 7], "9": [7, 5, 7, 1, 7], ".": [0, 0, 0, 0, 2], "-": [0, 0, 7, 0, 0],
    "+": [0, 2, 7, 2, 0], "e": [0, 7, 7, 4, 7], " ": [0, 0, 0, 0, 0], "/": [1, 1, 2, 4, 4],
    "_": [0, 0, 0, 0, 7], ":": [0, 2, 0, 2, 0], "(": [1, 2, 2, 2, 1], ")": [4, 2, 2, 2, 4],
    "A": [2, 5, 7, 5, 5], "B": [6, 5, 6, 5, 6], "C": [7, 4, 4, 4, 7], "D": [6, 5, 5, 5, 6],
    "E": [7, 4, 6, 4, 7], "F": [7, 4, 6, 4, 4], "G": [7, 4, 5, 5, 7], "H": [5, 5, 7, 5, 5],
    "I": [7, 2, 2, 2, 7], "J": [1, 1, 1, 5, 7], "K": [5, 5, 6, 5, 5], "L": [4, 4, 4, 4, 7],
    "M": [5, 7, 7, 5, 5], "N": [6, 5, 5, 5, 5], "O": [7, 5, 5, 5, 7], "P": [7, 5, 7, 4, 4],
    "Q": [7, 5, 5, 7, 1], "R": [7, 5, 6, 5, 5], "S": [7, 4, 7, 1, 7], "T": [7, 2, 2, 2, 2],
    "U": [5, 5, 5, 5, 7], "V": [5, 5, 5, 5, 2], "W": [5, 5, 7, 7, 5], "X": [5, 5, 2, 5, 5],
    "Y": [5, 5, 2, 2, 2], "Z": [7, 1, 2, 4, 7],
}

COLORS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14)]


class Canvas:
    def __init__(self, w: int, h: int):
        self.img = np.full((h, w, 3), 255, dtype=np.uint8)

    def text(self, x: int, y: int, s: str, color=(0, 0, 0), scale: int = 2):
        for ch in s:
            g = _FONT.get(ch) or _FONT.get(ch.upper()) or _FONT[" "]
            for r, bits in enumerate(g):
                for c in range(3):
                    if bits & (4 >> c):
                        self.img[y + r * scale:y + (r + 1) * scale, x + c * scale:x + (c + 1) * scale] = color
            x += 4 * scale

    def line(self, x0, y0, x1, y1, color, width: int = 1):
        n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        xs = np.linspace(x0, x1, n).round().astype(int)
        ys = np.linspace(y0, y1, n).round().astype(int)
        h, w, _ = self.img.shape
        for dx in range(-(width // 2), width - width // 2):
            for dy in range(-(width // 2), width - width // 2):
                xx, yy = np.clip(xs + dx, 0, w - 1), np.clip(ys + dy, 0, h - 1)
                self.img[yy, xx] = color

    def rect(self, x0, y0, x1, y1, color=(0, 0, 0)):
        self.line(x0, y0, x1, y0, color)
        self.line(x1, y0, x1, y1, color)
        self.line(x1, y1, x0, y1, color)
        self.line(x0, y1, x0, y0, color)

    def save_png(self, path: str):
        h, w, _ = self.img.shape
        raw = b"".join(b"\x00" + self.img[r].tobytes() for r in range(h))

        def chunk(tag: bytes, data: bytes) -> bytes:
            return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

        png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
        png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
        with open(path, "wb") as f:
            f.write(png)


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "NAN"
    if v != 0 and (abs(v) >= 1e4 or abs(v) < 1e-2):
        return f"{v:.1e}"
    return f"{v:.2f}"


def panel(cv: Canvas, x0, y0, w, h, title, xs, series):
    """series: list of (name, ys)."""
    cv.text(x0, y0 - 14, title)
    cv.rect(x0, y0, x0 + w, y0 + h)
    xs = np.asarray(xs, dtype=float)
    allv = np.concatenate([np.asarray(s, dtype=float) for _, s in series]) if series else np.array([])
    allv = allv[np.isfinite(allv)]
    if len(xs) == 0 or len(allv) == 0:
        cv.text(x0 + 8, y0 + h // 2, "NO DATA")
        return
    lo, hi = float(allv.min()), float(allv.max())
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    xlo, xhi = float(xs.min()), float(xs.max())
    if xhi - xlo < 1e-12:
        xhi = xlo + 1
    cv.text(x0 + 4, y0 + 4, _fmt(hi), (90, 90, 90))
    cv.text(x0 + 4, y0 + h - 14, _fmt(lo), (90, 90, 90))
    cv.text(x0, y0 + h + 6, _fmt(xlo), (90, 90, 90))
    cv.text(x0 + w - 60, y0 + h + 6, _fmt(xhi), (90, 90, 90))
    for k, (name, ys) in enumerate(series):
        ys = np.asarray(ys, dtype=float)
        color = COLORS[k % len(COLORS)]
        cv.text(x0 + w - 110, y0 + 6 + 14 * k, name, color)
        px = x0 + (xs - xlo) / (xhi - xlo) * w
        py = y0 + h - (ys - lo) / (hi - lo) * h
        ok = np.isfinite(py)
        for i in range(len(xs) - 1):
            if ok[i] and ok[i + 1]:
                cv.line(px[i], py[i], px[i + 1], py[i + 1], color, width=2)
            elif ok[i] and len(xs) == 1:
                cv.line(px[i], py[i], px[i], py[i], color, width=3)


def lineage_rows(csv_paths: list[str], until: int | None = None) -> list[dict]:
    """The rows of a run and the runs it was forked from (`--init-from`), oldest first: each
    earlier CSV is cut where the next one begins, so the curve is the history of the last run's
    weights, not of the parent's own continuation. With `until`, rows after that update are
    dropped (a checkpoint's curve ends at its update even if its run went on)."""
    rows: list[dict] = []
    for path in csv_paths:
        with open(path) as f:
            nxt = list(csv.DictReader(f))
        if nxt:
            first = int(nxt[0]["update"])
            rows = [r for r in rows if int(r["update"]) < first]
        rows += nxt
    return rows if until is None else [r for r in rows if int(r["update"]) <= until]


def run_dir_of(args: dict) -> Path:
    """Where train.py put the run whose checkpoint has these `args` (its --run-dir or the default)."""
    return runs.run_dir(args["run_name"], args.get("run_dir"))


def checkpoint_lineage(ckpt: str | Path, load=None, exists=None) -> tuple[list[Path], int]:
    """The train.csv of the checkpoint's run and of every run it was forked from (the `parent`
    that train.py records in a fork's state), oldest first, and the checkpoint's update: the
    curve of a shipped model ends there even if its run went on. `load` reads a checkpoint
    (default torch.load; tests pass a dict lookup) and `exists` says whether a path is there."""
    if load is None:
        import torch

        load = lambda p: torch.load(p, map_location="cpu", weights_only=False)  # noqa: E731
    exists = exists or (lambda p: Path(p).exists())
    csvs: list[Path] = []
    seen: set[str] = set()
    path, update = str(ckpt), None
    while path:
        if path in seen:
            raise ValueError(f"checkpoint lineage loops at {path}")
        seen.add(path)
        if update is not None and not exists(path):
            # A parent recorded before forks kept a copy (parent.pt) may have been rotated away
            # by its run; train.py writes every checkpoint into its run's directory, so that
            # run's latest.pt has the same run and the same ancestry.
            path = str(Path(path).parent / "latest.pt")
        ck = load(path)
        update = ck["state"]["update"] if update is None else update
        csvs.insert(0, run_dir_of(ck["args"]) / "train.csv")
        path = ck["state"].get("parent", "")
    return csvs, update


def write_curves(csv_path: str | list[str], png_path: str, title: str = "", until: int | None = None) -> None:
    rows = lineage_rows([csv_path] if isinstance(csv_path, str) else list(csv_path), until)
    col = lambda k: [float(r[k]) if r.get(k, "") not in ("", "nan") else float("nan") for r in rows]  # noqa: E731
    xs = col("agent_steps")
    cv = Canvas(1000, 700)
    if title:
        cv.text(20, 8, title.upper())
    groups = [
        ("EPISODE RETURN", [("RETURN", col("ep_return"))]),
        ("SR CR TR", [("SR", col("sr")), ("CR", col("cr")), ("TR", col("tr"))]),
        ("NCR / LINK RATE", [("NCR", col("ncr"))]),
        ("LOSSES", [("PG", col("pg_loss")), ("V", col("v_loss"))]),
    ]
    for i, (t, s) in enumerate(groups):
        r, c = divmod(i, 2)
        panel(cv, 60 + c * 480, 50 + r * 330, 420, 260, t, xs, s)
    cv.text(420, 680, "AGENT STEPS", (90, 90, 90))
    cv.save_png(png_path)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[2] == "--lineage":
        # the shipped model's history: its run and the runs it was forked from, up to its update
        csvs, update = checkpoint_lineage(sys.argv[3])
        write_curves([str(c) for c in csvs], sys.argv[1],
                     " + ".join(c.parent.name for c in csvs) + f" to update {update}", until=update)
    elif len(sys.argv) >= 3 and not sys.argv[2].startswith("--"):
        # title: the run directories, parent first ("small + small8")
        write_curves(sys.argv[2:], sys.argv[1], " + ".join(Path(c).resolve().parent.name for c in sys.argv[2:]))
    else:
        sys.exit("usage: plot.py OUT.png TRAIN.csv [FORK.csv ...]   (parent runs first)\n"
                 "       plot.py OUT.png --lineage CHECKPOINT.pt      (that checkpoint's runs, up to its update)")
