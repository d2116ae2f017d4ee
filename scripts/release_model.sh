#!/usr/bin/env bash
# Ship a checkpoint as a model directory, with the evaluation its card reports.
#
#   scripts/release_model.sh --checkpoint CKPT --threshold T [--shield-margin M] [--action argmax|sample]
#                            [--out models/selcomm_small]
#                            [--name NAME] [--selection DIR] [--notes MD]... [--seeds 10] [--runs DIR]
#
# 1. exports CKPT to OUT (encoder.onnx, actor.onnx, model.json, torch_fixture.json, MODEL.md)
#    with link threshold T (choose it with scripts/select_model.sh, never on the seeds below)
#    and, with --shield-margin, the collision shield at margin M metres (murmur_agent::shield;
#    the paper suite then also runs learned-unshielded, the same model without it), and with
#    --action sample `learned` drawing its move from softmax(logits) (the paper suite then also
#    runs learned-greedy, the same model on its argmax),
#    and copies CKPT to OUT/checkpoint.pt (weights, optimiser, counters, arguments and the phases
#    before it, which the card's phase table needs where the parents' files are gone: a fresh clone
#    resumes from it, e.g. imitate.py --init-from OUT/checkpoint.pt);
# 2. evaluates exactly those files: `murmur eval --suite paper` (learned, learned-broadcast,
#    learned-none, orca, ga3c-cadrl; learned-unshielded too with a shield) and `--suite fig5`
#    (learned, learned-broadcast), seeds 0..SEEDS-1,
#    into RUNS/paper and RUNS/fig5 (default RUNS: runs/release-NAME), and the obstacle maps
#    (narrow, intersection, sparse; learned, learned-sampled (learned-greedy for a drawing model),
#    orca, ga3c-cadrl), each shown
#    the goal and shown subgoals (`--subgoals`), into RUNS/maps-S and RUNS/maps-S-subgoals;
# 3. adds OUT/fig5.png (the learned heatmap), OUT/training.png (the checkpoint's lineage, from
#    the `parent` that forks record; where the runs' logs are not on this machine and OUT holds
#    the plot of this very checkpoint, that plot is kept, e.g. a fresh clone re-releasing the
#    shipped checkpoint with a new deployment setting) and OUT/selection.md (from --selection DIR);
# 4. checks that the ONNX files are byte for byte the evaluated ones and writes the card again
#    (export.py --card-only, no second export) with '## Evaluation' = the --notes files in order
#    (your reading of the numbers, deviations), then the results.md of the suites and maps.
# Minutes: the paper suite is about 2 min on this 2-core machine with nothing else running.
set -euo pipefail
say() { printf 'release_model.sh: %s\n' "$*" >&2; }
die() { printf 'release_model.sh: ERROR: %s\n' "$*" >&2; exit 1; }
bad() { printf 'release_model.sh: ERROR: %s\n' "$*" >&2; exit 2; }  # bad input

CKPT= THR= SHIELD= ACTION=argmax OUT=models/selcomm_small NAME= SELECTION= SEEDS=10 RUNS=
NOTES=()
while [ $# -gt 0 ]; do
  case "$1" in
    --checkpoint) CKPT=${2:?--checkpoint CKPT}; shift 2 ;;
    --threshold) THR=${2:?--threshold T}; shift 2 ;;
    --shield-margin) SHIELD=${2:?--shield-margin M}; shift 2 ;;
    --action) ACTION=${2:?--action argmax|sample}; shift 2 ;;
    --out) OUT=${2:?--out DIR}; shift 2 ;;
    --name) NAME=${2:?--name NAME}; shift 2 ;;
    --selection) SELECTION=${2:?--selection DIR}; shift 2 ;;
    --notes) NOTES+=("${2:?--notes MD}"); shift 2 ;;
    --seeds) SEEDS=${2:?--seeds N}; shift 2 ;;
    --runs) RUNS=${2:?--runs DIR}; shift 2 ;;
    -h | --help) sed -n '2,20p' "$0"; exit 0 ;;
    *) bad "unknown argument \"$1\" (see --help)" ;;
  esac
done
[ -n "$CKPT" ] || bad "--checkpoint CKPT is required"
[ -f "$CKPT" ] || bad "--checkpoint $CKPT: no such file"
[ -n "$THR" ] || bad "--threshold T is required (the link threshold chosen by scripts/select_model.sh)"
[[ "$SEEDS" =~ ^[1-9][0-9]*$ ]] || bad "--seeds $SEEDS: expected a positive integer"
[ -z "$SHIELD" ] || [[ "$SHIELD" =~ ^0(\.[0-9]+)?$ ]] ||
  bad "--shield-margin $SHIELD: expected metres in [0, 1), e.g. 0.05"
[[ "$ACTION" =~ ^(argmax|sample)$ ]] || bad "--action $ACTION: expected argmax or sample"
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

