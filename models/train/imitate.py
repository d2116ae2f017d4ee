"""DAgger warm start of the selective-communication policy: imitate murmur's teacher, batched.

One file, top to bottom (CleanRL style): hyper-parameters, where a run starts, DAgger rollouts
of environments of several agent counts, the update on the aggregated data set and its
cross-entropy loss, logging, and the loop that calls them. Rollout bookkeeping and checkpoints are
train.py's (the same checkpoint format, so `train.py --init-from` fine-tunes with PPO and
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
    beta, else the student's argmax (or, with --student-act sample, a draw from its softmax, as
    a model exported with --action sample acts), with hard links p_link > 0.5.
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

import dataclasses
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
from network import MSG_DIM, NUM_ACTIONS, SIZES, Net, param_count  # noqa: E402
import export  # noqa: E402
import runs  # noqa: E402
from plot import write_curves  # noqa: E402
from runs import flag  # noqa: E402
from train import (batch_envs, encode_window, neighbour_messages, new_group, record_parent, record_tick,  # noqa: E402
                   save_run, shield_of, within_budget,
                   seed_all, tick_buffers)


# ---------------------------------------------------------------------------------------------
# Hyper-parameters (every field is a --flag; `python imitate.py --help` lists them)
# ---------------------------------------------------------------------------------------------
@dataclass
class Args:
    run_name: str = flag("dagger", "name of the run: its directory is ~/.cache/murmur/train/<run-name>")
    run_dir: str = flag("", "run directory instead of ~/.cache/murmur/train/<run-name>")
    resume: bool = flag(False, "continue this run from its latest.pt; hyper-parameters come from the checkpoint, "
                               "flags given now override them")
    init_from: str = flag("", "start from another checkpoint's weights and optimiser (the counters start at 0)")
    size: str = flag("small", f"network size: {' | '.join(SIZES)} (network.SIZES)")
    seed: int = flag(7, "seed of the random generators and of the environments")
    threads: int = flag(1, "torch intra-op threads")
    groups: str = flag("4:free+intersection+narrow+sparse;8:free+intersection+narrow+sparse+crossing;"
                       "12:circle+crossing;16:crossing+sparse+free;24:circle+crossing;32:crossing;"
                       "40:circle;50:crossing",
                       '"AGENTS[@RADIUS]:scenario+scenario+...;...": one BatchEnv per group, one environment per '
                       "scenario; @RADIUS sets its robots' radius in metres")
    max_ticks: int = flag(500, "ticks after which an episode times out")
    channels: str = flag("", "radio channels drawn per environment, comma separated: presets (ideal, wifi-open, "
                             "wifi-indoor, lossy), drop:P, disk:METRES or TOML files; environment e of a batch gets "
                             "channels[e % len]; empty = ideal")
    teacher: str = flag("teacher", "who labels, as `murmur eval --policy` names it: teacher (GA3C-CADRL in open space, "
                                   "ORCA near obstacles), teacher-orca, or teacher-cw (clockwise-leaning ORCA in open "
                                   "space, its command as a distribution over the neighbouring actions) or "
                                   "teacher-priority (ORCA by right of way from every neighbour's goal distance: "
                                   "privileged, measured and not trained with); models/train/teachers.md")
    teacher_act: str = flag("argmax", "the teacher's executed move (probability beta): its targets' argmax, or a draw "
                                      "from them (sample; teacher-cw's argmax jams where its draws do not)")
    student_act: str = flag("argmax", "the student's executed move (probability 1 - beta): its argmax, or a draw from "
                                      "softmax(logits) (sample: how a model exported with --action sample acts, so "
                                      "DAgger visits the states that model reaches)")
    shield_margin: float = flag(-1.0, "roll out behind the deployed collision shield with this margin, metres "
                                      "(train.py's flag; -1 = no shield)")
    switch_distance: float = flag(1.0, "teacher: ORCA within this distance of an obstacle (m), GA3C-CADRL beyond")
    teacher_intents: bool = flag(False, "privileged teacher: neighbours move as the teacher chose for them at t-1 "
                                        "(measured: its labels differ from the plain teacher's on 0.1-0.7 % of rows, "
                                        "KL 0.001-0.006)")
    rollout: int = flag(32, "ticks per iteration")
    window: int = flag(8, "ticks per training minibatch (plus the tick before, for the messages)")
    beta0: float = flag(1.0, "probability of executing the teacher's action, first iteration ...")
    beta_decay: float = flag(0.98, "... times this per iteration ...")
    beta_min: float = flag(0.0, "... and never below this")
    buffer_iters: int = flag(40, "iterations kept in the aggregated data set")
    train_steps: int = flag(48, "optimiser steps per iteration, one window of one (iteration, group) chunk each: "
                                "every group's newest chunk first, then random ones from the aggregate")
    lr: float = flag(7e-4, "Adam learning rate")
    link_cost: float = flag(0.02, "cost per unit of p_link, per valid link (shuts links the actor does not use)")
    max_grad_norm: float = flag(1.0, "clip of the gradient norm")
    link_threshold: float = flag(0.5, "the rollouts' hard link gate: a link opens when p_link exceeds this")
    total_steps: float = flag(2e7, "agent-steps collected")
    max_iters: int = flag(0, "stop after this many iterations of this invocation (0 = until --total-steps)")
    episodes_window: int = flag(200, "episodes in the rolling metrics")
    ckpt_minutes: float = flag(8.0, "checkpoint after the first iteration that ends this long after the last ...")
    ckpt_every: int = flag(50, "... and every this many iterations")
    keep_ckpts: int = flag(3, "numbered checkpoints kept beside latest.pt")
    plot_every: int = flag(10, "redraw train.png every this many iterations")
    smoke: bool = flag(False, "tiny configuration for tests (SMOKE in imitate.py): a few iterations of a few ticks")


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


TEACHERS = ("teacher", "teacher-orca", "teacher-cw")


def args_error(args: Args) -> str | None:
    """Why these arguments cannot run, naming the flag and its value, or None."""
    if args.teacher not in TEACHERS:
        return f"--teacher = {args.teacher!r}: must be one of {', '.join(TEACHERS)}"
    if args.teacher_act not in ("argmax", "sample"):
        return f"--teacher-act = {args.teacher_act!r}: must be argmax or sample"
    if args.student_act not in ("argmax", "sample"):
        return f"--student-act = {args.student_act!r}: must be argmax or sample"
    if args.shield_margin >= 0 and (msg := export.shield_error(args.shield_margin, "--shield-margin")):
        return msg
    return None


# ---------------------------------------------------------------------------------------------
# Where a run starts (the checkpoint format is train.py's)
# ---------------------------------------------------------------------------------------------
def load_source(args: Args, given: dict, run_dir: Path) -> tuple[Args, Path | None, dict | None]:
    """The checkpoint the run starts from (its latest.pt with --resume, else --init-from's, if
    there), with the arguments it runs with: a resume's are the checkpoint's with the flags given
    now on top."""
    source = run_dir / "latest.pt" if args.resume else Path(args.init_from).expanduser() if args.init_from else None
    ck = torch.load(source, weights_only=False) if source is not None and source.exists() else None
    if args.resume and ck is not None:
        saved = {k: v for k, v in ck["args"].items() if k in {f.name for f in dataclasses.fields(Args)}}
        args = dataclasses.replace(args, **{**saved, **given, "resume": True})
    return args, source, ck


def start_state(args: Args, run_dir: Path, net: Net, opt, source: Path | None, ck: dict | None):
    """The run's counters and episode window, with `net` and `opt` loaded from the checkpoint if
    there is one (a resume continues its counters, --init-from starts them at 0 and records the
    parent and its phases, as a PPO fork does), and the random generators seeded anew from the
    update, so a resume draws new samples."""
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
        elif args.init_from:
            record_parent(st, run_dir, source, ck)
        print(f"{'resumed' if args.resume else 'initialised from'} {source} at update {ck['state']['update']}")
    seed_all(args.seed * 1_000_003 + st["update"])
    return st, window


# ---------------------------------------------------------------------------------------------
# DAgger rollout, the imitation update and its loss
# ---------------------------------------------------------------------------------------------
def dagger_rollout(net: Net, g: dict, args: Args, beta: float, prof: dict, tally: dict) -> dict:
    """--rollout ticks of group g: every active agent executes the teacher's action with
    probability beta, else the student's deployment action (its argmax, or a draw with
    --student-act sample; hard links), and every
    visited state is labelled with the teacher's distribution there. Returns the chunk for the
    aggregate; adds the timings to `prof` and the counts to `tally`."""
    env, o, N, T = g["env"], g["obs"], g["env"].n_rows, args.rollout
    c = dict(tick_buffers(g, T), TARGET=torch.zeros(T, N, NUM_ACTIONS), K=1)
    for t in range(T):
        flat, nb, active, prev_ok, k = record_tick(c, t, o)
        c["K"] = max(c["K"], k)
        t0 = time.time()
        target = torch.from_numpy(env.teacher_targets(switch_distance=args.switch_distance,
                                                      intents=args.teacher_intents, teacher=args.teacher))
        label = target.argmax(1)
        executed = torch.multinomial(target, 1)[:, 0] if args.teacher_act == "sample" else label
        prof["teacher"] += time.time() - t0
        c["TARGET"][t] = target
        t0 = time.time()
        with torch.no_grad():
            enc, msg, link_logits, nbr, mask = net.encode(flat, k, skip_empty=True)
            p_link = F.softmax(link_logits, dim=-1)[..., 1]
            m_nb, heard = neighbour_messages(g["prev_msg"], nb, prev_ok, k, c["DELIV"][t])
            base_ok = heard & (mask > 0)
            links = within_budget((p_link > args.link_threshold) & base_ok, c["BUDGET"][t])
            logits = net.actor_logits(enc, nbr, m_nb, links.float())
            greedy = logits.argmax(1)
            student = (torch.multinomial(F.softmax(logits, dim=1), 1)[:, 0] if args.student_act == "sample"
                       else greedy)
        prof["forward"] += time.time() - t0
        g["prev_msg"] = msg
        valid = base_ok & active[:, None]
        tally["links_on"] += int((links & valid).sum())
        tally["links_valid"] += int(valid.sum())
        tally["p_sum"] += float((p_link * valid).sum())
        tally["hits"] += int(((greedy == label) & active).sum())
        tally["labelled"] += int(active.sum())
        by_teacher = torch.rand(N) < beta
        act = torch.where(by_teacher, executed, student)
        # Behind a shield the world needs each row's scores to pick a safe alternative: the
        # teacher's distribution where the teacher moved, the student's logits elsewhere.
        scores = torch.where(by_teacher[:, None], target, logits).numpy() if args.shield_margin >= 0 else None
        t0 = time.time()
        o = env.step(act.numpy().astype(np.int64), (links & valid).sum(1).numpy().astype(np.int64), scores)
        prof["sim"] += time.time() - t0
        tally["finished"] += env.pop_episodes()
    g["obs"], g["last_x"] = o, c["X"][T].clone()
    return c


def imitation_update(net: Net, opt, buffer: deque, args: Args) -> list[float]:
    """One optimiser step per (iteration, group) chunk, on a random window of it: first every
    group's newest chunk, then chunks drawn at random from the aggregate. Returns each step's
    cross-entropy per active row."""
    T, n_groups = args.rollout, len(buffer[-1])
    losses = []
    picks = [(len(buffer) - 1, g) for g in range(n_groups)]
    picks += [(random.randrange(len(buffer)), random.randrange(n_groups))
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
    return losses


def imitation_loss(net: Net, c: dict, t0: int, w: int):
    """Summed soft cross-entropy to the teacher's distribution over the active rows of ticks
    t0..t0+w of a chunk, and the summed relaxed link cost (p_link over valid links). Messages of
    tick t come from each neighbour's observation at t-1, recomputed in this forward pass (as
    train.py's PPO update), so the window encodes w + 1 ticks."""
    X = c["X"][t0:t0 + w + 1]
    NB, PREV_OK, ACTIVE, TARGET, DELIV = (c[key][t0:t0 + w] for key in ("NB", "PREV_OK", "ACTIVE", "TARGET", "DELIV"))
    k = c["K"]
    T, N = ACTIVE.shape
    enc, prev, link_logits, nbr, mask = encode_window(net, X, k)
    nbk = NB[:, :, :k]
    tix = torch.arange(T)[:, None, None].expand_as(nbk)
    m_nb = prev[tix, nbk.clamp(min=0)].reshape(T * N, k, MSG_DIM)
    # The relaxed gate hears what the channel delivers; the budget only cuts hard links.
    base = ((nbk >= 0) & PREV_OK[:, :, None] & DELIV[:, :, :k]).reshape(T * N, k) & (mask > 0)
    log_p = F.log_softmax(link_logits, dim=-1)[..., 1]
    bias = torch.where(base, log_p.clamp(min=-30.0), torch.zeros_like(log_p))
    logits = net.actor_logits(enc, nbr, m_nb, base.float(), bias)
    act = ACTIVE.reshape(-1)
    ce = -(TARGET.reshape(T * N, -1)[act] * F.log_softmax(logits[act], dim=-1)).sum()
    cost = (log_p.exp() * (base & act[:, None])).sum()
    return ce, cost


