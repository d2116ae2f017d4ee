"""The mean of the weights of several checkpoints of one fine-tuning lineage, as a checkpoint.

    python models/train/average.py --out SOUP.pt CKPT.pt CKPT.pt [CKPT.pt ...]

Why: between two checkpoints 25 updates apart, PPO at lr 1e-4 swings a row of the suite by
0.03-0.04 SR (models/train/README.md), as much as the gains a fork looks for.
Checkpoints fine-tuned from one warm start and held near it (the KL term) lie in one basin, and
the mean of their weights (stochastic weight averaging; a "model soup") tends to score at least
as well as the average of them and to swing less. Whether it does here is measured by
scripts/select_model.sh like any other candidate; this script only makes the candidate.

The output is a full checkpoint in train.py's format: the last CKPT's optimiser moments,
counters, arguments and generators (so `--init-from` can fork it; the moments are the last
one's, not a mean), its parent (so the model card's lineage goes on from there), the mean of
every weight, and `state["averaged"]`: which checkpoints went in. Checkpoints of different
network sizes, or without a common ancestor (nothing in common in their lineages), are refused:
the mean of unrelated networks is noise.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import export


class AverageError(ValueError):
    """A set of checkpoints whose weights cannot be averaged; the message names the file."""


def phase_ids(path: Path, ck: dict) -> set[tuple]:
    """(run, update) of every phase behind `ck`, itself included."""
    return {(ph["run"], ph["update"]) for ph in export.lineage(path, ck)}


def check(paths: list[Path], cks: list[dict]) -> None:
    if len(cks) < 2:
        raise AverageError(f"{len(cks)} checkpoint(s) given; averaging needs at least 2")
    first, ref = paths[0], cks[0]
    common = phase_ids(first, ref)
    for path, ck in zip(paths[1:], cks[1:]):
        if ck["size"] != ref["size"]:
            raise AverageError(f"{path}: network size {ck['size']} differs from {first}'s {ref['size']}")
        if ck["net"].keys() != ref["net"].keys():
            raise AverageError(f"{path}: its weights are named unlike {first}'s")
        for k, v in ck["net"].items():
            if v.shape != ref["net"][k].shape:
                raise AverageError(f"{path}: weight {k} has shape {tuple(v.shape)}, "
                                   f"{first}'s {tuple(ref['net'][k].shape)}")
        common &= phase_ids(path, ck)
    if not common:
        raise AverageError("the checkpoints share no phase of training (no common ancestor in their lineages): "
                           "the mean of unrelated networks is noise")


def mean_weights(nets: list[dict]) -> dict:
    """The element-wise mean of each floating-point tensor; any other (an integer counter) is
    taken from the last network."""
    out = {}
    for k, last in nets[-1].items():
        if last.is_floating_point():
            out[k] = torch.stack([n[k].to(torch.float64) for n in nets]).mean(0).to(last.dtype)
        else:
            out[k] = last.clone()
    return out


def average(paths: list[Path]) -> dict:
    """The averaged checkpoint of `paths` (the last one is the base; see the module doc)."""
    cks = [torch.load(p, map_location="cpu", weights_only=False) for p in paths]
    check(paths, cks)
    soup = dict(cks[-1])
    soup["net"] = mean_weights([ck["net"] for ck in cks])
    st = dict(soup["state"])
    st["averaged"] = [dict(path=str(p), run=ck.get("args", {}).get("run_name", ""), update=ck["state"]["update"],
                           agent_steps=ck["state"]["global_step"]) for p, ck in zip(paths, cks)]
    soup["state"] = st
    return soup


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="the averaged checkpoint to write")
    p.add_argument("checkpoints", type=Path, nargs="+", help="checkpoints of one lineage (the last is the base)")
    a = p.parse_args(argv)
    for c in a.checkpoints:
        if not c.is_file():
            sys.exit(f"average: checkpoint {c}: no such file")
    try:
        soup = average(a.checkpoints)
    except AverageError as e:
        sys.exit(f"average: {e}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".tmp")
    torch.save(soup, tmp)
    tmp.replace(a.out)
    names = ", ".join(f"{d['run'] or '?'} {d['update']}" for d in soup["state"]["averaged"])
    print(f"wrote {a.out}: the mean of {len(a.checkpoints)} checkpoints ({names})")


if __name__ == "__main__":
    main()
