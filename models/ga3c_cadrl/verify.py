#!/usr/bin/env python3
"""Check ga3c_cadrl.onnx (onnxruntime) against the original TF checkpoint (TensorFlow).

Input sets:
  (a) sim_inputs.npz, if present: network inputs recorded from the package's own simulator by
      record_sim_inputs.py, with the probabilities that the package's own TF session returned;
  (b) synthetic but realistic inputs (default 5000): k uniform in 0..19, other agents within
      8 m, speeds <= 1.5 m/s, radii 0.2-0.6 m, rows sorted closest-last as the package does.

For each set: max |p_onnx - p_tf| over the 11 probabilities, and argmax agreement, in one
batch and row by row (batch 1, as a controller would call it). Then the contract checks:
rows at index >= k are ignored, k is truncated to an integer, and the row order matters.

    python models/ga3c_cadrl/verify.py [--onnx PATH] [--checkpoint-dir DIR] [--n 5000]
Exits non-zero if a tolerance is exceeded or an argmax differs (other than on a near-tie).
"""

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")  # plain Eigen kernels as the reference

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import convert  # noqa: E402  (fetch_checkpoint, names, sizes)

MAX_K = 19
ROW = 7
TOL_PROB = 1e-5  # max abs difference allowed on a probability
TIE = 1e-4  # an argmax difference is excused only if TF's top-2 gap is below this


class TFNet:
    def __init__(self, ckpt_prefix):
        import tensorflow.compat.v1 as tf
        tf.disable_eager_execution()
        self.graph = tf.Graph()
        with self.graph.as_default():
            self.sess = tf.Session(graph=self.graph)
            saver = tf.train.import_meta_graph(str(ckpt_prefix) + ".meta", clear_devices=True)
            saver.restore(self.sess, str(ckpt_prefix))
            self.x = self.graph.get_tensor_by_name(convert.TF_INPUT)
            self.p = self.graph.get_tensor_by_name(convert.TF_OUTPUT)

    def __call__(self, x):
        return self.sess.run(self.p, feed_dict={self.x: x})


class ONNXNet:
    def __init__(self, path):
        import onnxruntime as ort
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        self.sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    def __call__(self, x):
        return self.sess.run([convert.ONNX_OUTPUT], {convert.ONNX_INPUT: x})[0]


def synthetic_inputs(n, rng):
    """Realistic observations laid out as the package's GA3C-CADRL policy builds them."""
    x = np.zeros((n, convert.INPUT_LEN), dtype=np.float32)
    for i in range(n):
        k = rng.randint(0, MAX_K + 1)
        r_self = rng.uniform(0.2, 0.6)
        x[i, 0] = k
        x[i, 1] = rng.uniform(0.0, 10.0)  # distance to goal
        x[i, 2] = rng.uniform(-np.pi, np.pi)  # heading in the ego frame
        x[i, 3] = rng.uniform(0.5, 1.5)  # preferred speed
        x[i, 4] = r_self
        rows = []
        for _ in range(k):
            r = rng.uniform(0.2, 0.6)
            # centre within 8 m, not deeper than 0.1 m into the ego disc
            d = rng.uniform(r_self + r - 0.1, 8.0)
            a = rng.uniform(-np.pi, np.pi)
            px, py = d * np.cos(a), d * np.sin(a)
            s, b = rng.uniform(0.0, 1.5), rng.uniform(-np.pi, np.pi)
            dist = d - r_self - r
            rows.append([px, py, s * np.cos(b), s * np.sin(b), r, r_self + r, dist])
        # the package's "closest_last": sort by (-round(dist, 2), p_orthogonal)
        rows.sort(key=lambda row: (-round(row[6], 2), row[1]))
        for j, row in enumerate(rows):
            x[i, 5 + ROW * j: 5 + ROW * (j + 1)] = row
    return x