# ---------------------------------------------------------------------------------------------
# Logging
# ---------------------------------------------------------------------------------------------
def log_iteration(log: runs.CsvLog, st: dict, window, tally: dict, prof: dict, t_train: float, t_start: float,
                  agents: int, beta: float, losses: list[float], lr: float) -> None:
    """Counts the iteration into the run's state and episode window, writes its CSV row (with
    the rolling SR per agent count) and prints its line."""
    steps = tally["labelled"]
    st["update"] += 1
    st["global_step"] += steps
    st["stage_step"] += steps
    st["episodes"] += len(tally["finished"])
    st["wall"] = time.time() - t_start
    window.extend(tally["finished"])
    wm = runs.window_metrics(window)
    by_a = {}
    for e in window:
        s = by_a.setdefault(e["agents"], [0, 0])
        s[0] += e["arrived"]
        s[1] += e["agents"]
    sr_by = " ".join(f"{a}:{v[0] / v[1]:.2f}" for a, v in sorted(by_a.items()))
    t_all = sum(prof.values()) + t_train
    row = dict(update=st["update"], agent_steps=st["global_step"], wall_s=round(st["wall"], 1), stage=0,
               agents=agents, episodes=st["episodes"], ep_return=wm["ep_return"],
               sr=wm["sr"], cr=wm["cr"], tr=wm["tr"], ncr=wm["ncr"], path_ratio=wm["path_ratio"],
               beta=beta, ce_loss=float(np.mean(losses)), accuracy=tally["hits"] / max(1, tally["labelled"]),
               link_rate=tally["links_on"] / max(1, tally["links_valid"]),
               p_link=tally["p_sum"] / max(1, tally["links_valid"]),
               sps=steps / max(t_all, 1e-9), t_sim=prof["sim"], t_teacher=prof["teacher"],
               t_forward=prof["forward"], t_train=t_train, sr_by_agents=sr_by, lr=lr)
    log.write(row)
    print(f"it {st['update']:5d} | steps {st['global_step']:>10,} | {st['wall'] / 60:6.1f} min | beta {beta:.3f} "
          f"| ce {row['ce_loss']:.3f} acc {row['accuracy']:.2f} links {row['link_rate']:.2f} "
          f"| SR {wm['sr']:.2f} CR {wm['cr']:.2f} TR {wm['tr']:.2f} [{sr_by}] | {row['sps']:,.0f} sps "
          f"(sim {prof['sim']:.1f} teach {prof['teacher']:.1f} fwd {prof['forward']:.1f} train {t_train:.1f} s)",
          flush=True)


