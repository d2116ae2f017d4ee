"""Training curves as a PNG (matplotlib, Agg backend: no display needed).

`write_curves(csv_path, png_path)` (or a list of CSVs, parent runs first: `python plot.py OUT.png
PARENT.csv FORK.csv`, or `python plot.py OUT.png --lineage CKPT` to find them from a checkpoint)
draws one panel per metric group against agent-steps: episode return; SR / CR / TR; NCR and link
rate; the losses (PPO's policy and value loss, imitate.py's cross-entropy). A metric that none of
the CSVs has is left out, so a PPO run, a DAgger run and a lineage of both each get the lines
they have.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import runs  # beside this file, on sys.path whether plot.py is run or imported

# (panel title, [(legend name, CSV column), ...])
PANELS = [
    ("episode return", [("return", "ep_return")]),
    ("SR / CR / TR", [("SR", "sr"), ("CR", "cr"), ("TR", "tr")]),
    ("NCR / link rate", [("NCR", "ncr"), ("link rate", "link_rate")]),
    ("losses", [("policy", "pg_loss"), ("value", "v_loss"), ("cross-entropy", "ce_loss")]),
]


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
    curve of a shipped model ends there even if its run went on. It stops at a parent whose
    run directory is gone (a fork of a shipped model on a fresh clone). `load` reads a checkpoint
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
            if not exists(path):
                break  # another machine's run: its curve is gone, the runs after it remain
        ck = load(path)
        update = ck["state"]["update"] if update is None else update
        csvs.insert(0, run_dir_of(ck["args"]) / "train.csv")
        path = ck["state"].get("parent", "")
    return csvs, update


def _column(rows: list[dict], key: str) -> list[float]:
    """The column as floats, NaN where a row has no value (a gap in the line)."""
    return [float(r[key]) if r.get(key, "") not in ("", "nan", None) else math.nan for r in rows]


def write_curves(csv_path: str | list[str], png_path: str, title: str = "", until: int | None = None) -> None:
    rows = lineage_rows([csv_path] if isinstance(csv_path, str) else list(csv_path), until)
    xs = _column(rows, "agent_steps")
    fig = Figure(figsize=(10, 7), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    if title:
        fig.suptitle(title)
    for ax, (panel_title, series) in zip(fig.subplots(2, 2).flat, PANELS):
        ax.set_title(panel_title)
        ax.set_xlabel("agent-steps")
        ax.grid(alpha=0.3)
        drawn = 0
        for name, key in series:
            ys = _column(rows, key)
            if any(math.isfinite(y) for y in ys):
                ax.plot(xs, ys, label=name, linewidth=1.2, marker="o" if len(xs) == 1 else None)
                drawn += 1
        if drawn:
            ax.legend(loc="best", fontsize="small")
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    fig.savefig(png_path, format="png")


def write_group_curves(groups_csv: str | Path, png_path: str, title: str = "") -> bool:
    """SR and CR of every training group and scenario (train.py's groups.csv) against
    agent-steps, one line each: a collapse of one group is plain here and hidden in the mixed
    curve of train.png. Returns False (and writes nothing) when the CSV has no rows yet."""
    with open(groups_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return False
    keys = list(dict.fromkeys(r["group"] for r in rows))
    fig = Figure(figsize=(12, 5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    if title:
        fig.suptitle(title)
    axes = fig.subplots(1, 2)
    for ax, (col, name) in zip(axes, (("sr", "SR"), ("cr", "CR"))):
        ax.set_title(f"{name} by group (last episodes of each)")
        ax.set_xlabel("agent-steps")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        for k in keys:
            mine = [r for r in rows if r["group"] == k]
            ax.plot(_column(mine, "agent_steps"), _column(mine, col), label=k, linewidth=1.0)
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize="x-small")
    fig.savefig(png_path, format="png")
    return True


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[2] == "--lineage":
        # the shipped model's history: its run and the runs it was forked from, up to its update
        csvs, update = checkpoint_lineage(sys.argv[3])
        gone = [c for c in csvs if not c.exists()]  # runs of another machine: their curves are lost
        csvs = [c for c in csvs if c.exists()]
        if gone:
            print(f"plot.py: no {', '.join(map(str, gone))}: the curve starts later", file=sys.stderr)
        if not csvs:
            sys.exit(f"plot.py: no train.csv of {sys.argv[3]}'s runs on this machine")
        write_curves([str(c) for c in csvs], sys.argv[1],
                     " + ".join(c.parent.name for c in csvs) + f" to update {update}", until=update)
    elif len(sys.argv) >= 3 and not sys.argv[2].startswith("--"):
        # title: the run directories, parent first ("small + small8")
        write_curves(sys.argv[2:], sys.argv[1], " + ".join(Path(c).resolve().parent.name for c in sys.argv[2:]))
    else:
        sys.exit("usage: plot.py OUT.png TRAIN.csv [FORK.csv ...]   (parent runs first)\n"
                 "       plot.py OUT.png --lineage CHECKPOINT.pt      (that checkpoint's runs, up to its update)")