def compare(name, x, tf_net, onnx_net, p_ref_package=None):
    p_tf = tf_net(x)
    p_onnx = onnx_net(x)
    p_onnx_b1 = np.concatenate([onnx_net(x[i:i + 1]) for i in range(len(x))])
    ok = True
    a_tf = p_tf.argmax(1)
    top2 = np.sort(p_tf, axis=1)[:, -2:]
    gap = top2[:, 1] - top2[:, 0]
    print(f"[{name}] {len(x)} inputs, k histogram 0..19: "
          f"{np.bincount(x[:, 0].astype(int), minlength=MAX_K + 1).tolist()}")
    pairs = [("onnx(batch) vs tf", p_onnx), ("onnx(batch 1) vs tf", p_onnx_b1)]
    for label, p in pairs:
        diff = np.abs(p - p_tf).max()
        agree = (p.argmax(1) == a_tf)
        excused = (~agree) & (gap < TIE)
        print(f"  {label:<22} max|dp| = {diff:.3e}   argmax agree {agree.sum()}/{len(x)}"
              + (f" (near-ties: {excused.sum()})" if (~agree).any() else ""))
        ok &= diff <= TOL_PROB and bool(np.all(agree | excused))
    if p_ref_package is not None:
        diff = np.abs(p_onnx - p_ref_package).max()
        agree = (p_onnx.argmax(1) == p_ref_package.argmax(1))
        print(f"  {'onnx vs package run':<22} max|dp| = {diff:.3e}   argmax agree {agree.sum()}/{len(x)}"
              "   (probabilities the package's simulator got from TF while it ran)")
        ok &= diff <= TOL_PROB
    print(f"  smallest TF top-2 gap {gap.min():.2e}; max probability mean {p_tf.max(1).mean():.3f}")
    return ok


def contract_checks(x, tf_net, onnx_net, rng):
    """What the graph does with k and with the row order (checked on both runtimes)."""
    ok = True
    k = x[:, 0].astype(int)
    # 1. rows >= k are not read: fill them with garbage
    xg = x.copy()
    for i in range(len(x)):
        xg[i, 5 + ROW * k[i]:] = rng.uniform(-10, 10, size=convert.INPUT_LEN - 5 - ROW * k[i])
    # 2. k is cast to int32 (truncated): k + 0.7 behaves as k
    xf = x.copy()
    xf[:, 0] += 0.7
    # 3. order matters: reverse the k filled rows (closest first instead of last)
    xr = x.copy()
    for i in range(len(x)):
        rows = x[i, 5:5 + ROW * k[i]].reshape(-1, ROW)[::-1]
        xr[i, 5:5 + ROW * k[i]] = rows.reshape(-1)
    for net_name, net in (("tf", tf_net), ("onnx", onnx_net)):
        p = net(x)
        dg = np.abs(net(xg) - p).max()
        df = np.abs(net(xf) - p).max()
        pr = net(xr)
        multi = k >= 2
        dr = np.abs(pr - p)[multi].max()
        flips = (pr.argmax(1) != p.argmax(1))[multi].mean()
        print(f"  [{net_name}] garbage in rows >= k: max|dp| = {dg:.1e};  k+0.7 vs k: max|dp| = {df:.1e};"
              f"  reversed row order (k>=2): max|dp| = {dr:.2f}, argmax changes {100 * flips:.0f}%")
        ok &= dg == 0.0 and df == 0.0
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--onnx", type=Path, default=HERE / "ga3c_cadrl.onnx")
    ap.add_argument("--checkpoint-dir", type=Path, default=None)
    ap.add_argument("--cache-dir", type=Path, default=convert.DEFAULT_CACHE)
    ap.add_argument("--sim-inputs", type=Path, default=HERE / "sim_inputs.npz")
    ap.add_argument("--n", type=int, default=5000, help="number of synthetic inputs")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    import onnxruntime
    import tensorflow as tf

    ckpt_dir = args.checkpoint_dir or convert.fetch_checkpoint(args.cache_dir)
    tf_net = TFNet(ckpt_dir / convert.CKPT_NAME)
    onnx_net = ONNXNet(args.onnx)
    print(f"tensorflow {tf.__version__}, onnxruntime {onnxruntime.__version__}, "
          f"model {args.onnx} ({args.onnx.stat().st_size} bytes, sha256 {convert.sha256(args.onnx)[:16]}...)")

    ok = True
    if args.sim_inputs.is_file():
        sim = np.load(args.sim_inputs)
        ok &= compare("simulator", sim["x"].astype(np.float32), tf_net, onnx_net, sim["p_tf_package"])
    else:
        print(f"[simulator] {args.sim_inputs} not found (run record_sim_inputs.py); skipped")

    rng = np.random.RandomState(args.seed)
    x = synthetic_inputs(args.n, rng)
    ok &= compare("synthetic", x, tf_net, onnx_net)

    print("[contract]")
    ok &= contract_checks(x[:1000], tf_net, onnx_net, rng)

    print("PASS" if ok else "FAIL")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
