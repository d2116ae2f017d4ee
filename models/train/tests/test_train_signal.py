"""A SIGTERM to a training run ends it after the update in flight, with a checkpoint of that
update: a session that stops a background run loses nothing."""

import signal
import subprocess
import sys
from pathlib import Path

import torch

TRAIN = Path(__file__).resolve().parents[1] / "train.py"


def test_sigterm_checkpoints_the_last_update_and_exits_cleanly(tmp_path):
    run = tmp_path / "run"
    # many updates, checkpoints only at the end: the one found must come from the signal
    p = subprocess.Popen([sys.executable, "-u", str(TRAIN), "--smoke", "--run-name", "sig", "--run-dir", str(run),
                          "--max-updates", "100000", "--ckpt-every", "100000", "--ckpt-minutes", "1000"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in p.stdout:
        lines.append(line)
        if line.startswith("upd ") and int(line.split()[1]) >= 2:
            p.send_signal(signal.SIGTERM)
            break
    rest, _ = p.communicate(timeout=120)
    lines += rest.splitlines(keepends=True)
    assert p.returncode == 0, "".join(lines)
    out = "".join(lines)
    assert "SIGTERM: stopping after this update" in out
    last = max(int(l.split()[1]) for l in lines if l.startswith("upd "))
    ck = torch.load(run / "latest.pt", weights_only=False)
    assert ck["state"]["update"] == last
    assert last < 100000
