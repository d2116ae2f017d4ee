#!/usr/bin/env bash
# Picks the checkpoint (and link threshold) to ship, on seeds held apart from the evaluation's.
#
#   scripts/select_model.sh [--seed 100] [--seeds 3] [--suite paper] [--thresholds 0.5,0.3]
#                           [--out DIR] CKPT.pt...
#
# Every checkpoint x threshold is exported (scripts/train.sh --export) to DIR/cand-<n>-t<thr>/
# and run through `murmur eval --suite SUITE --policy learned` on seeds SEED..SEED+SEEDS-1.
# DIR/selection.md ranks them by mean success rate over the suite's rows (ties: lower mean
# collision rate) and names the winner; DIR/selection.json has the same numbers.
#
# The evaluation reported in models/*/MODEL.md uses seeds 0..9, so selection seeds must not
# overlap them (refused). Copy a live run's latest.pt before passing it: the run rewrites it.
# Run again with the same DIR to continue a selection that stopped: finished candidates are reused.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
say() { printf 'select_model.sh: %s\n' "$*" >&2; }
die() { printf 'select_model.sh: ERROR: %s\n' "$*" >&2; exit 2; }

SEED=100 SEEDS=3 SUITE=paper THRESHOLDS=0.5 OUT=runs/select-$(date +%s)
CKPTS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seed) SEED=${2:?--seed needs a value}; shift 2 ;;
    --seeds) SEEDS=${2:?--seeds needs a value}; shift 2 ;;
    --suite) SUITE=${2:?--suite needs a value}; shift 2 ;;
    --thresholds) THRESHOLDS=${2:?--thresholds needs a value}; shift 2 ;;
    --out) OUT=${2:?--out needs a value}; shift 2 ;;
    -h | --help) sed -n '2,15p' "$0"; exit 0 ;;
    -*) die "unknown option $1 (see --help)" ;;
    *) CKPTS+=("$1"); shift ;;
  esac