MAPS=(narrow intersection sparse)
# Progress: build, export, paper, fig5, each map with and without subgoals, the card.
STEP=0 STEPS=$((5 + 2 * ${#MAPS[@]}))
step() { STEP=$((STEP + 1)); say "step $STEP/$STEPS: $*"; }

step "building murmur (release)"
cargo build --release --quiet --bin murmur || die "cargo build failed"
# The card names the checkpoint it was exported from: export the committed copy (by its path in
# the repository), not the caller's file (a /tmp path that no fresh clone has).
mkdir -p "$OUT" "$RUNS"
# What the model in OUT was trained to, before this export replaces it (see step 3).
PREV_JSON=$RUNS/previous-model.json
rm -f "$PREV_JSON"
[ ! -f "$OUT/model.json" ] || cp "$OUT/model.json" "$PREV_JSON"
[ "$CKPT" -ef "$OUT/checkpoint.pt" ] || cp "$CKPT" "$OUT/checkpoint.pt"
SHIPPED=$(realpath -m --relative-to=. "$OUT/checkpoint.pt")
step "exporting $CKPT (copied to $SHIPPED) to $OUT (link threshold $THR)"
SHIELD_ARGS=() POLICIES=learned,learned-broadcast,learned-none,orca,ga3c-cadrl
if [ -n "$SHIELD" ]; then
  SHIELD_ARGS=(--shield-margin "$SHIELD") POLICIES=learned,learned-unshielded,learned-broadcast,learned-none,orca,ga3c-cadrl
fi
[ "$ACTION" = argmax ] || POLICIES=${POLICIES/learned,/learned,learned-greedy,}
scripts/train.sh --export --checkpoint "$SHIPPED" --record-ancestry --out "$OUT" --name "$NAME" \
  --link-threshold "$THR" "${SHIELD_ARGS[@]}" --action "$ACTION" >&2
sums() { (cd "$OUT" && sha256sum encoder.onnx actor.onnx); }
evaluated=$(sums)

step "paper suite, $SEEDS seeds -> $RUNS/paper (progress: tail -f $RUNS/paper.log)"
target/release/murmur eval --suite paper --policy "$POLICIES" \
  --seeds "$SEEDS" --model "$OUT" --out "$RUNS/paper" >"$RUNS/paper.log" 2>&1 ||
  die "paper evaluation failed (see $RUNS/paper.log)"
step "fig5 suite, $SEEDS seeds -> $RUNS/fig5 (progress: tail -f $RUNS/fig5.log)"
target/release/murmur eval --suite fig5 --policy learned,learned-broadcast \
  --seeds "$SEEDS" --model "$OUT" --out "$RUNS/fig5" >"$RUNS/fig5.log" 2>&1 ||
  die "fig5 evaluation failed (see $RUNS/fig5.log)"

# The other choice of move beside the model's own: a drawing model's argmax, an argmax model's draws.
MAP_POLICIES=learned,learned-sampled,orca,ga3c-cadrl
[ "$ACTION" = argmax ] || MAP_POLICIES=learned,learned-greedy,orca,ga3c-cadrl
for map in "${MAPS[@]}"; do
  for sub in "" --subgoals; do
    dir=$RUNS/maps-$map${sub:+-subgoals}
    step "$map${sub:+ with subgoals}, $SEEDS seeds -> $dir"
    target/release/murmur eval --scenario "$map" ${sub:+"$sub"} --policy "$MAP_POLICIES" \
      --seeds "$SEEDS" --model "$OUT" --no-plot --out "$dir" >"$dir.log" 2>&1 ||
      die "$map evaluation failed (see $dir.log)"
  done
done

cp "$RUNS/fig5/fig5-learned.png" "$OUT/fig5.png"
# The same training state: update, agent-steps and arguments of the two model.json files.
same_training() {
  [ -f "$PREV_JSON" ] && "$PY" - "$PREV_JSON" "$OUT/model.json" <<'PY'
import json, sys
a, b = (json.load(open(f)).get("training", {}) for f in sys.argv[1:3])
keys = ("update", "agent_steps", "args")
sys.exit(0 if a and all(a.get(k) == b.get(k) for k in keys) else 1)
PY
}
if ! "$PY" models/train/plot.py "$OUT/training.png" --lineage "$CKPT"; then
  if [ -f "$OUT/training.png" ] && same_training; then
    say "kept $OUT/training.png: the runs' logs are not on this machine, and it was drawn for this checkpoint (same update, agent-steps and arguments)"
  else
    die "training plot failed"
  fi
fi
[ -z "$SELECTION" ] || cp "$SELECTION/selection.md" "$OUT/selection.md"

evaluation=("${NOTES[@]}")
{
  echo "Paper suite, seeds 0..$((SEEDS - 1)) (\`murmur eval --suite paper --policy $POLICIES --seeds $SEEDS\`):"
  echo
  cat "$RUNS/paper/results.md"
  echo
  echo "Fig. 5 suite, seeds 0..$((SEEDS - 1)) (\`murmur eval --suite fig5 --policy learned,learned-broadcast --seeds $SEEDS\`; heatmap \`fig5.png\`):"
  echo
  cat "$RUNS/fig5/results.md"
  for map in "${MAPS[@]}"; do
    for sub in "" --subgoals; do
      echo
      echo "Obstacle map $map${sub:+, shown subgoals along grid routes}, seeds 0..$((SEEDS - 1)) (\`murmur eval --scenario $map${sub:+ $sub} --policy $MAP_POLICIES --seeds $SEEDS\`):"
      echo
      cat "$RUNS/maps-$map${sub:+-subgoals}/results.md"
    done
  done
} >"$RUNS/evaluation.md"
evaluation+=("$RUNS/evaluation.md")
step "writing the card with the evaluation"
[ "$(sums)" = "$evaluated" ] ||
  die "the ONNX files in $OUT changed during the evaluation: it no longer holds the evaluated model"
"$PY" models/train/export.py --out "$OUT" --card-only --evaluation "${evaluation[@]}" >&2 ||
  die "writing the card failed"
say "released $NAME from $CKPT: $OUT (evaluation in $RUNS)"
