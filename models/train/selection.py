"""The ranking behind scripts/select_model.sh: which exported candidate to ship.

    python3 models/train/selection.py DIR SUITE SEED SEEDS SR_TOLERANCE

reads DIR/candidates.tsv and each DIR/cand-<n>-t<thr>/{eval/results.json,model.json}, writes
DIR/selection.json and DIR/selection.md and prints the latter. No torch: the script runs with
any Python 3.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path


def mean(xs: list[float]) -> float:
    """NaN for no values (NCR is null in a row where no agent had a neighbour to ask; the path
    ratio in a row nobody solved)."""
    return sum(xs) / len(xs) if xs else float("nan")


def candidate(n: int, threshold: float, checkpoint: str, rows: list[dict], training: dict) -> dict:
    """One candidate's means over the suite's rows."""
    return dict(candidate=n, threshold=threshold, checkpoint=checkpoint, update=training.get("update"),
                agent_steps=training.get("agent_steps"), stage=training.get("stage"),
                mean_sr=mean([r["sr"] for r in rows]), mean_cr=mean([r["cr"] for r in rows]),
                mean_ncr=mean([r["ncr"] for r in rows if r["ncr"] is not None]),
                mean_path=mean([r["path_ratio"] for r in rows if r.get("path_ratio") is not None]),
                rows=[dict(scenario=r["scenario"], agents=r["agents"], radius=r.get("radius"), sr=r["sr"],
                           cr=r["cr"], ncr=r["ncr"], path_ratio=r.get("path_ratio")) for r in rows])


def rank(cands: list[dict], sr_tol: float) -> list[dict]:
    """Best first. Candidates within `sr_tol` of the best mean SR are tied on SR (a few agents
    over the selection seeds are noise) and ordered by mean path ratio, then mean CR; the rest
    follow by mean SR, then mean CR. A candidate without a path ratio (it solved nothing) sorts
    last among the tied."""
    top = max(c["mean_sr"] for c in cands)

    def key(c):
        if c["mean_sr"] >= top - sr_tol - 1e-12:
            path = c["mean_path"] if not math.isnan(c["mean_path"]) else math.inf
            return (0, path, c["mean_cr"], c["candidate"])
        return (1, -c["mean_sr"], c["mean_cr"], c["candidate"])

    return sorted(cands, key=key)


def table(cands: list[dict], suite: str, seed: int, seeds: int, sr_tol: float) -> str:
    best = cands[0]

    def label(r):
        return f"{r['scenario']} {r['agents']}" + (f" r={r['radius']}" if r["scenario"] == "formation" else "")

    head = [label(r) for r in best["rows"]]
    lines = [f"# Checkpoint selection: `{suite}` suite, policy learned, seeds {seed}..{seed + seeds - 1}", "",
             f"Ranked by mean SR over the rows; within {sr_tol:g} of the best mean SR, by mean path ratio "
             "(then mean CR). Cells: SR of each row.", "",
             "| rank | checkpoint | update | agent-steps | stage | threshold | mean SR | mean CR | mean NCR | "
             "mean path ratio | " + " | ".join(head) + " |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(head)]
    for i, c in enumerate(cands, 1):
        steps = f"{c['agent_steps']:,}" if c["agent_steps"] is not None else "-"
        name = f"{Path(c['checkpoint']).parent.name}/{Path(c['checkpoint']).name}"
        lines.append(f"| {i} | `{name}` | {c['update']} | {steps} | {c['stage']} | {c['threshold']:g} | "
                     f"{c['mean_sr']:.3f} | {c['mean_cr']:.3f} | {c['mean_ncr']:.3f} | {c['mean_path']:.3f} | "
                     + " | ".join(f"{r['sr']:.2f}" for r in c["rows"]) + " |")
    lines += ["", f"Best: `{best['checkpoint']}` at threshold {best['threshold']:g} "
              f"(mean SR {best['mean_sr']:.3f}, mean CR {best['mean_cr']:.3f}, mean path ratio {best['mean_path']:.3f})."]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> None:
    out, suite, seed, seeds, sr_tol = Path(argv[0]), argv[1], int(argv[2]), int(argv[3]), float(argv[4])
    cands = []
    for line in (out / "candidates.tsv").read_text().splitlines():
        n, t, ck = line.split("\t")
        d = out / f"cand-{n}-t{t}"
        rows = json.loads((d / "eval" / "results.json").read_text())["rows"]
        training = json.loads((d / "model.json").read_text()).get("training", {})
        cands.append(candidate(int(n), float(t), ck, rows, training))
    cands = rank(cands, sr_tol)
    (out / "selection.json").write_text(json.dumps(dict(suite=suite, seeds=list(range(seed, seed + seeds)),
                                                        sr_tolerance=sr_tol, best=cands[0], candidates=cands),
                                                   indent=2) + "\n")
    md = table(cands, suite, seed, seeds, sr_tol)
    (out / "selection.md").write_text(md)
    print(md, end="")


if __name__ == "__main__":
    if len(sys.argv) != 6:
        sys.exit("usage: selection.py DIR SUITE SEED SEEDS SR_TOLERANCE")
    main(sys.argv[1:])