done
[ ${#CKPTS[@]} -gt 0 ] || die "no checkpoint given (see --help)"
[[ $SEED =~ ^[0-9]+$ ]] || die "--seed = $SEED: not a non-negative integer"
[[ $SEEDS =~ ^[1-9][0-9]*$ ]] || die "--seeds = $SEEDS: not a positive integer"
[ "$SEED" -ge 10 ] || die "--seed = $SEED: seeds $SEED..$((SEED + SEEDS - 1)) overlap the evaluation seeds 0..9"
for c in "${CKPTS[@]}"; do [ -f "$c" ] || die "checkpoint $c: no such file"; done
IFS=, read -ra THR <<<"$THRESHOLDS"
for t in "${THR[@]}"; do
  python3 -c "import sys; t=float(sys.argv[1]); sys.exit(0 if 0 <= t < 1 else 1)" "$t" 2>/dev/null ||
    die "--thresholds: $t is not a number in [0, 1)"
done

BIN=${MURMUR_BIN_DIR:-$ROOT/target/release}
if [ -z "${MURMUR_BIN_DIR:-}" ]; then
  (cd "$ROOT" && cargo build --release --quiet --bin murmur) || die "cargo build --release --bin murmur failed"
fi
[ -x "$BIN/murmur" ] || die "no murmur binary in $BIN"
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)

# A candidate already evaluated in DIR (same checkpoint file, not modified since; same
# threshold, suite and seeds) is reused, so a selection cut short continues where it stopped.
done_before() {
  python3 - "$1" "$2" "$3" "$SUITE" "$SEED" "$SEEDS" <<'PY' 2>/dev/null
import json, sys
d, ck, t, suite = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
seed, seeds = int(sys.argv[5]), int(sys.argv[6])
m = json.load(open(f"{d}/model.json"))
s = json.load(open(f"{d}/eval/results.json")).get("setup", {})
ok = (m.get("training", {}).get("checkpoint") == ck and m.get("link_threshold") == t and s.get("suite") == suite
      and s.get("seeds") == seeds and s.get("seed") == seed and s.get("policies") == ["learned"])
sys.exit(0 if ok else 1)
PY
}

: >"$OUT/candidates.tsv"
n=0
for c in "${CKPTS[@]}"; do
  for t in "${THR[@]}"; do
    d="$OUT/cand-$n-t$t"
    printf '%s\t%s\t%s\n' "$n" "$t" "$(realpath "$c")" >>"$OUT/candidates.tsv"
    if [ ! "$c" -nt "$d/model.json" ] && done_before "$d" "$(realpath "$c")" "$t"; then
      say "candidate $n: $c, threshold $t (evaluated before in $d, reused)"
      continue
    fi
    say "candidate $n: $c, threshold $t"
    rm -rf "$d/eval"
    "$ROOT/scripts/train.sh" --export --checkpoint "$(realpath "$c")" --out "$d" --name candidate \
      --link-threshold "$t" >"$d.export.log" 2>&1 || die "export of $c failed (log: $d.export.log)"
    "$BIN/murmur" eval --suite "$SUITE" --policy learned --model "$d" --seeds "$SEEDS" --seed "$SEED" \
      --no-plot --out "$d/eval" >"$d.eval.log" 2>&1 || die "murmur eval of $d failed (log: $d.eval.log)"
  done
  n=$((n + 1))
done

python3 - "$OUT" "$SUITE" "$SEED" "$SEEDS" <<'EOF'
import json, sys
from pathlib import Path
out, suite, seed, seeds = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
def mean(xs):  # NCR is undefined (null) in a row where no agent ever had a neighbour to ask
    return sum(xs) / len(xs) if xs else float("nan")
cands = []
for line in (out / "candidates.tsv").read_text().splitlines():
    n, t, ck = line.split("\t")
    d = out / f"cand-{n}-t{t}"
    rows = json.loads((d / "eval" / "results.json").read_text())["rows"]
    info = json.loads((d / "model.json").read_text()).get("training", {})
    cands.append(dict(candidate=int(n), threshold=float(t), checkpoint=ck, update=info.get("update"),
                      agent_steps=info.get("agent_steps"), stage=info.get("stage"),
                      mean_sr=sum(r["sr"] for r in rows) / len(rows), mean_cr=sum(r["cr"] for r in rows) / len(rows),
                      mean_ncr=mean([r["ncr"] for r in rows if r["ncr"] is not None]),
                      rows=[dict(scenario=r["scenario"], agents=r["agents"], radius=r.get("radius"), sr=r["sr"],
                                 cr=r["cr"], ncr=r["ncr"]) for r in rows]))
cands.sort(key=lambda c: (-c["mean_sr"], c["mean_cr"], c["candidate"]))
best = cands[0]
(out / "selection.json").write_text(json.dumps(dict(suite=suite, seeds=list(range(seed, seed + seeds)),
                                                    best=best, candidates=cands), indent=2) + "\n")
def label(r):
    return f"{r['scenario']} {r['agents']}" + (f" r={r['radius']}" if r["scenario"] == "formation" else "")
head = [label(r) for r in best["rows"]]
lines = [f"# Checkpoint selection: `{suite}` suite, policy learned, seeds {seed}..{seed + seeds - 1}", "",
         "Ranked by mean SR over the rows (ties: lower mean CR). Cells: SR of each row.", "",
         "| rank | checkpoint | update | agent-steps | stage | threshold | mean SR | mean CR | mean NCR | "
         + " | ".join(head) + " |",
         "|---:|---|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(head)]
for i, c in enumerate(cands, 1):
    steps = f"{c['agent_steps']:,}" if c["agent_steps"] is not None else "-"
    lines.append(f"| {i} | `{Path(c['checkpoint']).parent.name}/{Path(c['checkpoint']).name}` | {c['update']} | {steps} | {c['stage']} | "
                 f"{c['threshold']:g} | {c['mean_sr']:.3f} | {c['mean_cr']:.3f} | {c['mean_ncr']:.3f} | "
                 + " | ".join(f"{r['sr']:.2f}" for r in c["rows"]) + " |")
lines += ["", f"Best: `{best['checkpoint']}` at threshold {best['threshold']:g} "
          f"(mean SR {best['mean_sr']:.3f}, mean CR {best['mean_cr']:.3f})."]
(out / "selection.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
