"""DAgger warm start of the selective-communication policy: imitate murmur's teacher, batched.

One file, top to bottom (CleanRL style): hyper-parameters, environments of several agent counts
in one batch, DAgger rollouts, the aggregated data set, the cross-entropy update, logging,
checkpoints (the same format as train.py, so `train.py --init-from` fine-tunes with PPO and
`export.py` exports).

    python imitate.py --run-name dagger                  # ~/.cache/murmur/train/dagger/
    python imitate.py --run-name dagger --resume         # continue from its latest.pt
    python imitate.py --smoke --run-dir /tmp/x           # tiny config, a few iterations

Method (also in the model card):
  * Teacher: `murmur_agent::teacher` in Rust, labelled for every row of a batch with one
    GA3C-CADRL network call per tick (`BatchEnv.teacher_targets`): GA3C-CADRL in open space, ORCA
    within `switch_distance` of an obstacle, always over the 27 actions. The student matches the
    teacher's whole distribution (soft cross-entropy: GA3C-CADRL's softmax on its 11 actions,
    one-hot for ORCA), not only its argmax: a first run on argmax labels alone plateaued at a
    cross-entropy of 1.2-1.4 (accuracy about 0.5) after 80 iterations.
  * DAgger: at every tick every active agent executes the teacher's action with probability
    beta, else the student's argmax (its deployment action, with hard links p_link > 0.5).
    beta decays geometrically per iteration. EVERY visited state is labelled with the teacher's
    action there, whoever acted; the data set aggregates the last `buffer_iters` iterations
    (a bounded DAgger aggregate: older states are forgotten, so memory stays fixed).
  * What to say: messages are computed inside the batch exactly as in train.py (the message of
    tick t-1 of each neighbour, recomputed from the stored observation), so the imitation loss
    trains the message head through the aggregator.
  * Whom to ask: a relaxed gate. Each neighbour's message enters the aggregator's attention
    with the additive bias log p_link (a link half open counts half), so the imitation loss
    reaches the link head, and a cost `link_cost` * p_link per link pushes unused links shut.
    At deployment (and in the rollouts here) the gate is hard: p_link > 0.5.
  * Agent counts: one `murmur_sim.BatchEnv` per count (rows of one environment share a count);
    every iteration steps all of them, so every update sees 4- to 50-agent crowds side by side.
    Layouts: the training maps (free, intersection, narrow, sparse), `crossing` crowds, and
    `circle` only at agent counts the evaluation never uses (12, 24, 40) and at seeds far from
    the evaluation's 0..9 and the selection's 100..104.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import random
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
import murmur_sim  # noqa: E402
from network import FLAT_LEN, SIZES, Net, param_count  # noqa: E402
import runs  # noqa: E402
from plot import write_curves  # noqa: E402
from train import save_checkpoint  # noqa: E402


# ---------------------------------------------------------------------------------------------
# Hyper-parameters
# ---------------------------------------------------------------------------------------------
@dataclass
class Args:
    run_name: str = "dagger"
    run_dir: str = ""
    resume: bool = False
    init_from: str = ""  # start from another checkpoint's weights (optimiser and counters too)
    size: str = "small"
    seed: int = 7
    threads: int = 1
    # groups: "AGENTS:scenario+scenario+...;..." -> one BatchEnv per group, one env per scenario
    groups: str = ("4:free+intersection+narrow+sparse;8:free+intersection+narrow+sparse+crossing;"
                   "12:circle+crossing;16:crossing+sparse+free;24:circle+crossing;32:crossing;"
                   "40:circle;50:crossing")
    max_ticks: int = 500
    switch_distance: float = 1.0  # teacher: ORCA within this distance of an obstacle (m)
    teacher_intents: bool = False  # privileged teacher: neighbours move as the teacher chose for them at t-1
    # (measured: its labels differ from the plain teacher's on 0.1-0.7 % of rows, KL 0.001-0.006)
    rollout: int = 32  # ticks per iteration
    window: int = 8  # ticks per training minibatch (plus the tick before, for the messages)
    beta0: float = 1.0  # probability of executing the teacher's action, first iteration
    beta_decay: float = 0.98  # per iteration
    beta_min: float = 0.0
    buffer_iters: int = 40  # iterations kept in the aggregated data set
    train_steps: int = 48  # optimiser steps per iteration, one window of one (iteration, group)
    # chunk each: every group's newest chunk first, then random ones from the aggregate
    lr: float = 7e-4
    link_cost: float = 0.02  # per unit of p_link, per valid link
    max_grad_norm: float = 1.0
    link_threshold: float = 0.5
    total_steps: float = 2e7  # agent-steps collected
    max_iters: int = 0  # 0 = until total_steps
    episodes_window: int = 200  # episodes in the rolling metrics
    ckpt_minutes: float = 8.0
    ckpt_every: int = 50  # iterations
    keep_ckpts: int = 3
    plot_every: int = 10
    smoke: bool = False


SMOKE = dict(groups="2:free+crossing;4:circle", rollout=8, max_iters=4, buffer_iters=3, train_steps=3,
             max_ticks=12, ckpt_every=2, plot_every=2, episodes_window=20, window=4)

CSV_FIELDS = [
    "update", "agent_steps", "wall_s", "stage", "agents", "episodes", "ep_return", "sr", "cr", "tr", "ncr",
    "path_ratio", "beta", "ce_loss", "accuracy", "link_rate", "p_link", "sps",
    "t_sim", "t_teacher", "t_forward", "t_train", "sr_by_agents", "lr",
]


def parse_args(argv=None) -> tuple[Args, dict]:
    """The arguments, and the flags actually given (a resume overrides the checkpoint's with those)."""
    return runs.parse_dataclass_args(Args, argv, SMOKE, __doc__.split("\n")[0])


def main(argv=None):
    args, given = parse_args(argv)
    run_dir = runs.run_dir(args.run_name, args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    source = run_dir / "latest.pt" if args.resume else Path(args.init_from).expanduser() if args.init_from else None
    ck = torch.load(source, weights_only=False) if source is not None and source.exists() else None
    if args.resume and ck is not None:
        saved = {k: v for k, v in ck["args"].items() if k in {f.name for f in dataclasses.fields(Args)}}
        args = dataclasses.replace(args, **{**saved, **given, "resume": True})
    torch.set_num_threads(args.threads)
    groups = runs.parse_groups(args.groups)

    # ---- network, optimiser, state ------------------------------------------------------------
    net = Net(SIZES[args.size])
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    st = dict(update=0, global_step=0, stage=0, stage_step=0, wall=0.0, episodes=0, phase="dagger")
    window = deque(maxlen=args.episodes_window)
    if ck is not None:
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        for g in opt.param_groups:
            g["lr"] = args.lr
        if args.resume:
            st = ck["state"]
            window.extend(ck["window"])
        print(f"{'resumed' if args.resume else 'initialised from'} {source} at update {ck['state']['update']}")
    seed = args.seed * 1_000_003 + st["update"]
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    (run_dir / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))
    csv_path = run_dir / "train.csv"
    if not args.resume and csv_path.exists():
        csv_path.unlink()
    new_csv = not csv_path.exists()
    csv_file = open(csv_path, "a", newline="")
    writer = csv.DictWriter(csv_file, fieldnames=CSV_FIELDS)
    if new_csv:
        writer.writeheader()

    # ---- environments: one BatchEnv per agent count ---------------------------------------------
    # Seeds: far above the evaluation's 0..9 and the selection's 100..104, and new on a resume.
    base = 10_000_000 + (args.seed * 1_000_003 + st["update"] * 10_007) % (2**40)
    envs = [murmur_sim.BatchEnv(scen, n_envs=len(scen), agents=a, seed=base + 100_000 * k, max_ticks=args.max_ticks)
            for k, (a, scen) in enumerate(groups)]
    obs = [e.reset() for e in envs]
    prev_msg = [torch.zeros(e.n_rows, 32) for e in envs]
    last_x = [torch.from_numpy(o["features"]) for o in obs]  # features of the tick before a rollout
    print(f"run dir {run_dir}; net {args.size} ({param_count(net)} parameters); "
          f"groups {[(a, len(s)) for a, s in groups]}; {sum(e.n_rows for e in envs)} rows per tick")

    def checkpoint():
        state = dict(net=net.state_dict(), opt=opt.state_dict(), state=dict(st), window=list(window),
                     args={**dataclasses.asdict(args), "stage_agents": str(max(a for a, _ in groups))},
                     size=SIZES[args.size].to_dict(), torch_rng=torch.get_rng_state(),
                     np_rng=np.random.get_state(), py_rng=random.getstate())
        return save_checkpoint(run_dir, state, args.keep_ckpts)

    stopping, restore_signals = runs.stop_on_signals("iteration")
    buffer: deque = deque(maxlen=args.buffer_iters)  # one list of per-group chunks per iteration
    T = args.rollout
    t_start = time.time() - st["wall"]
    last_ckpt, last_ckpt_update = time.time(), st["update"]
    iters = 0

    while not stopping and st["global_step"] < args.total_steps and not (args.max_iters and iters >= args.max_iters):
        beta = max(args.beta_min, args.beta0 * args.beta_decay ** st["update"])
        prof = dict(sim=0.0, teacher=0.0, forward=0.0)
        chunk, finished = [], []
        hits = labelled = links_on = links_valid = 0
        p_sum = 0.0
        # ---- DAgger rollout: every group for T ticks ------------------------------------------
        for g, env in enumerate(envs):
            N = env.n_rows
            X = torch.zeros(T + 1, N, FLAT_LEN)
            X[0] = last_x[g]
            NB = torch.full((T, N, 32), -1, dtype=torch.long)
            PREV_OK = torch.zeros(T, N, dtype=torch.bool)
            ACTIVE = torch.zeros(T, N, dtype=torch.bool)
            LABEL = torch.zeros(T, N, dtype=torch.long)
            TARGET = torch.zeros(T, N, 27)
            KMAX = 1
            o = obs[g]
            for t in range(T):
                flat = torch.from_numpy(o["features"])
                X[t + 1] = flat
                nb = torch.from_numpy(o["nbr_rows"])
                NB[t] = nb
                PREV_OK[t] = torch.from_numpy(o["tick"] > 0)
                active = torch.from_numpy(o["status"] == 0)
                ACTIVE[t] = active
                k = max(1, int(o["nbr_count"].max()))
                KMAX = max(KMAX, k)
                t0 = time.time()
                target = torch.from_numpy(env.teacher_targets(switch_distance=args.switch_distance,
                                                              intents=args.teacher_intents))
                label = target.argmax(1)
                prof["teacher"] += time.time() - t0
                LABEL[t] = label
                TARGET[t] = target
                t0 = time.time()
                with torch.no_grad():
                    enc, msg, link_logits, nbr, mask = net.encode(flat, k, skip_empty=True)
                    p_link = F.softmax(link_logits, dim=-1)[..., 1]
                    nbk = nb[:, :k]
                    base_ok = (nbk >= 0) & PREV_OK[t][:, None] & (mask > 0)
                    links = (p_link > args.link_threshold) & base_ok
                    logits = net.actor_logits(enc, nbr, prev_msg[g][nbk.clamp(min=0)], links.float())
                    student = logits.argmax(1)
                prof["forward"] += time.time() - t0
                prev_msg[g] = msg
                valid = base_ok & active[:, None]
                links_on += int((links & valid).sum())
                links_valid += int(valid.sum())
                p_sum += float((p_link * valid).sum())
                hits += int(((student == label) & active).sum())
                labelled += int(active.sum())
                use_teacher = torch.rand(N) < beta
                act = torch.where(use_teacher, label, student)
                t0 = time.time()
                o = env.step(act.numpy().astype(np.int64), (links & valid).sum(1).numpy().astype(np.int64))
                prof["sim"] += time.time() - t0
                finished += env.pop_episodes()
            obs[g] = o
            last_x[g] = X[T].clone()
            chunk.append(dict(X=X, NB=NB, PREV_OK=PREV_OK, ACTIVE=ACTIVE, TARGET=TARGET, K=KMAX))
        buffer.append(chunk)

        # ---- imitation update: one optimiser step per (iteration, group) chunk; first every
        # group's newest chunk, then chunks drawn at random from the aggregate ------------------
        t0 = time.time()
        losses = []
        picks = [(len(buffer) - 1, g) for g in range(len(envs))]
        picks += [(random.randrange(len(buffer)), random.randrange(len(envs)))
                  for _ in range(max(0, args.train_steps - len(picks)))]
        for b, g in picks:
            c = buffer[b][g]
            t0w = random.randrange(max(1, T - args.window + 1))
            w = min(args.window, T)
            n_act = int(c["ACTIVE"][t0w:t0w + w].sum())
            if n_act == 0:
                continue
            ce, cost = imitation_loss(net, c, t0w, w)
            opt.zero_grad()
            ((ce + args.link_cost * cost) / n_act).backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
            opt.step()
            losses.append(ce.item() / n_act)
        t_train = time.time() - t0

        # ---- bookkeeping ---------------------------------------------------------------------
        steps = labelled
        iters += 1
        st["update"] += 1
        st["global_step"] += steps
        st["stage_step"] += steps
        st["episodes"] += len(finished)
        st["wall"] = time.time() - t_start
        window.extend(finished)
        wm = runs.window_metrics(window)
        sr, cr, tr, ncr = wm["sr"], wm["cr"], wm["tr"], wm["ncr"]
        by_a = {}
        for e in window:
            s = by_a.setdefault(e["agents"], [0, 0])
            s[0] += e["arrived"]
            s[1] += e["agents"]
        sr_by = " ".join(f"{a}:{v[0] / v[1]:.2f}" for a, v in sorted(by_a.items()))
        t_all = sum(prof.values()) + t_train
        row = dict(update=st["update"], agent_steps=st["global_step"], wall_s=round(st["wall"], 1), stage=0,
                   agents=max(a for a, _ in groups), episodes=st["episodes"],
                   ep_return=wm["ep_return"],
                   sr=sr, cr=cr, tr=tr, ncr=ncr, path_ratio=wm["path_ratio"],
                   beta=beta, ce_loss=float(np.mean(losses)), accuracy=hits / max(1, labelled),
                   link_rate=links_on / max(1, links_valid), p_link=p_sum / max(1, links_valid),
                   sps=steps / max(t_all, 1e-9), t_sim=prof["sim"], t_teacher=prof["teacher"],
                   t_forward=prof["forward"], t_train=t_train, sr_by_agents=sr_by, lr=opt.param_groups[0]["lr"])
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        csv_file.flush()
        print(f"it {st['update']:5d} | steps {st['global_step']:>10,} | {st['wall'] / 60:6.1f} min | beta {beta:.3f} "
              f"| ce {row['ce_loss']:.3f} acc {row['accuracy']:.2f} links {row['link_rate']:.2f} "
              f"| SR {sr:.2f} CR {cr:.2f} TR {tr:.2f} [{sr_by}] | {row['sps']:,.0f} sps "
              f"(sim {prof['sim']:.1f} teach {prof['teacher']:.1f} fwd {prof['forward']:.1f} train {t_train:.1f} s)",
              flush=True)
        if st["update"] % args.plot_every == 0:
            write_curves(str(csv_path), str(run_dir / "train.png"), f"{args.run_name} (DAgger, {args.size})")
        if st["update"] % args.ckpt_every == 0 or time.time() - last_ckpt >= 60 * args.ckpt_minutes:
            print(f"checkpoint {checkpoint()}", flush=True)
            last_ckpt, last_ckpt_update = time.time(), st["update"]

    restore_signals()
    if iters and last_ckpt_update != st["update"]:
        print(f"checkpoint {checkpoint()}")
    csv_file.close()
    print(f"done: {st['update']} iterations, {st['global_step']:,} agent-steps, {st['wall'] / 60:.1f} min")


def imitation_loss(net: Net, c: dict, t0: int, w: int):
    """Summed soft cross-entropy to the teacher's distribution over the active rows of ticks
    t0..t0+w of a chunk, and the summed relaxed link cost (p_link over valid links). Messages of
    tick t come from each neighbour's observation at t-1, recomputed in this forward pass (as
    train.py's PPO update), so the window encodes w + 1 ticks."""
    X = c["X"][t0:t0 + w + 1]
    NB, PREV_OK, ACTIVE, TARGET = (c[key][t0:t0 + w] for key in ("NB", "PREV_OK", "ACTIVE", "TARGET"))
    k = c["K"]
    T, N = ACTIVE.shape
    enc, msg, link_logits, nbr, mask = net.encode(X.reshape(-1, FLAT_LEN), k, skip_empty=True)
    E = enc.shape[1]
    enc = enc.reshape(T + 1, N, E)[1:].reshape(T * N, E)
    prev = msg.reshape(T + 1, N, 32)[:-1]
    link_logits = link_logits.reshape(T + 1, N, k, 2)[1:].reshape(T * N, k, 2)
    nbr = nbr.reshape(T + 1, N, k, 7)[1:].reshape(T * N, k, 7)
    mask = mask.reshape(T + 1, N, k)[1:].reshape(T * N, k)
    nbk = NB[:, :, :k]
    tix = torch.arange(T)[:, None, None].expand_as(nbk)
    m_nb = prev[tix, nbk.clamp(min=0)].reshape(T * N, k, 32)
    base = ((nbk >= 0) & PREV_OK[:, :, None]).reshape(T * N, k) & (mask > 0)
    log_p = F.log_softmax(link_logits, dim=-1)[..., 1]
    bias = torch.where(base, log_p.clamp(min=-30.0), torch.zeros_like(log_p))
    logits = net.actor_logits(enc, nbr, m_nb, base.float(), bias)
    act = ACTIVE.reshape(-1)
    ce = -(TARGET.reshape(T * N, -1)[act] * F.log_softmax(logits[act], dim=-1)).sum()
    cost = (log_p.exp() * (base & act[:, None])).sum()
    return ce, cost


if __name__ == "__main__":
    main()
