"""Where a policy's path length goes: jitter or detour, and how it moves.

    python models/train/path_parts.py CHECKPOINT [--scenario circle] [--agents 50] [--seed 777]

Runs one episode of the deterministic (argmax) policy, as deployed, in the Rust simulator and
prints the mean path ratio, the same after smoothing every path over 5, 11 and 21 ticks (what
is left is detour; what smoothing removes is zig-zag), the share of active ticks at each speed,
how often a moving agent turns, and how often it reverses the turn of its previous tick.
It found that the shipped model's circle-50 path ratio of 1.44 is 1.32 once
smoothed over 11 ticks (models/train/README.md), which is why train.py has --action-scale.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
import murmur_sim  # noqa: E402
from network import Net, NetSize  # noqa: E402
from train import neighbour_messages, new_group, record_tick, tick_buffers, within_budget  # noqa: E402

SPEEDS = np.array([0.0, 0.5, 1.0])  # murmur_protocol::actions::SPEED_FACTORS
TURNS = np.array([-1 / 6, -1 / 8, -1 / 12, -1 / 24, 0, 1 / 24, 1 / 12, 1 / 8, 1 / 6]) * np.pi  # TURN_ANGLES


def smoothed_length(path: np.ndarray, window: int) -> float:
    """Length of `path` [T, 2] after a centred moving average over `window` points, from its
    first point to its last: a straight path keeps its length, a zig-zag around it loses the
    zig-zag. (The average near the ends is over held end points, so the true ends are joined
    on; without them a straight path would come out shorter by about a window.)"""
    if len(path) < 2:
        return 0.0
    k = np.ones(window) / window
    pad = (window // 2, window - 1 - window // 2)
    q = np.stack([np.convolve(np.pad(path[:, d], pad, mode="edge"), k, "valid") for d in range(2)], 1)
    q = np.concatenate([path[:1], q, path[-1:]])
    return float(np.linalg.norm(np.diff(q, axis=0), axis=-1).sum())


def episode(net: Net, scenario: str, agents: int, seed: int, max_ticks: int):
    """Positions [T + 1, A, 2], actions [T, A], active [T, A] and goals of one greedy episode."""
    env = murmur_sim.BatchEnv([scenario], n_envs=1, agents=agents, seed=seed, max_ticks=max_ticks)
    g = new_group(env)
    obs, prev_msg, B = g["obs"], g["prev_msg"], tick_buffers(g, 1)
    st = env.world_state(0)
    pos, acts, active_rows = [st["position"].copy()], [], []
    for _ in range(max_ticks):
        flat, nb, active, prev_ok, k = record_tick(B, 0, obs)
        with torch.no_grad():
            enc, msg, link_logits, nbr, mask = net.encode(flat, k, skip_empty=True)
            links = (F.softmax(link_logits, -1)[..., 1] > 0.5) & (mask > 0) & active[:, None]
            m_nb, heard = neighbour_messages(prev_msg, nb, prev_ok, k, B["DELIV"][0])
            sent = (within_budget(links, B["BUDGET"][0]) & heard).float()
            a = net.actor_logits(enc, nbr, m_nb, sent, skip_silent=True).argmax(-1)
        prev_msg = msg
        acts.append(a.numpy().copy())
        active_rows.append(active.numpy().copy())
        obs = env.step(a.numpy().astype(np.int64), links.sum(1).numpy().astype(np.int64))
        if env.pop_episodes():  # the environment restarted: the episode is over
            break
        pos.append(env.world_state(0)["position"].copy())
    T = len(pos) - 1
    return np.array(pos), np.array(acts)[:T], np.array(active_rows)[:T], st["goal"].copy()


def parts(pos: np.ndarray, acts: np.ndarray, active: np.ndarray, goal: np.ndarray) -> dict:
    """The figures printed by main, from one episode."""
    step = np.linalg.norm(np.diff(pos, axis=0), axis=-1)  # [T, A]
    straight = np.linalg.norm(goal - pos[0], axis=-1)
    out = {"path_ratio": float(np.mean(step.sum(0) / straight))}
    for w in (5, 11, 21):
        lengths = []
        for i in range(pos.shape[1]):
            moved = np.nonzero(step[:, i] > 1e-9)[0]
            lengths.append(smoothed_length(pos[: moved.max() + 2, i], w) if len(moved) else 0.0)
        out[f"smoothed_{w}"] = float(np.mean(np.array(lengths) / straight))
    speed, turn = SPEEDS[acts // 9], TURNS[acts % 9]
    moving = active & (speed > 0)
    out["speed_share"] = [float(np.mean(speed[active] == s)) for s in SPEEDS]
    out["turning_share"] = float(np.mean(turn[moving] != 0))
    out["mean_abs_turn"] = float(np.mean(np.abs(turn[moving])))
    flips = (turn[1:] * turn[:-1] < 0) & active[1:] & active[:-1]
    out["reversals_per_tick"] = float(flips.sum() / max(1, active.sum()))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--scenario", default="circle")
    p.add_argument("--agents", type=int, default=50)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--max-ticks", type=int, default=500)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    ck = torch.load(a.checkpoint, map_location="cpu", weights_only=False)
    net = Net(NetSize(**ck["size"]))
    net.load_state_dict(ck["net"])
    net.eval()
    r = parts(*episode(net, a.scenario, a.agents, a.seed, a.max_ticks))
    print(f"{a.scenario} {a.agents}, seed {a.seed}: path ratio {r['path_ratio']:.3f}; smoothed over 5 / 11 / 21 ticks "
          f"{r['smoothed_5']:.3f} / {r['smoothed_11']:.3f} / {r['smoothed_21']:.3f}")
    print("  active ticks at speed 0 / 0.5 / 1: " + " / ".join(f"{s:.2f}" for s in r["speed_share"]))
    print(f"  moving ticks that turn {r['turning_share']:.2f}, mean |turn| {r['mean_abs_turn']:.3f} rad; "
          f"turn reversals per active tick {r['reversals_per_tick']:.3f}")


if __name__ == "__main__":
    main()
