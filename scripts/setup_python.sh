#!/usr/bin/env bash
# Creates (or reuses) murmur's Python training environment: a virtualenv OUTSIDE the repo at
# ${MURMUR_CACHE:-$HOME/.cache/murmur}/venv with pinned torch, numpy, onnx, onnxruntime, maturin,
# gymnasium and pettingzoo; then checks it (forward/backward, one thread, ONNX export with the
# legacy TorchScript exporter at opset 17, and onnxruntime agreeing with torch).
#
# torch is installed as PyPI ships it, with its declared dependencies: PyPI's only Linux x86_64
# torch wheel is the CUDA build, so besides torch's 0.5 GB that is 2.3 GB of nvidia-*/cuda-*/triton
# wheels (the venv is 5.5 GB) that training on CPU never calls. They are pinned below like
# everything else and cached with the other wheels, so only the first run downloads them; torch
# then loads NVIDIA's own libraries, which a GPU machine can use. Nothing installed is modified.
# A venv made by earlier versions of this script has stub CUDA libraries written into torch/lib
# (marked by MURMUR_CUDA_STUBS.txt); such a torch is uninstalled and installed again from PyPI's
# wheel, since the stubs would shadow the real libraries.
#
# Idempotent: wheels are kept in $MURMUR_CACHE/wheels (pip's own HTTP cache does not work behind
# our registry proxy, which strips caching headers), a rerun installs from there without network.
# Environment: MURMUR_CACHE (cache root), MURMUR_PYTHON (interpreter, default python3, needs >= 3.11).
# Needs: python3 with venv.
set -euo pipefail

die() { printf '\nsetup_python: ERROR: %s\n' "$*" >&2; exit 1; }
T0=$(date +%s%N)
step() { # step MESSAGE: prints seconds since the start, then MESSAGE
  local ms=$((($(date +%s%N) - T0) / 1000000))
  printf 'setup_python: [%4d.%ds] %s\n' $((ms / 1000)) $((ms % 1000 / 100)) "$*"
}

TORCH_VERSION=2.15.0
# Everything but torch, fully pinned (transitive dependencies included, so an offline install from
# the wheelhouse either gets exactly these or fails).
REQUIREMENTS=(
  # torch's requirements: pure Python ...
  filelock==4.5.1 typing_extensions==4.16.0 setuptools==84.2.1 sympy==1.14.0 mpmath==1.3.0
  networkx==3.6.1 jinja2==3.1.6 markupsafe==3.0.4 fsspec==2026.9.0
  # ... and the CUDA runtime, as torch's own metadata resolves them
  cuda-toolkit==13.2.2 cuda-bindings==13.5.1 cuda-pathfinder==1.9.1 triton==3.9.0
  nvidia-cublas==13.4.1.3 nvidia-cuda-cccl==13.3.5.0.6 nvidia-cuda-cupti==13.2.86
  nvidia-cuda-nvrtc==13.2.86 nvidia-cuda-runtime==13.2.86 nvidia-cudnn-cu13==9.26.0.51
  nvidia-cufft==12.2.0.57 nvidia-cufile==1.17.1.22 nvidia-cusolver==12.2.0.11
  nvidia-cusparse==12.7.10.12 nvidia-cusparselt-cu13==0.8.1 nvidia-nccl-cu13==2.30.7
  nvidia-nvjitlink==13.5.79 nvidia-nvshmem-cu13==3.7.2 nvidia-nvtx==13.2.86
  # ONNX tooling
  numpy==2.4.6 onnx==1.23.2 protobuf==7.37.0 ml_dtypes==0.7.0
  onnxruntime==1.31.1 flatbuffers==25.12.19 packaging==26.4
  # building the pyo3 module, and environments
  maturin==1.16.0 gymnasium==1.4.0 pettingzoo==1.27.0 cloudpickle==3.1.3 farama-notifications==0.0.6
)

CACHE=${MURMUR_CACHE:-$HOME/.cache/murmur}
mkdir -p "$CACHE"
CACHE=$(cd "$CACHE" && pwd -P)
VENV=$CACHE/venv
WHEELS=$CACHE/wheels
PY=${MURMUR_PYTHON:-python3}

command -v "$PY" >/dev/null || die "$PY not found (set MURMUR_PYTHON to a CPython >= 3.11)"
"$PY" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 11))' ||
  die "$PY is $("$PY" -V 2>&1); torch $TORCH_VERSION + numpy 2.4 need CPython >= 3.11 (set MURMUR_PYTHON)"

# One setup at a time per cache dir (two engineers / CI sharing a machine).
if command -v flock >/dev/null; then
  exec 9>"$CACHE/.setup_python.lock"
  flock 9
fi

step "python: $("$PY" -V 2>&1), cache: $CACHE"

# 1. The venv: reuse when it runs and has the same interpreter version, else (re)create.
want_ver=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
if [ -x "$VENV/bin/python" ] && [ "$("$VENV/bin/python" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" = "$want_ver" ]; then
  step "reusing venv $VENV"
else
  rm -rf "$VENV"
  "$PY" -m venv "$VENV" || die "python3 -m venv failed (Debian: apt-get install python3-venv)"
  step "created venv $VENV"
