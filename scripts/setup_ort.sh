#!/usr/bin/env bash
# Makes the ONNX Runtime shared library that the `ort` crate loads at run time (feature
# `load-dynamic`) available at ${MURMUR_CACHE:-$HOME/.cache/murmur}/onnxruntime/, taking it from
# PyPI's onnxruntime wheel (the only place this project can get it: ort's own download feature
# needs a CDN we cannot reach). Does NOT need the venv of setup_python.sh.
#
# Idempotent: a second run only re-checks the file's checksum and prints the path; with the wheel
# already in $MURMUR_CACHE/wheels (setup_python.sh puts it there too) no network is needed.
# Needs python3 (its pip for the download, its zipfile for the extraction).
# stdout: exactly one line, the absolute path of the .so (for `ORT_DYLIB_PATH=$(scripts/setup_ort.sh)`).
# Everything else goes to stderr.
#
# Environment:
#   MURMUR_CACHE        cache root (default ~/.cache/murmur); the wheel is kept in $MURMUR_CACHE/wheels
#   MURMUR_ORT_VERSION  onnxruntime version (default 1.31.1; ort 2.0.0-rc.15 is built for 1.31)
set -euo pipefail

log() { printf 'setup_ort: %s\n' "$*" >&2; }
die() { printf 'setup_ort: ERROR: %s\n' "$*" >&2; exit 1; }

ORT_VERSION=${MURMUR_ORT_VERSION:-1.31.1}
CACHE=${MURMUR_CACHE:-$HOME/.cache/murmur}
mkdir -p "$CACHE"
CACHE=$(cd "$CACHE" && pwd -P)
DEST=$CACHE/onnxruntime
LIB=libonnxruntime.so.$ORT_VERSION
SO=$DEST/$LIB
STAMP=$SO.sha256

[ "$(uname -s)" = Linux ] || die "only Linux is supported (got $(uname -s))"
case "$(uname -m)" in
  x86_64 | aarch64) ARCH=$(uname -m) ;;
  *) die "unsupported CPU architecture $(uname -m) (onnxruntime wheels: x86_64, aarch64)" ;;
esac

# Fast path: already extracted and the checksum still matches.
if [ -f "$SO" ] && [ -f "$STAMP" ] && [ "$(sha256sum "$SO" | cut -d' ' -f1)" = "$(cat "$STAMP")" ]; then
  log "onnxruntime $ORT_VERSION already present"
  printf '%s\n' "$SO"
  exit 0
fi

command -v python3 >/dev/null || die "python3 not found (needed to download and unpack the wheel)"
export PIP_CACHE_DIR=$CACHE/pip PIP_DISABLE_PIP_VERSION_CHECK=1
WHEELS=$CACHE/wheels # shared with setup_python.sh; pip's HTTP cache does not work behind our proxy
TMP=$(mktemp -d "$CACHE/.ort-tmp.XXXXXX")
trap 'rm -rf "$TMP"' EXIT
start=$(date +%s)
WHEEL=$(ls "$WHEELS"/onnxruntime-"$ORT_VERSION"-*"$ARCH"*.whl 2>/dev/null | head -n1 || true)
if [ -n "$WHEEL" ]; then
  log "using $WHEEL"
else
  python3 -m pip --version >/dev/null 2>&1 || die "python3 has no pip (apt-get install python3-pip)"
  log "downloading onnxruntime==$ORT_VERSION wheel from PyPI into $WHEELS"
  mkdir -p "$WHEELS"
  # --platform/--python-version: the wheel is CPython-specific but libonnxruntime.so inside is not,
  # so pin one tag instead of depending on which python3 this machine has.
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --platform "manylinux_2_28_$ARCH" --python-version 3.11 --implementation cp \
    -d "$WHEELS" "onnxruntime==$ORT_VERSION" >&2 ||
    die "pip download onnxruntime==$ORT_VERSION failed (is PyPI reachable? does that version exist?)"
  WHEEL=$(ls "$WHEELS"/onnxruntime-"$ORT_VERSION"-*"$ARCH"*.whl 2>/dev/null | head -n1 || true)
  [ -n "$WHEEL" ] || die "pip produced no onnxruntime-$ORT_VERSION wheel in $WHEELS"
fi

python3 - "$WHEEL" "$TMP/out" "$LIB" >&2 <<'PY' || die "could not extract $LIB from $(basename "$WHEEL")"
import sys, zipfile, os
wheel, out, lib = sys.argv[1:]
want = {"onnxruntime/capi/" + lib, "onnxruntime/capi/libonnxruntime_providers_shared.so"}
os.makedirs(out)
with zipfile.ZipFile(wheel) as z:
    names = set(z.namelist())
    if "onnxruntime/capi/" + lib not in names:
        found = sorted(n for n in names if "libonnxruntime" in n)
        sys.exit(f"{lib} not in wheel; it has: {found}")
    for n in want & names:
        with z.open(n) as src, open(os.path.join(out, os.path.basename(n)), "wb") as dst:
            dst.write(src.read())
PY

mkdir -p "$DEST"
chmod 0755 "$TMP/out"/*.so*
for f in "$TMP/out"/*; do mv -f "$f" "$DEST/"; done # same filesystem: each mv is atomic
ln -sfn "$LIB" "$DEST/libonnxruntime.so.1"          # its SONAME
ln -sfn "$LIB" "$DEST/libonnxruntime.so"
sha256sum "$SO" | cut -d' ' -f1 >"$STAMP"
log "extracted $LIB ($(du -h "$SO" | cut -f1)) in $(($(date +%s) - start)) s"
printf '%s\n' "$SO"
