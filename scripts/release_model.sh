#!/usr/bin/env bash
# Ship a checkpoint as a model directory, with the evaluation its card reports.
#
#   scripts/release_model.sh --checkpoint CKPT --threshold T [--out models/selcomm_small]
#                            [--name NAME] [--selection DIR] [--notes MD]... [--seeds 10] [--runs DIR]
#
# 1. exports CKPT to OUT (encoder.onnx, actor.onnx, model.json, torch_fixture.json, MODEL.md)
#    with link threshold T (choose it with scripts/select_model.sh, never on the seeds below),
#    and copies CKPT to OUT/checkpoint.pt (weights, optimiser, counters, arguments and the phases
#    before it, which the card's phase table needs where the parents' files are gone: a fresh clone
#    resumes from it, e.g. imitate.py --init-from OUT/checkpoint.pt);
# 2. evaluates exactly those files: `murmur eval --suite paper` (learned, learned-broadcast,
#    learned-none, orca, ga3c-cadrl) and `--suite fig5` (learned, learned-broadcast), seeds 0..SEEDS-1,
#    into RUNS/paper and RUNS/fig5 (default RUNS: runs/release-NAME);
# 3. adds OUT/fig5.png (the learned heatmap), OUT/training.png (the checkpoint's lineage, from
#    the `parent` that forks record) and OUT/selection.md (from --selection DIR, if given);
# 4. checks that the ONNX files are byte for byte the evaluated ones and writes the card again
#    (export.py --card-only, no second export) with '## Evaluation' = the --notes files in order
#    (your reading of the numbers, deviations), then the two results.md.
# Minutes: the paper suite is about 2 min on this 2-core machine with nothing else running.
set -euo pipefail
say() { printf 'release_model.sh: %s\n' "$*" >&2; }
die() { printf 'release_model.sh: ERROR: %s\n' "$*" >&2; exit 1; }
bad() { printf 'release_model.sh: ERROR: %s\n' "$*" >&2; exit 2; }  # bad input

CKPT= THR= OUT=models/selcomm_small NAME= SELECTION= SEEDS=10 RUNS=
NOTES=()
while [ $# -gt 0 ]; do
  case "$1" in
    --checkpoint) CKPT=${2:?--checkpoint CKPT}; shift 2 ;;
    --threshold) THR=${2:?--threshold T}; shift 2 ;;
    --out) OUT=${2:?--out DIR}; shift 2 ;;
    --name) NAME=${2:?--name NAME}; shift 2 ;;
    --selection) SELECTION=${2:?--selection DIR}; shift 2 ;;
    --notes) NOTES+=("${2:?--notes MD}"); shift 2 ;;
    --seeds) SEEDS=${2:?--seeds N}; shift 2 ;;
    --runs) RUNS=${2:?--runs DIR}; shift 2 ;;
    -h | --help) sed -n '2,17p' "$0"; exit 0 ;;
    *) bad "unknown argument \"$1\" (see --help)" ;;
  esac
done
[ -n "$CKPT" ] || bad "--checkpoint CKPT is required"
[ -f "$CKPT" ] || bad "--checkpoint $CKPT: no such file"
[ -n "$THR" ] || bad "--threshold T is required (the link threshold chosen by scripts/select_model.sh)"
[[ "$SEEDS" =~ ^[1-9][0-9]*$ ]] || bad "--seeds $SEEDS: expected a positive integer"
[ -z "$SELECTION" ] || [ -f "$SELECTION/selection.md" ] || bad "--selection $SELECTION: no selection.md in it"
for f in "${NOTES[@]}"; do [ -f "$f" ] || bad "--notes $f: no such file"; done
NAME=${NAME:-$(basename "$OUT")}
# paths are the caller's; the steps below run at the repository root
abs() { realpath -m -- "$1"; }
CKPT=$(abs "$CKPT") OUT=$(abs "$OUT")
[ -z "$SELECTION" ] || SELECTION=$(abs "$SELECTION")
for i in "${!NOTES[@]}"; do NOTES[i]=$(abs "${NOTES[i]}"); done
[ -z "$RUNS" ] || RUNS=$(abs "$RUNS")
cd "$(dirname "$0")/.."
RUNS=${RUNS:-runs/release-$NAME}
PY=${MURMUR_CACHE:-$HOME/.cache/murmur}/venv/bin/python

say "building murmur (release)"
cargo build --release --quiet --bin murmur || die "cargo build failed"
# The card names the checkpoint it was exported from: export the committed copy (by its path in
# the repository), not the caller's file (a /tmp path that no fresh clone has).
mkdir -p "$OUT"
[ "$CKPT" -ef "$OUT/checkpoint.pt" ] || cp "$CKPT" "$OUT/checkpoint.pt"
SHIPPED=$(realpath -m --relative-to=. "$OUT/checkpoint.pt")
say "exporting $CKPT (copied to $SHIPPED) to $OUT (link threshold $THR)"
scripts/train.sh --export --checkpoint "$SHIPPED" --record-ancestry --out "$OUT" --name "$NAME" \
  --link-threshold "$THR" >&2
sums() { (cd "$OUT" && sha256sum encoder.onnx actor.onnx); }
evaluated=$(sums)

mkdir -p "$RUNS"
say "paper suite, $SEEDS seeds -> $RUNS/paper"
target/release/murmur eval --suite paper --policy learned,learned-broadcast,learned-none,orca,ga3c-cadrl \
  --seeds "$SEEDS" --model "$OUT" --out "$RUNS/paper" >"$RUNS/paper.log" 2>&1 ||
  die "paper evaluation failed (see $RUNS/paper.log)"
say "fig5 suite, $SEEDS seeds -> $RUNS/fig5"
target/release/murmur eval --suite fig5 --policy learned,learned-broadcast \
  --seeds "$SEEDS" --model "$OUT" --out "$RUNS/fig5" >"$RUNS/fig5.log" 2>&1 ||
  die "fig5 evaluation failed (see $RUNS/fig5.log)"

cp "$RUNS/fig5/fig5-learned.png" "$OUT/fig5.png"
"$PY" models/train/plot.py "$OUT/training.png" --lineage "$CKPT" || die "training plot failed"
[ -z "$SELECTION" ] || cp "$SELECTION/selection.md" "$OUT/selection.md"

evaluation=("${NOTES[@]}")
{
  echo "Paper suite, seeds 0..$((SEEDS - 1)) (\`murmur eval --suite paper --policy learned,learned-broadcast,learned-none,orca,ga3c-cadrl --seeds $SEEDS\`):"
  echo
  cat "$RUNS/paper/results.md"
  echo
  echo "Fig. 5 suite, seeds 0..$((SEEDS - 1)) (\`murmur eval --suite fig5 --policy learned,learned-broadcast --seeds $SEEDS\`; heatmap \`fig5.png\`):"
  echo
  cat "$RUNS/fig5/results.md"
} >"$RUNS/evaluation.md"
evaluation+=("$RUNS/evaluation.md")
say "writing the card with the evaluation"
[ "$(sums)" = "$evaluated" ] ||
  die "the ONNX files in $OUT changed during the evaluation: it no longer holds the evaluated model"
"$PY" models/train/export.py --out "$OUT" --card-only --evaluation "${evaluation[@]}" >&2 ||
  die "writing the card failed"
say "released $NAME from $CKPT: $OUT (evaluation in $RUNS)"
