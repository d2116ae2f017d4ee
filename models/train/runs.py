"""Where training runs live and what they write: one definition for train.py, imitate.py,
export.py and plot.py (run directories, flags, the CSV log, the rolling metrics).

Kept in its own module without torch, so that plot.py (and the scripts that call it) can find a
run without importing the trainer."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import signal
import sys
from pathlib import Path
from typing import Callable

TRAIN_ROOT = Path.home() / ".cache" / "murmur" / "train"


def run_dir(run_name: str, explicit: str | Path | None = "") -> Path:
    """The run directory: `explicit` (a --run-dir) if given, else TRAIN_ROOT/run_name."""
    return Path(explicit or TRAIN_ROOT / run_name).expanduser()


def stop_on_signals(step: str) -> tuple[list[str], Callable[[], None]]:
    """SIGTERM / Ctrl-C ask a training loop to stop after the `step` in flight (it checkpoints
    and exits 0; a second signal aborts at once), so a stopped session loses nothing of a
    background run. Returns the list the loop checks (non-empty once asked) and a function that
    puts the previous handlers back."""
    stopping: list[str] = []

    def on_signal(signum, _frame):
        if stopping:
            raise KeyboardInterrupt
        stopping.append(signal.Signals(signum).name)
        print(f"{stopping[0]}: stopping after this {step}", flush=True)

    handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}

    def restore():
        for sig, h in handlers.items():
            signal.signal(sig, h)

    return stopping, restore


@dataclasses.dataclass(frozen=True)
class Group:
    """One --groups entry: a BatchEnv of `agents` robots, one environment per scenario, at robot
    radius `radius` (None: the scenario's own, 0.5 m for the crowds), its robots sensing each
    other through `sensing` (a `murmur eval --sensing` preset: full, lidar, ...)."""

    agents: int
    scenarios: list[str]
    radius: float | None = None
    sensing: str = "full"
    subgoals: bool | None = None  # None: the run's --subgoals

    def __str__(self) -> str:
        at = f" (radius {self.radius:g} m)" if self.radius is not None else ""
        sees = f" under {self.sensing} sensing" if self.sensing != "full" else ""
        routed = " with subgoals" if self.subgoals else ""
        return f"{self.agents} agents on {' / '.join(self.scenarios)}{at}{sees}{routed}"


def parse_groups(spec: str) -> list[Group]:
    """`"4:free+narrow;9@0.6:formation;16/lidar,subgoals:doorway"` -> [Group(4, ["free", "narrow"]),
    Group(9, ["formation"], 0.6), Group(16, ["doorway"], None, "lidar", True)]: one BatchEnv per
    group, one environment per scenario, `@R` sets the robot radius (the formations of the paper
    suite run at 0.4-0.6 m), `/OPTIONS` (comma separated) the sensing model (default full; the
    binding checks the name) and `subgoals` / `nosubgoals` (default: the run's --subgoals: with
    subgoals on every map, narrow's robots all met at the gap's mouth).
    Exits naming the bad part."""
    out = []
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        head, _, scen = part.partition(":")
        head, slash, options = head.partition("/")
        agents, at, radius = head.partition("@")
        opts = [o.strip() for o in options.split(",")] if slash else []
        if (not agents.isdigit() or int(agents) < 1 or not scen or (at and not radius)
                or (slash and not all(opts))):
            sys.exit(f"--groups: {part!r} is not AGENTS[@RADIUS][/OPTION,...]:scenario+scenario")
        subgoals = None
        sensing = "full"
        for o in opts:
            if o in ("subgoals", "nosubgoals"):
                subgoals = o == "subgoals"
            else:
                sensing = o
        r = None
        if at:
            try:
                r = float(radius)
            except ValueError:
                r = math.nan
            if not (math.isfinite(r) and r > 0):
                sys.exit(f"--groups: {part!r}: radius {radius!r} is not a number of metres > 0")
        out.append(Group(int(agents), scen.split("+"), r, sensing, subgoals))
    if not out:
        sys.exit("--groups: empty")
    return out


def flag(default, help: str):
    """A field of an Args dataclass with the help text its --flag shows."""
    return dataclasses.field(default=default, metadata={"help": help})


def parse_dataclass_args(cls, argv, smoke: dict, description: str):
    """Every field of the dataclass `cls` as a `--flag` (bools as --x / --no-x) with the help of
    its `flag(...)` and its default. Returns the arguments (defaults, then `smoke` if --smoke was
    given, then the flags given) and the flags actually given (a resume overrides the
    checkpoint's values with exactly those)."""
    p = argparse.ArgumentParser(description=description)
    for f in dataclasses.fields(cls):
        if "help" not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name}: declare it with runs.flag(default, help)")
        flag_name = "--" + f.name.replace("_", "-")
        # argparse %-formats help texts; the default is given here since the parser's is None
        help_text = f"{f.metadata['help']} (default: {f.default!r})".replace("%", "%%")
        if f.type in ("bool", bool):
            p.add_argument(flag_name, action=argparse.BooleanOptionalAction, default=None, help=help_text)
        else:
            p.add_argument(flag_name, type={"int": int, "float": float, "str": str}.get(f.type, str), default=None,
                           help=help_text)
    given = {k: v for k, v in vars(p.parse_args(argv)).items() if v is not None}
    args = cls()
    if given.get("smoke"):
        args = dataclasses.replace(args, **smoke)
    return dataclasses.replace(args, **given), given


class CsvLog:
    """A run's train.csv, one row per update, flushed at once so that plot.py and whoever
    watches the run read every finished update."""

    def __init__(self, path: Path, fields: list[str]):
        self.path = path
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            # A resume appends under the header the run began with: a column added to the
            # trainer since then is left out of this file rather than shifting every row after it.
            with open(path, newline="") as f:
                fields = next(csv.reader(f), fields)
        self.file = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=fields, extrasaction="ignore")
        if new:
            self.writer.writeheader()

    def write(self, row: dict) -> None:
        self.writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def open_log(run_dir: Path, args: dict, fields: list[str], resume: bool) -> CsvLog:
    """Writes the run's args.json and opens its train.csv: a resume appends to the curve, a new
    run in the same directory starts a new one (train.log, the console's, is appended either way)."""
    (run_dir / "args.json").write_text(json.dumps(args, indent=2))
    csv_path = run_dir / "train.csv"
    if not resume and csv_path.exists():
        csv_path.unlink()
    return CsvLog(csv_path, fields)