# ---------------------------------------------------------------------------------------------
# The imitation loop
# ---------------------------------------------------------------------------------------------
def main(argv=None):
    args, given = parse_args(argv)
    run_dir = runs.run_dir(args.run_name, args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    args, source, ck = load_source(args, given, run_dir)
    if msg := args_error(args):
        sys.exit(f"imitate.py: {msg}")
    torch.set_num_threads(args.threads)
    groups = runs.parse_groups(args.groups)
    net = Net(SIZES[args.size])
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    st, window = start_state(args, run_dir, net, opt, source, ck)
    log = runs.open_log(run_dir, dataclasses.asdict(args), CSV_FIELDS, args.resume)
    envs = [new_group(env) for env in batch_envs(groups, args.seed, st["update"], args.max_ticks, args.channels,
                                                 shield_margin=shield_of(args.shield_margin))]
    agents = max(g.agents for g in groups)
    print(f"run dir {run_dir}; net {args.size} ({param_count(net)} parameters); "
          f"groups {[(g.agents, len(g.scenarios)) for g in groups]}; {sum(g['env'].n_rows for g in envs)} rows per tick")

    def checkpoint() -> Path:
        # stage_agents: the largest crowd, for export.py's model card (train.py's flag of that name)
        return save_run(run_dir, net, opt, st, window, {**dataclasses.asdict(args), "stage_agents": str(agents)},
                        args.size, args.keep_ckpts)

    stopping, restore_signals = runs.stop_on_signals("iteration")
    buffer: deque = deque(maxlen=args.buffer_iters)  # one list of per-group chunks per iteration
    t_start = time.time() - st["wall"]
    last_ckpt, last_ckpt_update = time.time(), st["update"]
    iters, run_steps, t_run = 0, 0, time.time()
    while not stopping and st["global_step"] < args.total_steps and not (args.max_iters and iters >= args.max_iters):
        beta = max(args.beta_min, args.beta0 * args.beta_decay ** st["update"])
        prof = dict(sim=0.0, teacher=0.0, forward=0.0)
        tally = dict(finished=[], hits=0, labelled=0, links_on=0, links_valid=0, p_sum=0.0)
        buffer.append([dagger_rollout(net, g, args, beta, prof, tally) for g in envs])
        t0 = time.time()
        losses = imitation_update(net, opt, buffer, args)
        t_train = time.time() - t0
        iters += 1
        run_steps += tally["labelled"]
        log_iteration(log, st, window, tally, prof, t_train, t_start, agents, beta, losses, opt.param_groups[0]["lr"])
        if iters % 10 == 0:
            print(runs.budget_line(st["global_step"], args.total_steps, iters, args.max_iters, run_steps, iters,
                                   time.time() - t_run, unit="iteration"), flush=True)
        if st["update"] % args.plot_every == 0:
            write_curves(str(log.path), str(run_dir / "train.png"), f"{args.run_name} (DAgger, {args.size})")
        if st["update"] % args.ckpt_every == 0 or time.time() - last_ckpt >= 60 * args.ckpt_minutes:
            print(f"checkpoint {checkpoint()}", flush=True)
            last_ckpt, last_ckpt_update = time.time(), st["update"]

    restore_signals()
    if iters and last_ckpt_update != st["update"]:
        print(f"checkpoint {checkpoint()}")
    log.close()
    print(f"done: {st['update']} iterations, {st['global_step']:,} agent-steps, {st['wall'] / 60:.1f} min")


if __name__ == "__main__":
    main()
