#!/usr/bin/env bash
# Training pipeline of the learned policy (models/train, models/binding).
#
#   scripts/train.sh [TRAIN.PY ARGS]           build, then python models/train/train.py ARGS (foreground)
#   scripts/train.sh --background [ARGS]       same, detached: nohup nice -n 19, log in the run dir
#   scripts/train.sh --imitate [IMITATE.PY ARGS]   build, then the DAgger warm start models/train/imitate.py
#   scripts/train.sh --background --imitate [ARGS] the same, detached
#   scripts/train.sh --export [EXPORT.PY ARGS] build, then python models/train/export.py ARGS
#   scripts/train.sh --test                    build, then the pytest suite of models/train/tests
#   scripts/train.sh --smoke                   --test, then a tiny training (3 curriculum stages),
#                                              a resume, an ONNX export + check, and the export
#                                              run by murmur eval and a lockstep swarm (minutes)
#
# Every mode first runs scripts/setup_python.sh (idempotent) and installs
# models/train/requirements.txt into that venv, then scripts/setup_ort.sh (the binding's teacher
# runs GA3C-CADRL on ONNX Runtime; its wheel is already in the wheelhouse), then builds the
# `murmur_sim` binding with maturin into it. Cargo builds go to $MURMUR_PY_TARGET (default: ../target-py next to the repo, so the
# binding never blocks the workspace's own target/), niced, with at most 2 jobs.
# Run directories: ~/.cache/murmur/train/<run-name>/ (checkpoints latest.pt + ckpt_*.pt,
# train.csv, train.png, train.log, args.json). Resume with --resume and the same --run-name.
set -euo pipefail
CALLER_PWD=$(pwd)
cd "$(dirname "$0")/.."
REPO=$(pwd -P)
CACHE=${MURMUR_CACHE:-$HOME/.cache/murmur}
export CARGO_TARGET_DIR=${MURMUR_PY_TARGET:-$(dirname "$REPO")/target-py}
export CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-2}
say() { printf 'train.sh: %s\n' "$*" >&2; }
die() { printf 'train.sh: ERROR: %s\n' "$*" >&2; exit 1; }

