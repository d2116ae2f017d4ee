"""Where one PPO iteration of train.py spends its time, by part (issue 12, deliverable 5).

Runs `--iterations` iterations of train.py's own loop (its `rollout`, `gae` and `ppo_update`,
with their optional timers) on the environments train.py's flags describe, from a checkpoint's
weights (`--init-from`, so that episodes last as long as they do in training), and prints a
Markdown table: seconds per part and the agent-steps per second the iteration would reach if
that part were all it did. Nothing is written and no optimiser state is kept.

    ~/.cache/murmur/venv/bin/python models/train/throughput.py --init-from models/selcomm_small/checkpoint.pt \
        --groups "16:crossing+circle+sparse+free" --iterations 2

Parts: `sim` = `BatchEnv.step` (physics, sensing, features, reward: Rust); `policy` = the
rest of the rollout (the encoder and actor forward passes, sampling, Python bookkeeping);
`gae`; `forward` = the PPO loss (the window's encoder pass, actor, critic, the KL reference);
`backward`; `step` = gradient clipping and Adam.
"""
from __future__ import annotations

import sys
import time

import torch

import train
from network import SIZES, Net


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    iterations = 2
    if "--iterations" in argv:
        i = argv.index("--iterations")
        try:
            iterations = int(argv[i + 1])
        except (IndexError, ValueError):
            sys.exit("throughput.py: --iterations needs a whole number of iterations >= 1")
        if iterations < 1:
            sys.exit(f"throughput.py: --iterations = {iterations}: must be >= 1")
        del argv[i:i + 2]
    args, given = train.parse_args(argv + ["--run-name", "profile"])
    if not args.init_from:
        sys.exit("throughput.py: --init-from CHECKPOINT is required (a fresh network's episodes end at once)")
    ck = torch.load(args.init_from, weights_only=False)
    train.set_threads(args.threads)
    train.seed_all(args.seed)
    cur = train.Curriculum.of(args)
    if err := train.args_error(args):
        sys.exit(f"throughput.py: {err}")
    net = Net(SIZES[args.size])
    net.load_state_dict(ck["net"])
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    critic_opt = torch.optim.Adam(net.critic.parameters(), lr=args.lr, eps=1e-5)
    ref_net = train.reference_net(args, net)
    st = dict(update=ck["state"]["update"], global_step=0, stage=max(0, args.start_stage), stage_step=0)
    groups = train.env_groups(args, cur, st, [])
    rows = []
    for it in range(iterations):
        prof: dict[str, float] = {}
        t0 = time.perf_counter()
        rolls = [train.rollout(net, g, args.rollout, prof, ref_net) for g in groups]
        t1 = time.perf_counter()
        for r in rolls:
            r["adv"], r["ret"] = train.gae(r, args.gamma, args.gae_lambda)
        t2 = time.perf_counter()
        train.ppo_update(net, opt, critic_opt, rolls, args, args.kl_coef, warmup=False, prof=prof)
        t3 = time.perf_counter()
        steps = int(sum(r["ACTIVE"].sum() for r in rolls))
        rows.append(dict(steps=steps, sim=prof["sim"], policy=(t1 - t0) - prof["sim"], gae=t2 - t1,
                         forward=prof["forward"], backward=prof["backward"], step=prof["step"],
                         other=(t3 - t2) - prof["forward"] - prof["backward"] - prof["step"], total=t3 - t0))
        print(f"iteration {it + 1}: {steps} agent-steps in {t3 - t0:.1f} s", file=sys.stderr, flush=True)
    parts = ["sim", "policy", "gae", "forward", "backward", "step", "other", "total"]
    steps = sum(r["steps"] for r in rows)
    agents = ", ".join(f"{g['env'].agents} x {g['env'].n_envs}" for g in groups)
    print(f"groups (agents x envs): {agents}; rollout {args.rollout} ticks, {args.epochs} epochs x "
          f"{args.minibatches} minibatches, size {args.size}, {args.threads} thread(s); "
          f"{iterations} iteration(s), {steps} agent-steps\n")
    print("| part | s per iteration | share | agent-steps/s of this part alone |")
    print("|---|---:|---:|---:|")
    total = sum(r["total"] for r in rows)
    for p in parts:
        s = sum(r[p] for r in rows)
        print(f"| {p} | {s / iterations:.2f} | {s / total:.0%} | {steps / max(s, 1e-9):,.0f} |")


if __name__ == "__main__":
    main()
