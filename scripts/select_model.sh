#!/usr/bin/env bash
# Picks the checkpoint (and link threshold) to ship, on seeds held apart from the evaluation's.
#
#   scripts/select_model.sh [--seed 100] [--seeds 10] [--suite paper] [--thresholds 0.5,0.3]
#                           [--sr-tolerance 0.005] [--row-tolerance 0.01] [--incumbent CKPT.pt]
#                           [--shield-margin M] [--action argmax|sample] [--out DIR] CKPT.pt...
#
# Every checkpoint x threshold is exported (scripts/train.sh --export) to DIR/cand-<n>-t<thr>/
# and run through `murmur eval --suite SUITE --policy learned` on seeds SEED..SEED+SEEDS-1.
# DIR/selection.md ranks them by mean success rate over the suite's rows; candidates within
# --sr-tolerance of the best mean SR count as tied and are ranked by mean path ratio (then
# mean collision rate): an SR difference of a few agents over the selection seeds is noise, a
# shorter path is not. A tied candidate that loses more than --row-tolerance SR on one row leaves
# the tie (marked *row*): the SR targets are per row, and a mean hides one row lost
# (--row-tolerance 1 turns the rule off). The loss is measured against --incumbent (one of the
# CKPTs, e.g. the shipped models/selcomm_small/checkpoint.pt: what a release would replace),
# else against the best tied candidate on that row, which over many candidates is a maximum
# over noise. It names the winner; DIR/selection.json has the same numbers. With --shield-margin
# every candidate is exported with the collision shield at M metres (the shipped model has one:
# screen candidates as they would ship, and release with the same margin). --action sample exports
# them drawing their move from softmax(logits) (export.py --action), as a model that imitated
# teacher-cw's distribution ships.
#
# Ten seeds screen; they do not rank rows near 0.99: on circle 32 one model's ten-seed blocks
# range over 0.03-0.04, and a candidate with 1.000 on seeds 100..109 had 0.961 on 100..149
# (models/train/README.md, "what ten seeds can tell"). Confirm the few you would ship with --seeds 50.
#
# The evaluation reported in models/*/MODEL.md uses seeds 0..9, so selection seeds must not
# overlap them (refused). Copy a live run's latest.pt before passing it: the run rewrites it.
# Run again with the same DIR to continue a selection that stopped: finished candidates are reused.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
say() { printf 'select_model.sh: %s\n' "$*" >&2; }
die() { printf 'select_model.sh: ERROR: %s\n' "$*" >&2; exit 2; }

SEED=100 SEEDS=10 SUITE=paper THRESHOLDS=0.5 SR_TOL=0.005 ROW_TOL=0.01 INCUMBENT= SHIELD= ACTION=argmax OUT=runs/select-$(date +%s)
CKPTS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seed) SEED=${2:?--seed needs a value}; shift 2 ;;
    --seeds) SEEDS=${2:?--seeds needs a value}; shift 2 ;;
    --suite) SUITE=${2:?--suite needs a value}; shift 2 ;;
    --thresholds) THRESHOLDS=${2:?--thresholds needs a value}; shift 2 ;;
    --sr-tolerance) SR_TOL=${2:?--sr-tolerance needs a value}; shift 2 ;;
    --row-tolerance) ROW_TOL=${2:?--row-tolerance needs a value}; shift 2 ;;
    --incumbent) INCUMBENT=${2:?--incumbent needs a checkpoint}; shift 2 ;;
    --shield-margin) SHIELD=${2:?--shield-margin needs metres}; shift 2 ;;
    --action) ACTION=${2:?--action needs argmax or sample}; shift 2 ;;
    --out) OUT=${2:?--out needs a value}; shift 2 ;;
    -h | --help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    -*) die "unknown option $1 (see --help)" ;;
    *) CKPTS+=("$1"); shift ;;
  esac
