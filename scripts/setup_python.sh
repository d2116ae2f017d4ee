#!/usr/bin/env bash
# Creates (or reuses) murmur's Python training environment: a virtualenv OUTSIDE the repo at
# ${MURMUR_CACHE:-$HOME/.cache/murmur}/venv with pinned torch (CPU use), numpy, onnx, onnxruntime,
# maturin, gymnasium and pettingzoo; then checks it (forward/backward, one thread, ONNX export with
# the legacy TorchScript exporter at opset 17, and onnxruntime agreeing with torch).
#
# The torch route. PyPI's only Linux x86_64 torch wheel is the CUDA build: its requirements pull
# ~2.3 GB of nvidia-*/cuda-*/triton wheels (several GB unpacked), and with `--no-deps` it refuses to
# import ("ValueError: libcublasLt.so.*[0-9] not found in the system path"): libtorch_cpu.so,
# libtorch_cuda.so and libtorch_python.so are linked against libcudart, libcublas, libcudnn, ...
# PyPI has no CPU-only torch for this platform. So by default we install `torch --no-deps` plus its
# pure-Python requirements, and generate tiny stub libraries (one per missing CUDA soname, with the
# same symbol names and versions, every function returning an error) into torch/lib/, generated
# with cc from torch's own ELF tables. The dynamic loader is then satisfied, CUDA is never touched
# (torch.cuda.is_available() is False, device_count() is 0) and everything on CPU works. Any real
# CUDA call would fail or crash: this environment is for CPU training only.
# MURMUR_TORCH_CUDA=1 instead installs torch with all its nvidia packages (GPU machines).
#
# Idempotent: wheels are kept in $MURMUR_CACHE/wheels (pip's own HTTP cache does not work behind
# our registry proxy, which strips caching headers), a rerun installs from there without network.
# Environment: MURMUR_CACHE (cache root), MURMUR_PYTHON (interpreter, default python3, needs >= 3.11),
# MURMUR_TORCH_CUDA=1 (real CUDA libraries instead of stubs).
# Needs: python3 with venv, and for the stub route cc, readelf, ldd (gcc, binutils, libc-bin).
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
  # torch's own pure-Python requirements (torch itself goes in with --no-deps)
  filelock==4.5.1 typing_extensions==4.16.0 setuptools==84.2.1 sympy==1.14.0 mpmath==1.3.0
  networkx==3.6.1 jinja2==3.1.6 markupsafe==3.0.4 fsspec==2026.9.0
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
CUDA=${MURMUR_TORCH_CUDA:-0}

command -v "$PY" >/dev/null || die "$PY not found (set MURMUR_PYTHON to a CPython >= 3.11)"
"$PY" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 11))' ||
  die "$PY is $("$PY" -V 2>&1); torch $TORCH_VERSION + numpy 2.4 need CPython >= 3.11 (set MURMUR_PYTHON)"
if [ "$CUDA" != 1 ]; then
  for tool in cc readelf ldd; do
    command -v $tool >/dev/null || die "$tool not found: the CPU torch route needs it to build CUDA stubs (apt-get install gcc binutils)"
  done
fi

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

# 2. Wheels: install from the wheelhouse without network; on a miss, download into it and retry.
pip_offline() {
  "$VPY" -m pip install --quiet --no-index --find-links "$WHEELS" --no-warn-conflicts "$@"
}
if [ "$CUDA" = 1 ]; then TORCH_ARGS=("torch==$TORCH_VERSION"); else TORCH_ARGS=(--no-deps "torch==$TORCH_VERSION"); fi
install_all() { pip_offline "${REQUIREMENTS[@]}" && pip_offline "${TORCH_ARGS[@]}"; }
if install_all 2>/dev/null; then
  step "installed from wheelhouse $WHEELS (no download)"