fi
VPY=$VENV/bin/python
export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_CACHE_DIR=$CACHE/pip

# 2. A torch patched by an earlier version of this script (stub CUDA libraries in torch/lib, which
# pip does not own and so would leave behind) goes, whole, before the install below puts it back.
SITE=$("$VPY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
if [ -f "$SITE/torch/lib/MURMUR_CUDA_STUBS.txt" ]; then
  "$VPY" -m pip uninstall --quiet --yes torch || die "pip uninstall torch failed"
  rm -rf "$SITE/torch"
  step "removed a torch with CUDA stubs from an earlier setup; installing it as PyPI ships it"
fi

# 3. Wheels: install from the wheelhouse without network; on a miss, download into it and retry.
pip_offline() {
  "$VPY" -m pip install --quiet --no-index --find-links "$WHEELS" --no-warn-conflicts "$@"
}
PACKAGES=("${REQUIREMENTS[@]}" "torch==$TORCH_VERSION")
if pip_offline "${PACKAGES[@]}" 2>/dev/null; then
  step "installed from wheelhouse $WHEELS (no download)"
else
  step "wheelhouse incomplete: downloading pinned wheels from PyPI into $WHEELS"
  mkdir -p "$WHEELS"
  "$VPY" -m pip download --quiet --only-binary=:all: -d "$WHEELS" "${PACKAGES[@]}" ||
    die "pip download failed for the pinned requirements (PyPI reachable? pins still published?)"
  step "downloaded ($(du -sh "$WHEELS" | cut -f1) in wheelhouse)"
  pip_offline "${PACKAGES[@]}" || die "pip install from $WHEELS failed (see above)"
  step "installed"
fi
broken=$("$VPY" -m pip check) || die "pip check: installed packages miss declared dependencies: $broken"

# 4. Check the environment does what training and export need.
"$VPY" - "$TORCH_VERSION" "${REQUIREMENTS[@]}" <<'PY' || die "environment check failed (to start over: rm -rf $VENV)"
import importlib.metadata as md, os, sys, tempfile, time, warnings

warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export", category=DeprecationWarning)

want_torch, reqs = sys.argv[1], sys.argv[2:]
bad = []
for r in reqs + [f"torch=={want_torch}"]:
    name, ver = r.split("==")
    try:
        have = md.version(name)
    except md.PackageNotFoundError:
        have = None
    if have is None or have.split("+")[0] != ver:
        bad.append(f"{name}: want {ver}, have {have}")
if bad:
    sys.exit("wrong or missing packages:\n  " + "\n  ".join(bad))

t = time.perf_counter()
import torch
import torch.nn as nn
print(f"setup_python: check: import torch {torch.__version__} in {time.perf_counter() - t:.1f}s; "
      f"cuda available: {torch.cuda.is_available()}")
torch.set_num_threads(1)
assert torch.get_num_threads() == 1

class Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.l = nn.Linear(4, 3)
    def forward(self, x, mask):
        logits = self.l(x) + mask
        return logits, torch.softmax(logits, dim=-1)

torch.manual_seed(0)
m = Tiny()
opt = torch.optim.Adam(m.parameters(), lr=1e-2)
x, mask = torch.randn(8, 4), torch.zeros(8, 3)
for _ in range(3):
    logits, probs = m(x, mask)
    loss = -(probs[:, 0].log()).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
assert m.l.weight.grad is not None and torch.isfinite(m.l.weight.grad).all()

import numpy as np, onnx, onnxruntime as ort
with tempfile.TemporaryDirectory() as d:
    path = os.path.join(d, "tiny.onnx")
    t = time.perf_counter()
    torch.onnx.export(m, (x[:1], mask[:1]), path, input_names=["x", "mask"], output_names=["logits", "probs"],
                      dynamic_axes={k: {0: "batch"} for k in ["x", "mask", "logits", "probs"]},
                      opset_version=17, dynamo=False)
    model = onnx.load(path)
    onnx.checker.check_model(model)
    assert model.opset_import[0].version == 17
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    xb = np.random.default_rng(0).standard_normal((5, 4)).astype(np.float32)
    mb = np.zeros((5, 3), np.float32)
    got = sess.run(["logits", "probs"], {"x": xb, "mask": mb})
    with torch.no_grad():
        ref = [t.numpy() for t in m(torch.from_numpy(xb), torch.from_numpy(mb))]
    for g, r in zip(got, ref):
        assert g.shape == r.shape and np.allclose(g, r, atol=1e-5), (g, r)
    print(f"setup_python: check: forward/backward, 1 thread, onnx export opset 17 (dynamo=False), "
          f"onnxruntime {ort.__version__} == torch at batch 5 ({time.perf_counter() - t:.1f}s)")

import gymnasium, pettingzoo
print(f"setup_python: check: gymnasium {gymnasium.__version__}, pettingzoo {pettingzoo.__version__}")
PY
"$VENV/bin/maturin" --version >/dev/null || die "maturin does not run"
step "checks passed; venv size $(du -sh "$VENV" | cut -f1), wheelhouse $(du -sh "$WHEELS" 2>/dev/null | cut -f1)"
echo "python env ready: $VENV"