class GroupWindows:
    """Rolling SR / CR / TR / path ratio per training group and scenario ("9@0.6:formation"),
    over each one's last `episodes` episodes, written to the run's groups.csv after every update.
    The mixed rolling figures of train.csv hid that a 16-agent formation collapsed (SR 1.00 to
    0.00 within 40 updates, models/train/README.md) while the crowds around it held. Not checkpointed: a
    resume starts the windows empty."""

    FIELDS = ["update", "agent_steps", "group", "episodes", "sr", "cr", "tr", "path_ratio"]

    def __init__(self, run_dir: Path, resume: bool, episodes: int = 10):
        self.n = episodes
        self.windows: dict[str, list[dict]] = {}
        path = run_dir / "groups.csv"
        if not resume and path.exists():
            path.unlink()
        self.log = CsvLog(path, self.FIELDS)

    def add(self, label: str, finished: list[dict]) -> None:
        for e in finished:
            w = self.windows.setdefault(f"{label}:{e['scenario']}", [])
            w.append(e)
            del w[:-self.n]

    def write(self, update: int, agent_steps: int) -> dict[str, dict]:
        """Writes one row per group seen so far; returns each group's metrics."""
        out = {}
        for key in sorted(self.windows, key=group_sort_key):
            m = window_metrics(self.windows[key])
            out[key] = m
            self.log.write(dict(update=update, agent_steps=agent_steps, group=key, episodes=len(self.windows[key]),
                                sr=m["sr"], cr=m["cr"], tr=m["tr"], path_ratio=m["path_ratio"]))
        return out

    @staticmethod
    def line(metrics: dict[str, dict]) -> str:
        """"SR by group: 4:free 1.00 | 9@0.6:formation 0.89 | ..."."""
        return "SR by group: " + " | ".join(f"{k} {m['sr']:.2f}" for k, m in metrics.items())

    def close(self) -> None:
        self.log.close()


def group_sort_key(key: str) -> tuple:
    """Groups by agent count, then radius and scenario: "4:free" before "12:circle"."""
    head, _, scen = key.rpartition(":")
    agents, _, radius = head.partition("@")
    return (int(agents) if agents.isdigit() else 0, radius, scen)


def group_label(g: Group) -> str:
    """A group as --groups writes it, without its scenarios: "9@0.6", "16", "16/lidar"."""
    label = f"{g.agents}@{g.radius:g}" if g.radius is not None else str(g.agents)
    opts = ([g.sensing] if g.sensing != "full" else []) + (
        [] if g.subgoals is None else ["subgoals" if g.subgoals else "nosubgoals"])
    return f"{label}/{','.join(opts)}" if opts else label


def window_metrics(window) -> dict:
    """The rolling figures of a training log over the finished episodes in `window` (the
    binding's episode dicts): SR / CR / TR as shares of agents, NCR, the mean path ratio of
    arrived agents' episodes and the mean episode return (NaN where undefined)."""
    agents_n = sum(e["agents"] for e in window) or 1
    sr, cr, tr = (sum(e[k] for e in window) / agents_n for k in ("arrived", "collided", "timed_out"))
    bc = sum(e["broadcast"] for e in window)
    prs = [e["path_ratio"] for e in window if e["arrived"] and math.isfinite(e["path_ratio"])]
    returns = [e["mean_return"] for e in window]
    return dict(sr=sr, cr=cr, tr=tr, ncr=sum(e["requests"] for e in window) / bc if bc else float("nan"),
                path_ratio=sum(prs) / len(prs) if prs else float("nan"),
                ep_return=sum(returns) / len(returns) if returns else float("nan"))


def budget_line(steps: int, total_steps: float, updates: int, max_updates: int, run_steps: int,
                run_updates: int, run_seconds: float, unit: str = "update") -> str:
    """Where a run stands against its budget: the share done of --total-steps or of the
    update limit, whichever ends it first, and when that is at this invocation's rate
    (`run_steps` agent-steps and `run_updates` updates in `run_seconds`). A long run prints it
    every few updates beside its rolling SR / CR / NCR line."""
    ends = []  # (seconds left, share done)
    if total_steps > 0 and run_steps > 0:
        ends.append(((total_steps - steps) / run_steps * run_seconds, steps / total_steps))
    if max_updates > 0 and run_updates > 0:
        ends.append(((max_updates - updates) / run_updates * run_seconds, updates / max_updates))
    head = f"{updates} {unit}s, {steps:,} agent-steps"
    if not ends:
        return head
    left, share = min(ends)
    return f"{head}: {100 * min(share, 1.0):.1f} % of the budget, about {_duration(max(0.0, left))} left"


def _duration(s: float) -> str:
    """Seconds as '2 h 05 min', '7 min 30 s' or '12 s'."""
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"