else
  step "wheelhouse incomplete: downloading pinned wheels from PyPI into $WHEELS"
  mkdir -p "$WHEELS"
  "$VPY" -m pip download --quiet --only-binary=:all: -d "$WHEELS" "${REQUIREMENTS[@]}" ||
    die "pip download failed for the pinned requirements (PyPI reachable? pins still published?)"
  "$VPY" -m pip download --quiet --only-binary=:all: -d "$WHEELS" "${TORCH_ARGS[@]}" ||
    die "pip download torch==$TORCH_VERSION failed"
  step "downloaded ($(du -sh "$WHEELS" | cut -f1) in wheelhouse)"
  install_all || die "pip install from $WHEELS failed (see above)"
  step "installed"
fi

TORCH_LIB=$("$VPY" - <<'PY'
import importlib.util, os
spec = importlib.util.find_spec("torch")
print(os.path.join(os.path.dirname(spec.origin), "lib") if spec and spec.origin else "")
PY
)
[ -d "$TORCH_LIB" ] || die "torch is not installed in $VENV"

# 3. CUDA stubs (CPU route), or removal of old stubs (CUDA route).
STUB_MARKER=$TORCH_LIB/MURMUR_CUDA_STUBS.txt
STUB_STAMP=$TORCH_LIB/MURMUR_CUDA_STUBS.key # which torch build the stubs were made for
STUB_KEY="$TORCH_VERSION $(stat -c %s:%Y "$TORCH_LIB/libtorch_python.so" 2>/dev/null || echo none)"
if [ "$CUDA" = 1 ]; then
  if [ -f "$STUB_MARKER" ]; then
    (cd "$TORCH_LIB" && xargs rm -f <MURMUR_CUDA_STUBS.txt && rm -f MURMUR_CUDA_STUBS.txt MURMUR_CUDA_STUBS.key)
    step "removed CUDA stubs (MURMUR_TORCH_CUDA=1)"
  fi
elif [ -f "$STUB_MARKER" ] && [ "$(cat "$STUB_STAMP" 2>/dev/null)" = "$STUB_KEY" ] &&
  (cd "$TORCH_LIB" && xargs ls <MURMUR_CUDA_STUBS.txt >/dev/null 2>&1); then
  step "CUDA stubs already in place ($(wc -l <"$STUB_MARKER") libraries)"
else
  "$VPY" - "$TORCH_LIB" <<'PY' || die "generating CUDA stub libraries failed (see above)"
# Generates one stub shared library per CUDA soname that torch's libraries need but nobody
# provides, exporting the same symbols with the same symbol versions, so that the dynamic loader
# can load torch. Every stub function returns an error code (100 = cudaErrorNoDevice) and
# cudaGetDeviceCount reports 0 devices.
import glob, os, re, subprocess, sys, tempfile

torch_lib = sys.argv[1]
marker = os.path.join(torch_lib, "MURMUR_CUDA_STUBS.txt")
if os.path.exists(marker):
    for n in open(marker).read().split():
        if os.path.exists(os.path.join(torch_lib, n)):
            os.remove(os.path.join(torch_lib, n))
ext = glob.glob(os.path.join(torch_lib, "..", "_C.*.so"))
if not ext:
    sys.exit(f"no torch/_C.*.so next to {torch_lib}")
ext = os.path.realpath(ext[0])


def out(*a):
    return subprocess.run(a, check=True, capture_output=True, text=True).stdout


ldconfig = "/sbin/ldconfig" if os.path.exists("/sbin/ldconfig") else "ldconfig"
system = set(re.findall(r"^\s+(\S+) \(", out(ldconfig, "-p"), re.M))
closure, todo, missing = [], [ext], set()
while todo:  # the libraries loaded with torch._C, following DT_NEEDED inside torch's RPATH
    p = todo.pop()
    if p in closure:
        continue
    closure.append(p)
    dyn = out("readelf", "-d", "-W", p)
    rpath = re.findall(r"\((?:RPATH|RUNPATH)\)\s+Library r(?:un)?path: \[(.*)\]", dyn)
    dirs = [d.replace("$ORIGIN", os.path.dirname(p)) for d in ":".join(rpath).split(":") if d]
    for n in re.findall(r"\(NEEDED\)\s+Shared library: \[(.+?)\]", dyn):
        found = [os.path.join(d, n) for d in dirs if os.path.exists(os.path.join(d, n))]
        if found and os.path.dirname(os.path.realpath(found[0])) == os.path.realpath(torch_lib):
            todo.append(os.path.realpath(found[0]))
        elif not found and n not in system:
            missing.add(n)