MODE=train
case "${1:-}" in
  --smoke | --test | --export | --background | --imitate) MODE=${1#--}; shift ;;
esac
SCRIPT=train.py
if [ "$MODE" = imitate ]; then MODE=train SCRIPT=imitate.py; fi
if [ "$MODE" = background ] && [ "${1:-}" = --imitate ]; then SCRIPT=imitate.py; shift; fi

# 1. Python env (+ our extra pins).
scripts/setup_python.sh >&2 || die "scripts/setup_python.sh failed"
VENV=$CACHE/venv
PY=$VENV/bin/python
[ -x "$PY" ] || die "no python at $PY after setup_python.sh"
mapfile -t REQS < <(grep -vE '^\s*(#|$)' models/train/requirements.txt)
if ! "$PY" -m pip install --quiet --no-index --find-links "$CACHE/wheels" --no-warn-conflicts "${REQS[@]}" 2>/dev/null; then
  say "downloading ${REQS[*]} into $CACHE/wheels"
  "$PY" -m pip download --quiet --only-binary=:all: -d "$CACHE/wheels" "${REQS[@]}" || die "pip download failed"
  "$PY" -m pip install --quiet --no-index --find-links "$CACHE/wheels" --no-warn-conflicts "${REQS[@]}" ||
    die "pip install of models/train/requirements.txt failed"
fi

MURMUR_ORT_DYLIB=${MURMUR_ORT_DYLIB:-$(scripts/setup_ort.sh)} || die "scripts/setup_ort.sh failed"
export MURMUR_ORT_DYLIB

# 2. The binding (pyo3 module into the venv) and the Rust reference binary of the tests.
say "building murmur_sim into $VENV (target $CARGO_TARGET_DIR)"
VIRTUAL_ENV=$VENV PATH="$VENV/bin:$PATH" nice -n 10 maturin develop --release --quiet \
  -m models/binding/Cargo.toml >&2 || die "maturin develop failed"
if [ "$MODE" = test ] || [ "$MODE" = smoke ]; then
  nice -n 10 cargo build --release --quiet -p murmur-py --no-default-features --bin murmur-features >&2 ||
    die "cargo build of murmur-features failed"
  export MURMUR_FEATURES_BIN=$CARGO_TARGET_DIR/release/murmur-features
fi

# Paths given by the caller (--out, --run-dir, --checkpoint) are relative to where it stood.
cd "$CALLER_PWD"
TRAIN=$REPO/models/train
case "$MODE" in
  train) exec nice -n 10 "$PY" "$TRAIN/$SCRIPT" "$@" ;;
  export) exec nice -n 10 "$PY" "$TRAIN/export.py" "$@" ;;
  background)
    RUN=small
    RUN_DIR=
    prev=
    for a in "$@"; do
      case "$prev" in --run-name) RUN=$a ;; --run-dir) RUN_DIR=$a ;; esac
      case "$a" in --run-name=*) RUN=${a#*=} ;; --run-dir=*) RUN_DIR=${a#*=} ;; esac
      prev=$a
    done
    RUN_DIR=${RUN_DIR:-$CACHE/train/$RUN}
    mkdir -p "$RUN_DIR"
    nohup nice -n 19 "$PY" -u "$TRAIN/$SCRIPT" "$@" >>"$RUN_DIR/train.log" 2>&1 </dev/null &
    pid=$!
    echo "$pid" >"$RUN_DIR/train.pid"
    say "training in the background: pid $pid, log $RUN_DIR/train.log"
    echo "$pid"
    ;;
  test) exec nice -n 10 "$PY" -m pytest -q "$TRAIN/tests" ;;
  smoke)
    T0=$(date +%s)
    nice -n 10 "$PY" -m pytest -q "$TRAIN/tests" || die "pytest failed"
    TMP=$(mktemp -d /tmp/murmur-smoke.XXXXXX)
    trap 'rm -rf "$TMP"' EXIT
    say "smoke training in $TMP"
    nice -n 10 "$PY" "$TRAIN/train.py" --smoke --run-name smoke --run-dir "$TMP/run" || die "smoke training failed"
    nice -n 10 "$PY" "$TRAIN/train.py" --smoke --run-name smoke --run-dir "$TMP/run" --resume --max-updates 6 ||
      die "smoke resume failed"
    grep -q '^6,' "$TMP/run/train.csv" || die "resume did not continue to update 6"
    nice -n 10 "$PY" "$TRAIN/train.py" --smoke --run-name fork --run-dir "$TMP/fork" \
      --init-from "$TMP/run/latest.pt" --start-stage 2 --max-updates 7 || die "smoke fork (--init-from) failed"
    # the fork continues the parent's counters (update 7) at the stage it was asked for (stage 2)
    grep -q '^7,[0-9]*,[0-9.]*,2,' "$TMP/fork/train.csv" || die "fork did not run update 7 at stage 2"
    # ... keeps its own copy of the parent, and the lineage plot finds both runs through it
    cmp -s "$TMP/run/latest.pt" "$TMP/fork/parent.pt" || die "fork kept no copy of its parent (parent.pt)"
    nice -n 10 "$PY" "$TRAIN/plot.py" "$TMP/lineage.png" --lineage "$TMP/fork/latest.pt" >/dev/null ||
      die "plot.py --lineage of the fork failed"
    nice -n 10 "$PY" "$TRAIN/export.py" --run-dir "$TMP/run" --out "$TMP/model" --name smoke || die "export failed"
    for f in encoder.onnx actor.onnx MODEL.md model.json; do
      [ -s "$TMP/model/$f" ] || die "export wrote no $f"
    done
    [ -s "$TMP/run/train.png" ] || die "no training curve"
    # DAgger warm start (teacher labels from Rust), its resume, its export, and a PPO fine-tune
    # forked from it: the whole imitation -> RL path on a tiny config.
    nice -n 10 "$PY" "$TRAIN/imitate.py" --smoke --run-dir "$TMP/dagger" || die "smoke imitation failed"
    # (resumed with the clockwise teacher: clockwise ORCA's distribution, drawn, behind the shield,
    # and a student that draws its move as a model exported with --action sample does)
    nice -n 10 "$PY" "$TRAIN/imitate.py" --smoke --run-dir "$TMP/dagger" --resume --max-iters 2 \
      --teacher teacher-cw --teacher-act sample --student-act sample --shield-margin 0.05 ||
      die "smoke imitation resume failed"
    grep -q '^6,' "$TMP/dagger/train.csv" || die "imitation resume did not continue to iteration 6"
    nice -n 10 "$PY" "$TRAIN/export.py" --checkpoint "$TMP/dagger/latest.pt" --out "$TMP/dagger-model" \
      --name smoke-dagger --shield-margin 0.05 --action sample || die "export of the imitation checkpoint failed"
    nice -n 10 "$PY" "$TRAIN/train.py" --smoke --run-name rl --run-dir "$TMP/rl" \
      --init-from "$TMP/dagger/latest.pt" --groups "2:free+crossing;4:circle" --kl-coef 0.1 \
      --critic-warmup 1 --max-updates 9 || die "PPO fork of the imitation (mixed groups, KL, critic warm-up) failed"
    grep -q '^9,' "$TMP/rl/train.csv" || die "the PPO fork did not reach update 9"
    # The Rust side runs the exported model: in-process eval and a lockstep swarm (one ONNX
    # Runtime per agent process, messages over iceoryx2; the pair starts within sensing range,
    # so broadcast must ask). scripts/test.sh builds the binaries first and sets
    # MURMUR_SMOKE_REQUIRE_RUST=1 so this part cannot be skipped there.
    BIN=${MURMUR_BIN_DIR:-$REPO/target/debug}
    if [ -x "$BIN/murmur" ] && [ -x "$BIN/murmur-world" ] && [ -x "$BIN/murmur-agent" ]; then
      "$BIN/murmur" eval --scenario circle --agents 4 --policy learned,learned-broadcast \
        --model "$TMP/model" --seeds 1 --no-plot --out "$TMP/eval" >/dev/null ||
        die "murmur eval could not run the exported model"
      "$BIN/murmur-world" --scenario pair-opposite --policy learned --model "$TMP/model" \
        --comm broadcast --mode lockstep --run-id "smoke-$$" --out "$TMP/swarm" >/dev/null ||
        die "the swarm could not run the exported model"
      grep -q '"ncr": 1.0' "$TMP/swarm/summary.json" || die "broadcast swarm summary lacks ncr 1.0"
      # A model exported with --action sample: `learned` is its draw, row for row.
      "$BIN/murmur" eval --scenario circle --agents 4 --policy learned,learned-sampled,learned-greedy \
        --model "$TMP/dagger-model" --seeds 2 --no-plot --out "$TMP/eval-drawn" >/dev/null ||
        die "murmur eval could not run the drawing model"
      "$PY" - "$TMP/eval-drawn/results.json" <<'PY' || die "learned on a drawing model is not learned-sampled"
import json, sys
rows = {r["policy"]: r for r in json.load(open(sys.argv[1]))["rows"]}
strip = lambda r: {k: r[k] for k in ("sr", "cr", "tr", "path_ratio", "tg_agent", "ticks", "shield_overrides")}
sys.exit(0 if strip(rows["learned"]) == strip(rows["learned-sampled"]) else 1)
PY
      say "the exported model ran in murmur eval and in a 2-agent lockstep swarm"
    elif [ "${MURMUR_SMOKE_REQUIRE_RUST:-0}" = 1 ]; then
      die "no murmur binaries in $BIN (cargo build --bins first)"
    else
      say "not running the exported model in Rust: no binaries in $BIN (cargo build --bins)"
    fi
    say "smoke passed in $(($(date +%s) - T0)) s"
    ;;
esac
