"""The ranking behind scripts/select_model.sh: which exported candidate to ship.

    python3 models/train/selection.py DIR SUITE SEED SEEDS SR_TOLERANCE [ROW_TOLERANCE [INCUMBENT]]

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


def row_key(r: dict) -> tuple:
    return (r["scenario"], r["agents"], r.get("radius"))


def ident(c: dict) -> tuple:
    """A candidate is a checkpoint (its number) at a link threshold."""
    return (c["candidate"], c["threshold"])


def unsteady(cands: list[dict], row_tol: float, reference: list[dict] | None = None) -> set[tuple]:
    """The candidates (by `ident`) that lose more than `row_tol` SR on some row against the
    reference on that row: the incumbent's candidates (`reference`, the model a release would
    replace), else the best of `cands`. A mean hides such a loss: in the `rl10` screen a candidate tied
    on mean SR and shortest on paths lost 0.03 on two circle rows of the evaluation seeds, where
    the SR targets are per row. The best of many candidates is itself a maximum over noise (in a
    seven-candidate screen every tied one lost 0.012 somewhere), which is why an
    incumbent is the better yardstick."""
    best: dict[tuple, float] = {}
    for c in reference if reference else cands:
        for r in c["rows"]:
            best[row_key(r)] = max(best.get(row_key(r), -math.inf), r["sr"])
    return {ident(c) for c in cands
            if any(r["sr"] < best.get(row_key(r), -math.inf) - row_tol - 1e-12 for r in c["rows"])}


def rank(cands: list[dict], sr_tol: float, row_tol: float | None = None,
         incumbent: str | None = None) -> list[dict]:
    """Best first. Candidates within `sr_tol` of the best mean SR are tied on SR (a few agents
    over the selection seeds are noise) and ordered by mean path ratio, then mean CR; the rest
    follow by mean SR, then mean CR. A candidate without a path ratio (it solved nothing) sorts
    last among the tied. With `row_tol`, a tied candidate that loses more than `row_tol` on any
    row leaves the tie and joins the rest (a shorter path does not buy a row lost): against the
    candidates of checkpoint `incumbent` where given (they never leave it), else against the best
    tied candidate on that row."""
    top = max(c["mean_sr"] for c in cands)
    tied = [c for c in cands if c["mean_sr"] >= top - sr_tol - 1e-12]
    reference = [c for c in cands if incumbent is not None and c["checkpoint"] == incumbent]
    out = unsteady(tied, row_tol, reference) if row_tol is not None else set()
    out -= {ident(c) for c in reference}
    steady = {ident(c) for c in tied} - out

    def key(c):
        if ident(c) in steady:
            path = c["mean_path"] if not math.isnan(c["mean_path"]) else math.inf
            return (0, path, c["mean_cr"], c["candidate"])
        return (1, -c["mean_sr"], c["mean_cr"], c["candidate"])

    ranked = sorted(cands, key=key)
    for c in ranked:
        c["row_loss"] = ident(c) in out
    return ranked


def rule_text(sr_tol: float, row_tol: float | None, incumbent: str | None) -> str:
    """The ranking rule in one sentence, for the head of selection.md."""
    text = f"Ranked by mean SR over the rows; within {sr_tol:g} of the best mean SR, by mean path ratio (then mean CR)"
    if row_tol is not None:
        against = f"the incumbent `{Path(incumbent).name}`" if incumbent else "the best of those tied"
        text += (f", unless the candidate loses more than {row_tol:g} SR on a row against {against} "
                 "(marked *row*; it is then ranked by mean SR)")
    return text + ". Cells: SR of each row (three decimals: the row rule works on them)."


def table(cands: list[dict], suite: str, seed: int, seeds: int, sr_tol: float, row_tol: float | None = None,
          incumbent: str | None = None) -> str:
    best = cands[0]

    def label(r):
        return f"{r['scenario']} {r['agents']}" + (f" r={r['radius']}" if r["scenario"] == "formation" else "")

    head = [label(r) for r in best["rows"]]
    lines = [f"# Checkpoint selection: `{suite}` suite, policy learned, seeds {seed}..{seed + seeds - 1}", "",
             rule_text(sr_tol, row_tol, incumbent), "",
             "| rank | checkpoint | update | agent-steps | stage | threshold | mean SR | mean CR | mean NCR | "
             "mean path ratio | " + " | ".join(head) + " |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(head)]
    for i, c in enumerate(cands, 1):
        steps = f"{c['agent_steps']:,}" if c["agent_steps"] is not None else "-"
        name = f"{Path(c['checkpoint']).parent.name}/{Path(c['checkpoint']).name}"
        mark = " *row*" if c.get("row_loss") else ""
        lines.append(f"| {i}{mark} | `{name}` | {c['update']} | {steps} | {c['stage']} | {c['threshold']:g} | "
                     f"{c['mean_sr']:.3f} | {c['mean_cr']:.3f} | {c['mean_ncr']:.3f} | {c['mean_path']:.3f} | "
                     + " | ".join(f"{r['sr']:.3f}" for r in c["rows"]) + " |")
    lines += ["", f"Best: `{best['checkpoint']}` at threshold {best['threshold']:g} "
              f"(mean SR {best['mean_sr']:.3f}, mean CR {best['mean_cr']:.3f}, mean path ratio {best['mean_path']:.3f})."]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> None:
    out, suite, seed, seeds, sr_tol = Path(argv[0]), argv[1], int(argv[2]), int(argv[3]), float(argv[4])
    row_tol = float(argv[5]) if len(argv) > 5 else None
    incumbent = argv[6] if len(argv) > 6 and argv[6] else None
    cands = []
    for line in (out / "candidates.tsv").read_text().splitlines():
        n, t, ck = line.split("\t")
        d = out / f"cand-{n}-t{t}"
        rows = json.loads((d / "eval" / "results.json").read_text())["rows"]
        training = json.loads((d / "model.json").read_text()).get("training", {})
        cands.append(candidate(int(n), float(t), ck, rows, training))
    if incumbent is not None and not any(c["checkpoint"] == incumbent for c in cands):
        sys.exit(f"selection.py: incumbent {incumbent} is not among the candidates of {out}/candidates.tsv")
    cands = rank(cands, sr_tol, row_tol, incumbent)
    (out / "selection.json").write_text(json.dumps(dict(suite=suite, seeds=list(range(seed, seed + seeds)),
                                                        sr_tolerance=sr_tol, row_tolerance=row_tol, incumbent=incumbent,
                                                        best=cands[0],
                                                        candidates=cands),
                                                   indent=2) + "\n")
    md = table(cands, suite, seed, seeds, sr_tol, row_tol, incumbent)
    (out / "selection.md").write_text(md)
    print(md, end="")


if __name__ == "__main__":
    if len(sys.argv) not in (6, 7, 8):
        sys.exit("usage: selection.py DIR SUITE SEED SEEDS SR_TOLERANCE [ROW_TOLERANCE [INCUMBENT]]")
    main(sys.argv[1:])