if not missing:
    print("setup_python: torch finds all its libraries; no stubs needed")
    open(marker, "w").write("")
    sys.exit(0)

node_file, syms = {}, {}  # version node -> soname; soname -> {symbol: (node, type)}
for p in closure:
    cur = None
    for line in out("readelf", "-V", "-W", p).splitlines():
        m = re.search(r"File: (\S+)", line)
        if m:
            cur = m.group(1)
        m = re.search(r"Name: (\S+)\s+Flags", line)
        if m and cur in missing:
            node_file[m.group(1)] = cur
    for line in out("readelf", "--dyn-syms", "-W", p).splitlines():
        f = line.split()
        if len(f) >= 8 and f[6] == "UND" and "@" in f[7]:
            name, node = f[7].split("@", 1)
            node = node.lstrip("@")
            if node in node_file:
                syms.setdefault(node_file[node], {})[name] = (node, f[3])

SPECIAL = {"cudaGetDeviceCount": "int cudaGetDeviceCount(int *n) { if (n) *n = 0; return 100; }"}
# Unversioned references (nccl, cusparseLt, cufile have no symbol versions) go into a stub
# without a version script; found by asking the loader what is still undefined.
plain = sorted(s for s in missing if s not in node_file.values())
plain_home = plain[0] if plain else sorted(missing)[0]


def build(extra):
    tmp = tempfile.mkdtemp(prefix="murmur-cudastub")
    built = []
    for so in sorted(missing):
        table = dict(syms.get(so, {}))
        if so == plain_home:
            for s in extra:
                table.setdefault(s, (None, "FUNC"))
        lines = ["/* murmur setup_python.sh: CUDA stub for CPU-only torch; not a real library */",
                 'static const char msg[] = "murmur CUDA stub: this torch install has no CUDA";']
        nodes = {}
        for name, (node, typ) in sorted(table.items()):
            nodes.setdefault(node, []).append(name)
            if name in SPECIAL:
                lines.append(SPECIAL[name])
            elif typ == "OBJECT":
                lines.append(f"char {name}[256];")
            elif re.search(r"(Error|Status)(String|Name)$", name):
                lines.append(f"const char *{name}(void) {{ return msg; }}")
            else:
                lines.append(f"int {name}(void) {{ return 100; }}")
        c, v = os.path.join(tmp, so + ".c"), os.path.join(tmp, so + ".map")
        open(c, "w").write("\n".join(lines) + "\n")
        cmd = ["cc", "-shared", "-fPIC", "-O0", "-w", f"-Wl,-soname,{so}", "-o", os.path.join(torch_lib, so), c]
        versioned = {n: names for n, names in nodes.items() if n}
        if versioned:
            open(v, "w").write("".join(f"{n} {{ global: {' '.join(x + ';' for x in names)} }};\n"
                                       for n, names in versioned.items()))
            cmd.insert(1, f"-Wl,--version-script={v}")
        subprocess.run(cmd, check=True)
        built.append(so)
    open(marker, "w").write("\n".join(built) + "\n")
    return built


extra = set()
for attempt in range(3):
    built = build(extra)
    res = subprocess.run(["ldd", "-r", ext], capture_output=True, text=True)
    text = res.stdout + res.stderr
    if "not found" in text:
        sys.exit("still missing after stubbing:\n" + "\n".join(l for l in text.splitlines() if "not found" in l))
    und = set(re.findall(r"undefined symbol: (\S+)", text))
    if not und - extra:
        break
    extra |= und
if und:
    sys.exit(f"{len(und)} symbols still undefined, e.g. {sorted(und)[:5]}")
print(f"setup_python: built {len(built)} CUDA stub libraries in {torch_lib}: {' '.join(built)}")
PY
  printf '%s\n' "$STUB_KEY" >"$STUB_STAMP"
  step "generated CUDA stubs"
fi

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
