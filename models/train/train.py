"""PPO training of the paper's selective-communication policy on murmur's simulator.

One file, top to bottom (CleanRL style): hyper-parameters, environment (the Rust `murmur_sim`
binding), rollout, GAE, PPO update, logging, checkpoints, curriculum.

    python train.py --run-name small                 # ~/.cache/murmur/train/small/
    python train.py --run-name small --resume        # continue from its latest.pt
    python train.py --smoke --run-dir /tmp/x         # tiny config, a few updates
    python train.py --run-name small8 --init-from ~/.cache/murmur/train/small/latest.pt --start-stage 2
                                                     # a new run forked from another run's checkpoint

Design choices (also in models/<name>/MODEL.md):
  * PPO, not the paper's GA3C: synchronous batched rollouts fit a vectorised simulator and one
    CPU process; PPO's clipped objective is stable with the factored action below, and it is the
    usual choice for multi-agent parameter sharing (MAPPO). GA3C's value is its asynchronous
    GPU queueing, which we have no use for on 2 CPU cores.
  * Factored action per agent and tick: a 27-way move (Categorical) and one Bernoulli link per
    observed neighbour (p_link from the link head); the log-probability is the sum of the move's
    and of every valid neighbour's link log-probability; entropies likewise (the link entropy with
    its own small coefficient).
  * Messages of the PREVIOUS tick, as in the paper and as the swarm serves them (DESIGN §2): at
    tick t agent i receives m_j(t−1) = message_head(encode(obs_j(t−1))) from every linked j. In
    the update the messages are recomputed from the stored observations of t−1 inside the same
    minibatch (minibatches are whole environments over the whole rollout), so the policy gradient
    of agent i reaches j's message generator. At an episode's first tick there is no previous
    message (mask 0), exactly like an invalid MsgReply. Every agent, also one already arrived or
    collided, makes a message every tick (finished agents keep serving).
  * Critic: the encoding plus the aggregation of ALL observed neighbours' previous-tick messages
    through the same aggregator (centralised information, only at training time).
  * Reward: eq. (6) computed in Rust, with the number of links the agent requested that tick as
    n_c. Collisions and arrivals end the agent's episode (terminal); a time-out is a truncation,
    bootstrapped with the agent's value at its last state.
  * Fine-tuning a warm start (imitate.py's student): `--groups` steps several agent counts side
    by side every update instead of the curriculum (a stage of one count forgot the others),
    `--kl-coef` holds the move distribution near the warm start's, decaying over `--kl-steps`
    agent-steps, and `--critic-warmup N` first trains only the critic's layers (the student's
    value head is untrained; its advantages would otherwise wreck the policy at once).
  * Curriculum: 2 → 4 → 8 agents over free / intersection / narrow / sparse (env e runs
    scenarios[e % 4]); a stage ends after its agent-step budget, or earlier when the rolling
    success rate reaches `promote_sr`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import random
import shutil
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
from network import FLAT_LEN, MAX_NEIGHBORS, SIZES, Net, param_count  # noqa: E402
import runs  # noqa: E402
from plot import write_curves  # noqa: E402


# ---------------------------------------------------------------------------------------------
# Hyper-parameters
# ---------------------------------------------------------------------------------------------
@dataclass
class Args:
    run_name: str = "small"
    run_dir: str = ""  # default: ~/.cache/murmur/train/<run_name>
    resume: bool = False  # hyper-parameters come from the checkpoint; flags given now override them
    init_from: str = ""  # start a NEW run from this checkpoint (weights, optimiser, counters)
    start_stage: int = -1  # with a fresh run or --init-from: begin at this curriculum stage (-1 = as is)
    size: str = "small"  # network size: small | paper
    seed: int = 1
    threads: int = 1  # torch intra-op threads (2 is slower than 1 on the contended 2-core box)
    # curriculum: agents per stage, environments per stage, agent-step budget per stage
    scenarios: str = "free,intersection,narrow,sparse"
    stage_agents: str = "2,4,8"
    stage_envs: str = "32,16,8"  # 64 rows (agents) per tick in every stage
    stage_steps: str = "2e6,4e6,0"  # 0 = until total_steps
    promote_sr: float = 0.9  # leave a stage early at this rolling SR ...
    promote_min_frac: float = 0.25  # ... once this fraction of its budget is spent
    total_steps: float = 5e7  # agent-steps over all stages
    max_ticks: int = 500
    # PPO
    rollout: int = 64  # ticks per update (x 64 rows = 4096 agent-steps at most)
    epochs: int = 4
    minibatches: int = 4  # split over environments
    lr: float = 3e-4
    anneal_lr: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.01
    link_ent_coef: float = 0.001
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float = 0.05  # stop the epochs of an update early beyond this KL (0 = never)
    # bookkeeping
    window: int = 200  # episodes in the rolling metrics
    ckpt_every: int = 25  # updates
    ckpt_minutes: float = 8.0  # ... and after the first update that ends this long after the last
    keep_ckpts: int = 3
    plot_every: int = 10
    max_updates: int = 0  # stop after this many updates in total (0 = until total_steps)
    smoke: bool = False
    # mixed crowds and the warm start (a fine-tune of imitate.py's student)
    groups: str = ""  # "AGENTS:scen+scen;...": one BatchEnv per group, all stepped every update (no curriculum)
    kl_coef: float = 0.0  # weight of KL(warm start || policy) on the move, decaying linearly to 0 ...
    kl_steps: float = 2e6  # ... over this many agent-steps from the start of this run
    critic_warmup: int = 0  # updates at the start of this run that train only the critic


SMOKE = dict(
    stage_envs="4,4,4", stage_steps="96,160,0", total_steps=1e9, rollout=16, epochs=2,
    minibatches=2, max_updates=4, ckpt_every=2, plot_every=2, window=20, max_ticks=12,
)


def parse_args(argv=None) -> tuple[Args, dict]:
    """The arguments, and the flags actually given (a resume overrides the checkpoint's with those)."""
    return runs.parse_dataclass_args(Args, argv, SMOKE, __doc__.split("\n")[0])


def resumed_args(saved: dict, given: dict) -> Args:
    """A resumed run's hyper-parameters: the checkpoint's, then the flags given on this command line.

    Without this a resume silently took the defaults for every flag not repeated (for example the
    curriculum's maps); bookkeeping flags (run name and dir, resume, init-from) are never inherited."""
    known = {f.name for f in dataclasses.fields(Args)}
    base = {k: v for k, v in saved.items() if k in known and k not in ("run_name", "run_dir", "resume", "init_from")}
    args = dataclasses.replace(Args(), **{**base, **given})
    for k in sorted(given):
        if k in base and base[k] != given[k]:
            print(f"--resume: {k} = {given[k]!r} (checkpoint had {base[k]!r})")
    return args


def floats(s: str):
    return [float(x) for x in s.split(",")]


def curriculum_error(args: Args) -> str | None:
    """Why the curriculum flags cannot run, or None. Environment e of a stage plays scenario
    e % len(scenarios), so a stage with fewer environments than scenarios would silently never
    draw the last ones (a 16-agent fork with 4 envs once trained without `circle` that way)."""
    per_stage = {"stage_agents": args.stage_agents, "stage_envs": args.stage_envs, "stage_steps": args.stage_steps}
    lengths = {k: len(v.split(",")) for k, v in per_stage.items()}
    if len(set(lengths.values())) != 1:
        return "one value per stage: " + ", ".join(f"--{k.replace('_', '-')} has {n}" for k, n in lengths.items())
    if args.start_stage >= lengths["stage_agents"]:
        return f"--start-stage {args.start_stage}: the curriculum has stages 0..{lengths['stage_agents'] - 1}"
    scenarios = args.scenarios.split(",")
    for stage, n in enumerate(int(x) for x in args.stage_envs.split(",")):
        if stage >= max(args.start_stage, 0) and n < len(scenarios):
            return (f"--stage-envs: stage {stage} has {n} environments, fewer than the {len(scenarios)} scenarios "
                    f"({args.scenarios}); scenario {scenarios[n]!r} would never be played")
    return None


# ---------------------------------------------------------------------------------------------
# Checkpoints (atomic; latest.pt + the last `keep_ckpts` numbered ones)
# ---------------------------------------------------------------------------------------------
def save_checkpoint(run_dir: Path, state: dict, keep: int) -> Path:
    path = run_dir / f"ckpt_{state['state']['update']:07d}.pt"
    tmp = run_dir / ".tmp.pt"
    torch.save(state, tmp)
    os.replace(tmp, path)
    torch.save(state, tmp)
    os.replace(tmp, run_dir / "latest.pt")
    for old in sorted(run_dir.glob("ckpt_*.pt"))[:-keep]:
        old.unlink()
    return path


CSV_FIELDS = [
    "update", "agent_steps", "wall_s", "stage", "agents", "episodes", "ep_return", "sr", "cr", "tr",
    "ncr", "path_ratio", "pg_loss", "v_loss", "entropy", "link_entropy", "link_rate", "approx_kl",
    "clipfrac", "explained_var", "sps", "lr", "ref_kl", "kl_coef",
]


# ---------------------------------------------------------------------------------------------
# Rollout, GAE and the PPO loss, for one group (one BatchEnv) at a time
# ---------------------------------------------------------------------------------------------
def new_group(env, T: int) -> dict:
    """A BatchEnv and what its rollouts carry over: the observation, the features of the tick
    before the next rollout (X[0]) and the previous tick's messages."""
    obs = env.reset()
    X = torch.zeros(T + 1, env.n_rows, FLAT_LEN)
    X[0] = torch.from_numpy(obs["features"])
    return dict(env=env, obs=obs, X=X, prev_msg=torch.zeros(env.n_rows, 32))


def rollout(net: Net, g: dict, T: int) -> dict:
    """T ticks of group g with the stochastic policy (moves and links sampled)."""
    env, obs, N = g["env"], g["obs"], g["env"].n_rows
    X = g["X"]
    R = dict(NB=torch.full((T, N, MAX_NEIGHBORS), -1, dtype=torch.long), PREV_OK=torch.zeros(T, N, dtype=torch.bool),
             ACTIVE=torch.zeros(T, N, dtype=torch.bool), ACT=torch.zeros(T, N, dtype=torch.long),
             LINKS=torch.zeros(T, N, MAX_NEIGHBORS, dtype=torch.bool), LOGP=torch.zeros(T, N), VAL=torch.zeros(T, N),
             REW=torch.zeros(T, N), DONE=torch.zeros(T, N, dtype=torch.bool), TRUNC=torch.zeros(T, N, dtype=torch.bool),
             KMAX=torch.zeros(T, dtype=torch.long))
    finished, links_sent, links_possible = [], 0, 0
    prev_msg = g["prev_msg"]
    for t in range(T):
        flat = torch.from_numpy(obs["features"])
        X[t + 1] = flat
        nb = torch.from_numpy(obs["nbr_rows"])
        R["NB"][t] = nb
        R["PREV_OK"][t] = torch.from_numpy(obs["tick"] > 0)
        active = torch.from_numpy(obs["status"] == 0)
        R["ACTIVE"][t] = active
        k = max(1, int(obs["nbr_count"].max()))
        R["KMAX"][t] = k
        with torch.no_grad():
            enc, msg, link_logits, nbr, mask = net.encode(flat, k, skip_empty=True)
            lp = F.log_softmax(link_logits, dim=-1)  # [N, k, 2]
            valid = (mask > 0) & active[:, None]
            links = (torch.rand(N, k) < lp[..., 1].exp()) & valid
            nbk = nb[:, :k]
            base = (nbk >= 0) & R["PREV_OK"][t][:, None]
            m_nb = prev_msg[nbk.clamp(min=0)]
            logits = net.actor_logits(enc, nbr, m_nb, (links & base).float())
            dist = torch.distributions.Categorical(logits=logits)
            a = dist.sample()
            link_lp = torch.where(links, lp[..., 1], lp[..., 0]) * valid
            R["LOGP"][t] = dist.log_prob(a) + link_lp.sum(1)
            R["VAL"][t] = net.value(enc, nbr, m_nb, base.float())
        prev_msg = msg
        R["ACT"][t] = a
        R["LINKS"][t, :, :k] = links
        n_links = links.sum(1)
        links_sent += int(n_links.sum())
        links_possible += int(valid.sum())
        obs = env.step(a.numpy().astype(np.int64), n_links.numpy().astype(np.int64))
        R["REW"][t] = torch.from_numpy(obs["reward"])
        R["DONE"][t] = torch.from_numpy(obs["done"])
        R["TRUNC"][t] = torch.from_numpy(obs["done"] & (obs["outcome"] == 3))
        finished += env.pop_episodes()
    # bootstrap value of the observation after the last tick
    flat = torch.from_numpy(obs["features"])
    nb = torch.from_numpy(obs["nbr_rows"])
    k = max(1, int(obs["nbr_count"].max()))
    with torch.no_grad():
        enc, _, _, nbr, _ = net.encode(flat, k, skip_empty=True)
        base = (nb[:, :k] >= 0) & torch.from_numpy(obs["tick"] > 0)[:, None]
        R["next_value"] = net.value(enc, nbr, prev_msg[nb[:, :k].clamp(min=0)], base.float())
    g["obs"], g["prev_msg"] = obs, prev_msg
    R.update(X=X, n_envs=env.n_envs, agents=env.agents, finished=finished, links_sent=links_sent,
             links_possible=links_possible)
    return R


def gae(R: dict, gamma: float, lam: float):
    """Advantages and returns per row; inactive ticks carry no signal, a time-out bootstraps
    with the row's own value."""
    T, N = R["REW"].shape
    adv = torch.zeros(T, N)
    last = torch.zeros(N)
    for t in reversed(range(T)):
        nv = R["next_value"] if t == T - 1 else R["VAL"][t + 1]
        nv = torch.where(R["TRUNC"][t], R["VAL"][t], nv)
        cont = (~R["DONE"][t]).float()
        boot = torch.where(R["TRUNC"][t], torch.ones(N), cont)
        delta = R["REW"][t] + gamma * nv * boot - R["VAL"][t]
        last = delta + gamma * lam * cont * last
        last = last * R["ACTIVE"][t]
        adv[t] = last
    return adv, adv + R["VAL"]


def ppo_loss(net: Net, R: dict, envs: torch.Tensor, args: Args, ref_net, kl_coef: float, warmup: bool) -> dict:
    """The PPO loss on the rows of environments `envs` of one group over the whole rollout
    (messages of tick t-1 recomputed inside, so gradients reach the senders' message head),
    plus `kl_coef` * KL(warm start || policy) on the move; with `warmup` only the critic learns."""
    X, T = R["X"], R["REW"].shape[0]
    N, A = R["REW"].shape[1], R["agents"]
    rows = torch.arange(N).reshape(R["n_envs"], A)[envs].reshape(-1)
    n = rows.numel()
    lut = torch.full((N,), -1, dtype=torch.long)
    lut[rows] = torch.arange(n)
    k = int(R["KMAX"].max())
    enc, msg, link_logits, nbr, mask = net.encode(X[:, rows].reshape(-1, FLAT_LEN), k, skip_empty=True)
    E = enc.shape[1]
    enc = enc.reshape(T + 1, n, E)[1:].reshape(T * n, E)
    prev = msg.reshape(T + 1, n, 32)[:-1]  # messages of tick t-1 for ticks 0..T-1
    link_logits = link_logits.reshape(T + 1, n, k, 2)[1:].reshape(T * n, k, 2)
    nbr = nbr.reshape(T + 1, n, k, 7)[1:].reshape(T * n, k, 7)
    mask = mask.reshape(T + 1, n, k)[1:].reshape(T * n, k)
    nbk = R["NB"][:, rows, :k]  # [T, n, k] rows of the group
    local = torch.where(nbk >= 0, lut[nbk.clamp(min=0)], torch.zeros_like(nbk))
    tix = torch.arange(T)[:, None, None].expand_as(local)
    m_nb = prev[tix, local].reshape(T * n, k, 32)
    base = ((nbk >= 0) & R["PREV_OK"][:, rows, None]).reshape(T * n, k)
    links = R["LINKS"][:, rows, :k].reshape(T * n, k)
    act = R["ACTIVE"][:, rows].reshape(-1)
    logits = net.actor_logits(enc, nbr, m_nb, (links & base).float())
    if warmup:
        # Only the critic's own layers learn: the encoder and the aggregator are the policy's too.
        e_comm = net.aggregate(nbr, m_nb, base.float()).detach()
        values = net.critic(torch.cat([enc.detach(), e_comm], dim=1)).squeeze(1)
    else:
        values = net.value(enc, nbr, m_nb, base.float())
    dist = torch.distributions.Categorical(logits=logits)
    lp = F.log_softmax(link_logits, dim=-1)
    valid = (mask > 0) & act[:, None]
    link_lp = (torch.where(links, lp[..., 1], lp[..., 0]) * valid).sum(1)
    newlogp = dist.log_prob(R["ACT"][:, rows].reshape(-1)) + link_lp
    link_ent = (-(lp.exp() * lp).sum(-1) * valid).sum(1)
    oldlogp = R["LOGP"][:, rows].reshape(-1)
    b_adv = R["adv"][:, rows].reshape(-1)
    b_ret = R["ret"][:, rows].reshape(-1)
    n_act = act.sum().clamp(min=1)
    am = act.float()
    mean = (b_adv * am).sum() / n_act
    std = (((b_adv - mean) ** 2 * am).sum() / n_act).sqrt()
    nadv = (b_adv - mean) / (std + 1e-8)
    logratio = newlogp - oldlogp
    ratio = logratio.exp()
    pg = torch.max(-nadv * ratio, -nadv * ratio.clamp(1 - args.clip, 1 + args.clip))
    pg_loss = (pg * am).sum() / n_act
    v_loss = 0.5 * (((values - b_ret) ** 2) * am).sum() / n_act
    ent = (dist.entropy() * am).sum() / n_act
    lent = (link_ent * am).sum() / n_act
    ref_kl = torch.zeros(())
    if ref_net is not None and kl_coef > 0:
        with torch.no_grad():
            r_enc, _, _, r_nbr, _ = ref_net.encode(X[1:, rows].reshape(-1, FLAT_LEN), k, skip_empty=True)
            r_logits = ref_net.actor_logits(r_enc, r_nbr, m_nb.detach(), (links & base).float())
        ref_lp = F.log_softmax(r_logits, dim=-1)
        ref_kl = (((ref_lp.exp() * (ref_lp - F.log_softmax(logits, dim=-1))).sum(-1)) * am).sum() / n_act
    policy = 0.0 if warmup else 1.0
    loss = (policy * (pg_loss - args.ent_coef * ent - args.link_ent_coef * lent + kl_coef * ref_kl)
            + args.vf_coef * v_loss)
    with torch.no_grad():
        kl = ((((ratio - 1) - logratio) * am).sum() / n_act).item()
        cf = ((((ratio - 1).abs() > args.clip).float() * am).sum() / n_act).item()
    return dict(loss=loss, pg=pg_loss.item(), v=v_loss.item(), ent=ent.item(), lent=lent.item(), kl=kl, cf=cf,
                ref_kl=ref_kl.item())


def main(argv=None):
    args, given = parse_args(argv)
    run_dir = runs.run_dir(args.run_name, args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if args.resume and args.init_from:
        sys.exit("--resume and --init-from exclude each other: --resume continues this run, --init-from starts a new one")
    source = run_dir / "latest.pt" if args.resume else Path(args.init_from).expanduser() if args.init_from else None
    if args.init_from and not source.is_file():
        sys.exit(f"--init-from: no checkpoint at {source}")
    ck = torch.load(source, weights_only=False) if source is not None and source.exists() else None
    if ck is not None:
        if args.resume:
            args = resumed_args(ck["args"], given)
        if ck["args"]["size"] != args.size:
            sys.exit(f"--resume/--init-from: checkpoint {source} has size {ck['args']['size']}, not {args.size}")
    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set (main() called twice in one process, e.g. by tests)
        pass

    fixed_groups = runs.parse_groups(args.groups) if args.groups else []
    stage_agents = [int(x) for x in args.stage_agents.split(",")]
    stage_envs = [int(x) for x in args.stage_envs.split(",")]
    stage_budget = floats(args.stage_steps)
    scenarios = args.scenarios.split(",")
    if err := curriculum_error(args):
        sys.exit(f"train.py: {err}")

    # ---- network, optimiser, state (fresh or resumed) ----------------------------------------
    net = Net(SIZES[args.size])
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    st = dict(update=0, global_step=0, stage=0, stage_step=0, wall=0.0, episodes=0)
    window = deque(maxlen=args.window)
    if ck is not None:
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        for group in opt.param_groups:  # the learning rate of this run, not the parent's
            group["lr"] = args.lr
        st = ck["state"]
        window.extend(ck["window"])
        if args.resume:
            torch.set_rng_state(ck["torch_rng"])
            np.random.set_state(ck["np_rng"])
            random.setstate(ck["py_rng"])
        else:  # a fork draws its own samples, not a replay of its parent's
            fork_seed = args.seed * 1_000_003 + st["update"]
            random.seed(fork_seed)
            np.random.seed(fork_seed % 2**32)
            torch.manual_seed(fork_seed)
        print(f"{'resumed' if args.resume else 'initialised from'} {source} at update {st['update']}, "
              f"{st['global_step']} agent-steps, stage {st['stage']}")
        if args.init_from:
            # A copy in this run's directory: the parent run rotates its numbered checkpoints
            # away, and the lineage (plot.py --lineage, model cards) must still find it.
            parent = run_dir / "parent.pt"
            if source.resolve() != parent.resolve():
                shutil.copyfile(source, parent)
            st["parent"] = str(parent)
    else:
        if args.resume:
            print(f"--resume: no {run_dir / 'latest.pt'} yet, starting fresh")
        random.seed(args.seed)
        np.random.seed(args.seed)
        torch.manual_seed(args.seed)
    if not args.resume:
        if (run_dir / "train.csv").exists():  # a new run replaces the old curve (train.log is appended)
            (run_dir / "train.csv").unlink()
        if args.start_stage >= 0:
            st.update(stage=args.start_stage, stage_step=0)
            window.clear()
    (run_dir / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))
    csv_path = run_dir / "train.csv"
    new_csv = not csv_path.exists()
    csv_file = open(csv_path, "a", newline="")
    writer = csv.DictWriter(csv_file, fieldnames=CSV_FIELDS)
    if new_csv:
        writer.writeheader()
    print(f"run dir {run_dir}; net {args.size} {SIZES[args.size]} ({param_count(net)} parameters); threads {args.threads}")

    def make_env(stage: int):
        seed = (args.seed * 1_000_003 + st["update"] * 10_007 + stage * 7) % (2**62)
        return murmur_sim.BatchEnv(scenarios, n_envs=stage_envs[stage], agents=stage_agents[stage], seed=seed,
                                   max_ticks=args.max_ticks)

    def checkpoint():
        state = dict(net=net.state_dict(), opt=opt.state_dict(), state=dict(st), window=list(window),
                     args=dataclasses.asdict(args), size=SIZES[args.size].to_dict(),
                     torch_rng=torch.get_rng_state(), np_rng=np.random.get_state(), py_rng=random.getstate())
        return save_checkpoint(run_dir, state, args.keep_ckpts)

    T = args.rollout
    t_start = time.time() - st["wall"]
    last_ckpt, last_ckpt_update = time.time(), st["update"]
    updates_this_run = 0
    groups: list[dict] = []  # one per BatchEnv: the curriculum's stage, or every --groups entry
    # During the critic warm-up only the critic's layers step (a fresh optimiser: the shared
    # one's moments would move the policy even with zero gradients).
    critic_opt = torch.optim.Adam(net.critic.parameters(), lr=args.lr, eps=1e-5)
    # The warm start the KL term holds the policy near (a frozen copy of the weights it began from).
    ref_net = None
    if args.kl_coef > 0:
        ref_net = Net(SIZES[args.size])
        ref_net.load_state_dict(net.state_dict())
        ref_net.requires_grad_(False)

    # SIGTERM / Ctrl-C: finish the update in flight, write the checkpoint, exit 0 (a second
    # signal aborts at once). A stopped session loses nothing of a background run.
    stopping, restore_signals = runs.stop_on_signals("update")
    while True:
        # ---- curriculum (or the fixed groups) ------------------------------------------------
        if stopping:
            break
        if args.max_updates and st["update"] >= args.max_updates:
            break
        if st["global_step"] >= args.total_steps:
            break
        s = st["stage"]
        if fixed_groups and not groups:
            base = (args.seed * 1_000_003 + st["update"] * 10_007) % (2**40)
            groups = [new_group(murmur_sim.BatchEnv(scen, n_envs=len(scen), agents=a, seed=10_000_000 + base + 100_000 * k,
                                                    max_ticks=args.max_ticks), T)
                      for k, (a, scen) in enumerate(fixed_groups)]
            print(f"groups: {[(g['env'].agents, g['env'].n_envs) for g in groups]}")
        elif not fixed_groups and (not groups or groups[0]["env"].agents != stage_agents[s]):
            groups = [new_group(make_env(s), T)]
            env = groups[0]["env"]
            print(f"stage {s}: {env.agents} agents x {env.n_envs} envs ({env.n_rows} rows), "
                  f"scenarios {env.env_scenarios[:len(scenarios)]}")
        if args.anneal_lr:
            opt.param_groups[0]["lr"] = args.lr * max(0.05, 1.0 - st["global_step"] / args.total_steps)
        kl_coef = args.kl_coef * max(0.0, 1.0 - (st["global_step"] - st.setdefault("kl_from", st["global_step"]))
                                     / max(1.0, args.kl_steps))

        # ---- rollout and GAE, group by group -------------------------------------------------
        t_roll = time.time()
        rolls = [rollout(net, g, T) for g in groups]
        for r in rolls:
            r["adv"], r["ret"] = gae(r, args.gamma, args.gae_lambda)
        t_roll = time.time() - t_roll
        finished = [e for r in rolls for e in r["finished"]]
        links_sent = sum(r["links_sent"] for r in rolls)
        links_possible = sum(r["links_possible"] for r in rolls)

        # ---- PPO update (minibatches = whole environments of one group over the whole rollout)
        t_upd = time.time()
        stats = dict(pg=[], v=[], ent=[], lent=[], kl=[], cf=[], ref_kl=[])
        warmup = st["update"] - st.setdefault("ppo_from", st["update"]) < args.critic_warmup
        stop = False
        for epoch in range(args.epochs):
            batches = []
            for gi, r in enumerate(rolls):
                n_envs = r["n_envs"]
                mb_envs = max(1, n_envs // args.minibatches)
                perm = torch.randperm(n_envs)
                batches += [(gi, perm[i:i + mb_envs]) for i in range(0, n_envs, mb_envs)]
            random.shuffle(batches)
            for gi, envs in batches:
                out = ppo_loss(net, rolls[gi], envs, args, ref_net, kl_coef, warmup)
                step_opt = critic_opt if warmup else opt
                step_opt.zero_grad()
                out["loss"].backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
                step_opt.step()
                for key in stats:
                    stats[key].append(out[key])
                if args.target_kl and out["kl"] > args.target_kl and not warmup:
                    stop = True
                    break
            if stop:
                break
        t_upd = time.time() - t_upd
        for g, r in zip(groups, rolls):
            g["X"][0] = r["X"][T]  # the last observation becomes the "previous tick" of the next rollout
        A = max(g["env"].agents for g in groups)
        ACTIVE = torch.cat([r["ACTIVE"].reshape(-1) for r in rolls])
        RET = torch.cat([r["ret"].reshape(-1) for r in rolls])
        VAL = torch.cat([r["VAL"].reshape(-1) for r in rolls])

        # ---- bookkeeping, logging ------------------------------------------------------------
        steps = int(ACTIVE.sum())
        st["update"] += 1
        st["global_step"] += steps
        st["stage_step"] += steps
        st["episodes"] += len(finished)
        st["wall"] = time.time() - t_start
        updates_this_run += 1
        window.extend(finished)
        wm = runs.window_metrics(window)
        sr, cr, tr, ncr = wm["sr"], wm["cr"], wm["tr"], wm["ncr"]
        ret = wm["ep_return"]
        y, yhat = RET[ACTIVE], VAL[ACTIVE]
        ev = float(1 - (y - yhat).var() / y.var()) if y.numel() > 1 and y.var() > 0 else float("nan")
        sps = steps / (t_roll + t_upd)
        row = dict(update=st["update"], agent_steps=st["global_step"], wall_s=round(st["wall"], 1), stage=s, agents=A,
                   episodes=st["episodes"], ep_return=ret, sr=sr, cr=cr, tr=tr, ncr=ncr,
                   path_ratio=wm["path_ratio"],
                   pg_loss=np.mean(stats["pg"]), v_loss=np.mean(stats["v"]), entropy=np.mean(stats["ent"]),
                   link_entropy=np.mean(stats["lent"]), link_rate=links_sent / max(1, links_possible),
                   approx_kl=np.mean(stats["kl"]), clipfrac=np.mean(stats["cf"]), explained_var=ev, sps=sps,
                   lr=opt.param_groups[0]["lr"], ref_kl=np.mean(stats["ref_kl"]), kl_coef=kl_coef)
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        csv_file.flush()
        print(f"upd {st['update']:5d} | steps {st['global_step']:>10,} | {st['wall'] / 60:7.1f} min | stage {s} ({A} ag) "
              f"| ret {ret:+.3f} SR {sr:.2f} CR {cr:.2f} TR {tr:.2f} NCR {ncr:.2f} | pg {row['pg_loss']:+.4f} "
              f"v {row['v_loss']:.4f} ent {row['entropy']:.2f} kl {row['approx_kl']:.4f} | {sps:,.0f} sps "
              f"(roll {t_roll:.1f}s upd {t_upd:.1f}s)", flush=True)

        # ---- curriculum: advance the stage --------------------------------------------------
        budget = stage_budget[s]
        last_stage = bool(fixed_groups) or s == len(stage_agents) - 1
        full = len(window) >= min(args.window, 50)
        if not last_stage and ((budget and st["stage_step"] >= budget) or
                               (full and sr >= args.promote_sr and st["stage_step"] >= args.promote_min_frac * budget)):
            st["stage"] += 1
            st["stage_step"] = 0
            window.clear()
            print(f"curriculum: stage {s} -> {st['stage']} after {st['global_step']:,} agent-steps (SR {sr:.2f})")

        if st["update"] % args.plot_every == 0:
            write_curves(str(csv_path), str(run_dir / "train.png"), f"{args.run_name} ({args.size})")
        if st["update"] % args.ckpt_every == 0 or time.time() - last_ckpt >= 60 * args.ckpt_minutes:
            path = checkpoint()
            last_ckpt, last_ckpt_update = time.time(), st["update"]
            print(f"checkpoint {path}", flush=True)

    restore_signals()
    if updates_this_run:
        write_curves(str(csv_path), str(run_dir / "train.png"), f"{args.run_name} ({args.size})")
        if last_ckpt_update != st["update"]:
            print(f"checkpoint {checkpoint()}")
    csv_file.close()
    print(f"done: {st['update']} updates, {st['global_step']:,} agent-steps, {st['wall'] / 60:.1f} min; run dir {run_dir}")


if __name__ == "__main__":
    main()