done
[ ${#CKPTS[@]} -gt 0 ] || die "no checkpoint given (see --help)"
[[ $SEED =~ ^[0-9]+$ ]] || die "--seed = $SEED: not a non-negative integer"
[[ $SEEDS =~ ^[1-9][0-9]*$ ]] || die "--seeds = $SEEDS: not a positive integer"
[[ $SR_TOL =~ ^(0(\.[0-9]+)?|1(\.0+)?)$ ]] || die "--sr-tolerance = $SR_TOL: not a number in [0, 1]"
[[ $ROW_TOL =~ ^(0(\.[0-9]+)?|1(\.0+)?)$ ]] || die "--row-tolerance = $ROW_TOL: not a number in [0, 1]"
[ -z "$SHIELD" ] || [[ $SHIELD =~ ^0(\.[0-9]+)?$ ]] || die "--shield-margin = $SHIELD: not metres in [0, 1)"
[[ $ACTION =~ ^(argmax|sample)$ ]] || die "--action = $ACTION: not argmax or sample"
[ "$SEED" -ge 10 ] || die "--seed = $SEED: seeds $SEED..$((SEED + SEEDS - 1)) overlap the evaluation seeds 0..9"
for c in "${CKPTS[@]}"; do [ -f "$c" ] || die "checkpoint $c: no such file"; done
if [ -n "$INCUMBENT" ]; then
  [ -f "$INCUMBENT" ] || die "--incumbent $INCUMBENT: no such file"
  INCUMBENT=$(realpath "$INCUMBENT")
  found=
  for c in "${CKPTS[@]}"; do [ "$(realpath "$c")" = "$INCUMBENT" ] && found=1; done
  [ -n "$found" ] || die "--incumbent $INCUMBENT: not one of the checkpoints given (pass it as a CKPT too)"
fi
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
  python3 - "$1" "$2" "$3" "$SUITE" "$SEED" "$SEEDS" "$SHIELD" "$ACTION" <<'PY' 2>/dev/null
import json, sys
d, ck, t, suite = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
seed, seeds = int(sys.argv[5]), int(sys.argv[6])
shield = float(sys.argv[7]) if sys.argv[7] else None
m = json.load(open(f"{d}/model.json"))
s = json.load(open(f"{d}/eval/results.json")).get("setup", {})
ok = (m.get("training", {}).get("checkpoint") == ck and m.get("link_threshold") == t and s.get("suite") == suite
      and m.get("shield_margin") == shield and m.get("action", "argmax") == sys.argv[8]
      and s.get("seeds") == seeds and s.get("seed") == seed and s.get("policies") == ["learned"])
sys.exit(0 if ok else 1)
PY
}

: >"$OUT/candidates.tsv"
n=0 k=0 K=$((${#CKPTS[@]} * ${#THR[@]}))
for c in "${CKPTS[@]}"; do
  for t in "${THR[@]}"; do
    k=$((k + 1))
    d="$OUT/cand-$n-t$t"
    printf '%s\t%s\t%s\n' "$n" "$t" "$(realpath "$c")" >>"$OUT/candidates.tsv"
    if [ ! "$c" -nt "$d/model.json" ] && done_before "$d" "$(realpath "$c")" "$t"; then
      say "$k/$K: candidate $n: $c, threshold $t (evaluated before in $d, reused)"
      continue
    fi
    say "$k/$K: candidate $n: $c, threshold $t (progress: tail -f $d.eval.log)"
    rm -rf "$d/eval"
    "$ROOT/scripts/train.sh" --export --checkpoint "$(realpath "$c")" --out "$d" --name candidate \
      --link-threshold "$t" ${SHIELD:+--shield-margin "$SHIELD"} --action "$ACTION" >"$d.export.log" 2>&1 || die "export of $c failed (log: $d.export.log)"
    "$BIN/murmur" eval --suite "$SUITE" --policy learned --model "$d" --seeds "$SEEDS" --seed "$SEED" \
      --no-plot --out "$d/eval" >"$d.eval.log" 2>&1 || die "murmur eval of $d failed (log: $d.eval.log)"
  done
  n=$((n + 1))
done

python3 "$ROOT/models/train/selection.py" "$OUT" "$SUITE" "$SEED" "$SEEDS" "$SR_TOL" "$ROW_TOL" "$INCUMBENT"
