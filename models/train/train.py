"""PPO training of the paper's selective-communication policy on murmur's simulator.

One file, top to bottom (CleanRL style): hyper-parameters, where a run starts (fresh, resumed,
forked), checkpoints, environments (the Rust `murmur_sim` binding) and the curriculum, rollout,
GAE, the PPO loss and update, logging, and the loop that calls them.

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
  * Messages of the PREVIOUS tick, as in the paper and as the swarm serves them (architecture §2): at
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

import dataclasses
import math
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
from network import FLAT_LEN, MAX_NEIGHBORS, MSG_DIM, NUM_ACTIONS, OBS_LEN, SIZES, Net, param_count  # noqa: E402
import export  # noqa: E402
import runs  # noqa: E402
from plot import write_curves, write_group_curves  # noqa: E402
from runs import flag  # noqa: E402


# ---------------------------------------------------------------------------------------------
# Hyper-parameters (every field is a --flag; `python train.py --help` lists them)
# ---------------------------------------------------------------------------------------------
@dataclass
class Args:
    run_name: str = flag("small", "name of the run: its directory is ~/.cache/murmur/train/<run-name>")
    run_dir: str = flag("", "run directory instead of ~/.cache/murmur/train/<run-name>")
    resume: bool = flag(False, "continue this run from its latest.pt; hyper-parameters come from the checkpoint, "
                               "flags given now override them")
    init_from: str = flag("", "start a NEW run from this checkpoint (weights, optimiser, counters)")
    start_stage: int = flag(-1, "with a fresh run or --init-from: begin at this curriculum stage (-1 = as is)")
    size: str = flag("small", f"network size: {' | '.join(SIZES)} (network.SIZES)")
    seed: int = flag(1, "seed of the random generators and of the environments")
    threads: int = flag(1, "torch intra-op threads (2 is slower than 1 on the contended 2-core box)")
    # curriculum: agents per stage, environments per stage, agent-step budget per stage
    scenarios: str = flag("free,intersection,narrow,sparse",
                          "curriculum scenarios: environment e of a stage plays scenarios[e % count]")
    stage_agents: str = flag("2,4,8", "agents per environment, one value per curriculum stage")
    stage_envs: str = flag("32,16,8", "environments per stage (64 rows, i.e. agents, per tick in every stage)")
    stage_steps: str = flag("2e6,4e6,0", "agent-step budget per stage (0 = until --total-steps)")
    promote_sr: float = flag(0.9, "leave a stage early at this rolling SR ...")
    promote_min_frac: float = flag(0.25, "... once this fraction of its budget is spent")
    total_steps: float = flag(5e7, "agent-steps over all stages")
    max_ticks: int = flag(500, "ticks after which an episode times out")
    proximity_scale: float = flag(1.0, "weight of eq. (6)'s proximity term (1.0 = the paper; murmur's narrow maps make "
                                       "a success worth less than a collision at 1.0: models/train/README.md)")
    action_scale: float = flag(1.0, "weight of eq. (6)'s turning cost r_a (1.0 = the paper; the imitated policy zig-zags "
                                    "in crowds: murmur_world::reward::RewardWeights)")
    collision_scale: float = flag(1.0, "weight of eq. (6)'s collision penalty r_coll (1.0 = the paper's -0.5; PPO trades "
                                       "collisions for earlier arrivals: murmur_world::reward::RewardWeights)")
    detour_scale: float = flag(0.0, "weight of murmur's detour cost, not in eq. (6): -w * r_p * (moved - progress) / d0 "
                                    "per tick, i.e. -w * 0.25 * (path ratio - 1) over an episode; eq. (6) prices only "
                                    "time, and the wide way round a crowd is the faster one (RewardWeights)")
    comm_scale: float = flag(1.0, "weight of eq. (6)'s cost per requested message r_c (1.0 = the paper's -0.0005; at "
                                  "that price four requests cost what a full-speed tick earns, and every fork that "
                                  "reopened the links closed them before a message changed a move: RewardWeights)")
    subgoals: bool = flag(False, "show every robot a subgoal along a grid route round the obstacles when its goal is "
                                 "out of straight sight (murmur_world::route; `murmur eval --subgoals`); eq. (6)'s "
                                 "progress is then measured along the route")
    shield_margin: float = flag(-1.0, "train behind the deployed collision shield (murmur_agent::shield) with this "
                                      "margin, metres: every sampled move passes it before the world applies it, so "
                                      "the policy learns on the dynamics it is deployed with; -1 = no shield")
    shield_penalty: float = flag(0.0, "with --shield-margin: reward subtracted from a move the shield replaced (not in "
                                      "eq. (6)), so that the policy learns to need the shield less instead of leaning on "
                                      "it (a policy trained behind the shield without it collides more without it)")
    channels: str = flag("", "radio channels drawn per environment, comma separated: presets (ideal, wifi-open, "
                             "wifi-indoor, lossy), drop:P, disk:METRES or TOML files; environment e of a batch gets "
                             "channels[e % len]; empty = ideal")
    # PPO
    rollout: int = flag(64, "ticks per update (x 64 rows = 4096 agent-steps at most)")
    epochs: int = flag(4, "passes over the rollout per update")
    minibatches: int = flag(4, "minibatches per pass, split over environments")
    lr: float = flag(3e-4, "Adam learning rate")
    anneal_lr: bool = flag(False, "decay the learning rate linearly with agent-steps, to 5 % of --lr at --total-steps")
    gamma: float = flag(0.99, "discount per tick")
    gae_lambda: float = flag(0.95, "lambda of the generalised advantage estimate")
    clip: float = flag(0.2, "PPO's clip of the probability ratio")
    ent_coef: float = flag(0.01, "weight of the move's entropy bonus")
    link_ent_coef: float = flag(0.001, "weight of the links' entropy bonus")
    link_influence: float = flag(0.0, "weight of the link head's influence loss, beside PPO's: per active row one "
                                      "deliverable neighbour slot is labelled 'ask' when hearing its recorded message "
                                      "moves the move distribution by more than --influence-tv (total variation), "
                                      "else 'do not ask', and p_link is fitted to the label by cross-entropy "
                                      "(ATOC's link classifier, with the change of the move in place of its Q "
                                      "difference); 0 = links learn from the reward alone, as in the paper")
    influence_tv: float = flag(0.05, "with --link-influence: the total variation a message must move the move "
                                     "distribution by to be worth a request")
    influence_slots: int = flag(1, "with --link-influence: neighbour slots labelled per row and minibatch (drawn "
                                   "among the deliverable ones; each costs one more actor pass on those rows)")
    vf_coef: float = flag(0.5, "weight of the value loss")
    max_grad_norm: float = flag(0.5, "clip of the gradient norm")
    target_kl: float = flag(0.05, "stop the epochs of an update early beyond this KL (0 = never)")
    # bookkeeping
    window: int = flag(200, "episodes in the rolling metrics (the log's SR, CR, ... and the promotion's SR)")
    ckpt_every: int = flag(25, "checkpoint every this many updates ...")
    ckpt_minutes: float = flag(8.0, "... and after the first update that ends this long after the last")
    keep_ckpts: int = flag(3, "numbered checkpoints kept beside latest.pt")
    plot_every: int = flag(10, "redraw train.png every this many updates")
    max_updates: int = flag(0, "stop after this many updates in total (0 = until --total-steps)")
    smoke: bool = flag(False, "tiny configuration for tests (SMOKE in train.py): a few updates of a few ticks")
    # mixed crowds and the warm start (a fine-tune of imitate.py's student)
    groups: str = flag("", '"AGENTS[@RADIUS][/SENSING]:scen+scen;...": one BatchEnv per group, all stepped every '
                           "update (no curriculum); @RADIUS sets its robots' radius in metres, /OPTION,... their "
                           "sensing (full, lidar, ...; the teacher always senses full) and subgoals / nosubgoals "
                           "(default: --subgoals); groups.csv / groups.png "
                           "show each group's rolling SR")
    kl_coef: float = flag(0.0, "weight of KL(warm start || policy) on the move, decaying linearly to 0 ...")
    kl_steps: float = flag(2e6, "... over this many agent-steps from the start of this run")
    critic_warmup: int = flag(0, "updates at the start of this run that train only the critic")
    link_prior: float = flag(0.0, "with --init-from: reopen the links, i.e. reset the link head's last layer so that "
                                  "every valid slot is linked with this probability (0 = keep the parent's links)")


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


def args_error(args: Args) -> str | None:
    """Why the flags cannot run, or None, naming the flag and its value: the curriculum's
    (environment e of a stage plays scenario e % len(scenarios), so a stage with fewer
    environments than scenarios would silently never draw the last ones; a 16-agent fork with 4
    envs once trained without `circle` that way), --link-prior's and the reward weights'."""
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
    if not 0.0 <= args.link_prior < 1.0:
        return f"--link-prior = {args.link_prior}: must be in [0, 1) (0 = keep the parent's link head)"
    if args.link_prior > 0 and not args.init_from:
        return f"--link-prior = {args.link_prior}: only with --init-from (it resets a warm start's link head)"
    if args.link_influence < 0:
        return f"--link-influence = {args.link_influence}: must be >= 0 (0 = off)"
    if args.influence_slots < 1:
        return f"--influence-slots = {args.influence_slots}: must be at least 1"
    if not 0.0 <= args.influence_tv < 1.0:
        return f"--influence-tv = {args.influence_tv}: must be in [0, 1) (a total variation)"
    for flag_name, v in (("--proximity-scale", args.proximity_scale), ("--action-scale", args.action_scale),
                         ("--collision-scale", args.collision_scale), ("--comm-scale", args.comm_scale)):
        if not (math.isfinite(v) and v >= 0):
            return f"{flag_name} = {v}: must be a finite number >= 0 (1.0 = eq. (6))"
    if not (math.isfinite(args.detour_scale) and args.detour_scale >= 0):
        return f"--detour-scale = {args.detour_scale}: must be a finite number >= 0 (0 = eq. (6))"
    if args.shield_margin >= 0 and (msg := export.shield_error(args.shield_margin, "--shield-margin")):
        return msg
    if not (math.isfinite(args.shield_penalty) and args.shield_penalty >= 0):
        return f"--shield-penalty = {args.shield_penalty}: must be a finite number >= 0"
    if args.shield_penalty > 0 and args.shield_margin < 0:
        return f"--shield-penalty = {args.shield_penalty}: only with --shield-margin (no shield replaces a move)"
    return None


# ---------------------------------------------------------------------------------------------
# Where a run starts: fresh, resumed, or forked from another run's checkpoint
# ---------------------------------------------------------------------------------------------
def load_source(args: Args, given: dict, run_dir: Path) -> tuple[Args, Path | None, dict | None]:
    """The checkpoint the run starts from (its own latest.pt with --resume, else --init-from's;
    None for a fresh run), with the arguments it then runs with: a resume's are the checkpoint's
    with the flags given now on top."""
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
    return args, source, ck


def set_threads(n: int) -> None:
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set (main() called twice in one process, e.g. by tests)
        pass


def seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def start_state(args: Args, run_dir: Path, net: Net, opt, source: Path | None, ck: dict | None):
    """The run's counters and episode window, with `net` and `opt` loaded from the checkpoint if
    there is one. A resume replays the checkpoint's random generators; a fork draws its own
    samples, not a replay of its parent's; a fresh run seeds from --seed."""
    st = dict(update=0, global_step=0, stage=0, stage_step=0, wall=0.0, episodes=0)
    window = deque(maxlen=args.window)
    if ck is None:
        if args.resume:
            print(f"--resume: no {run_dir / 'latest.pt'} yet, starting fresh")
        seed_all(args.seed)
    else:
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
        else:
            seed_all(args.seed * 1_000_003 + st["update"])
        print(f"{'resumed' if args.resume else 'initialised from'} {source} at update {st['update']}, "
              f"{st['global_step']} agent-steps, stage {st['stage']}")
        if args.init_from:
            record_parent(st, run_dir, source, ck)
            # The KL decay and the critic warm-up are this run's: a fork inherits its parent's
            # counters, but their starts would make it skip both (its parent's KL may long be 0).
            st.pop("kl_from", None)
            st.pop("ppo_from", None)
    if not args.resume and args.start_stage >= 0:
        st.update(stage=args.start_stage, stage_step=0)
        window.clear()
    if args.init_from and not args.resume and args.link_prior > 0:
        reopen_links(net, opt, args.link_prior)
        print(f"--link-prior {args.link_prior}: link head reset, every valid slot linked with p = {args.link_prior}")
    return st, window


def record_parent(st: dict, run_dir: Path, source: Path, ck: dict) -> None:
    """Makes the fork's state `st` name its parent checkpoint `source` (loaded as `ck`): a copy in
    this run's directory, because the parent run rotates its numbered checkpoints away and the
    lineage (plot.py --lineage, model cards) must still find it; and the parent's phases, for
    where that copy is gone as well (another machine). The phases are read first, as `st` may
    be the parent's own state dict."""
    phases = export.recorded(export.lineage(source, ck))
    parent = run_dir / "parent.pt"
    if source.resolve() != parent.resolve():
        shutil.copyfile(source, parent)
    st["parent"] = str(parent)
    st["ancestry"] = phases


def reopen_links(net: Net, opt, p: float) -> None:
    """Sets the link head's last layer to zero weights and a bias giving p_link = p on every
    slot, and forgets Adam's moments for it. A warm start whose links closed (imitation with a
    link cost: NCR 0) never samples a link, so PPO never sees what a message is worth; this
    lets it find out, with the hidden layer (what the head knows of each neighbour) kept."""
    last = net.link[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, math.log(p / (1.0 - p))]))
    for param in (last.weight, last.bias):
        opt.state.pop(param, None)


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


def save_run(run_dir: Path, net: Net, opt, st: dict, window, args: dict, size: str, keep: int) -> Path:
    """A checkpoint of everything a resume continues from (weights, optimiser moments, counters,
    episode window, arguments, every random generator), in the format export.py and
    `--init-from` read; imitate.py writes the same."""
    state = dict(net=net.state_dict(), opt=opt.state_dict(), state=dict(st), window=list(window), args=args,
                 size=SIZES[size].to_dict(), torch_rng=torch.get_rng_state(), np_rng=np.random.get_state(),
                 py_rng=random.getstate())
    return save_checkpoint(run_dir, state, keep)


CSV_FIELDS = [
    "update", "agent_steps", "wall_s", "stage", "agents", "episodes", "ep_return", "sr", "cr", "tr",
    "ncr", "path_ratio", "pg_loss", "v_loss", "entropy", "link_entropy", "link_rate", "approx_kl",
    "clipfrac", "explained_var", "sps", "lr", "ref_kl", "kl_coef", "shield_rate", "influence_loss",
    "influence_ask", "influence_tv",
]


def nanmean(xs) -> float:
    """The mean of the finite entries (NaN when there are none, without numpy's warning):
    minibatches with no deliverable neighbour have no influence label."""
    xs = [x for x in xs if x == x]
    return float(np.mean(xs)) if xs else float("nan")


# ---------------------------------------------------------------------------------------------
# Environments: the curriculum's stages, or fixed groups of several agent counts
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Curriculum:
    """The stages of the flags (agents, environments and agent-step budget per stage), or the
    fixed --groups that replace them."""

    agents: list[int]
    envs: list[int]
    budget: list[float]
    scenarios: list[str]
    fixed: list[runs.Group]

    @classmethod
    def of(cls, args: Args) -> Curriculum:
        fixed = runs.parse_groups(args.groups) if args.groups else []
        return cls(agents=[int(x) for x in args.stage_agents.split(",")], envs=[int(x) for x in args.stage_envs.split(",")],
                   budget=floats(args.stage_steps), scenarios=args.scenarios.split(","), fixed=fixed)


def channel_list(spec: str) -> list[str]:
    """--channels as the binding takes it (empty: every environment ideal)."""
    return [c.strip() for c in spec.split(",") if c.strip()]


def shield_of(margin: float) -> float | None:
    """--shield-margin as the binding takes it (a negative value: no shield)."""
    return None if margin < 0 else margin


def env_options(args: Args) -> dict:
    """The BatchEnv keyword arguments a run's flags set beyond the layout: eq. (6)'s weights,
    the detour cost, the shield and the subgoals (one place, for every BatchEnv the run makes)."""
    return dict(proximity_scale=args.proximity_scale, action_scale=args.action_scale,
                collision_scale=args.collision_scale, detour_scale=args.detour_scale,
                comm_scale=args.comm_scale, shield_margin=shield_of(args.shield_margin), subgoals=args.subgoals)


def batch_envs(groups: list[runs.Group], seed: int, update: int, max_ticks: int, channels: str = "",
               **options) -> list:
    """One BatchEnv per --groups entry (its agents, its robot radius or the scenario's), one
    environment per scenario, under the group's sensing, environment e under channels[e % len] of --channels, with
    `options` (env_options: reward weights, shield, subgoals; none: the paper's). The seeds lie
    far above the evaluation's 0..9 and the model selection's 100..104, and are new on every
    resume or fork (they depend on the update)."""
    base = 10_000_000 + (seed * 1_000_003 + update * 10_007) % (2**40)
    def own(g: runs.Group) -> dict:
        return options if g.subgoals is None else options | dict(subgoals=g.subgoals)
    return [murmur_sim.BatchEnv(g.scenarios, n_envs=len(g.scenarios), agents=g.agents, seed=base + 100_000 * k,
                                max_ticks=max_ticks, radius=g.radius, channels=channel_list(channels),
                                sensing=g.sensing, **own(g))
            for k, g in enumerate(groups)]


def env_groups(args: Args, cur: Curriculum, st: dict, groups: list[dict]) -> list[dict]:
    """The groups the next update steps: every --groups entry (made once), else the current
    stage's one BatchEnv, made anew when the stage changes the agent count."""
    s = st["stage"]
    if cur.fixed and not groups:
        envs = batch_envs(cur.fixed, args.seed, st["update"], args.max_ticks, args.channels, **env_options(args))
        groups = [new_group(env) | dict(label=runs.group_label(grp)) for grp, env in zip(cur.fixed, envs)]
        print(f"groups: {[(g['env'].agents, g['env'].n_envs) for g in groups]}")
    elif not cur.fixed and (not groups or groups[0]["env"].agents != cur.agents[s]):
        seed = (args.seed * 1_000_003 + st["update"] * 10_007 + s * 7) % (2**62)
        env = murmur_sim.BatchEnv(cur.scenarios, n_envs=cur.envs[s], agents=cur.agents[s], seed=seed,
                                  max_ticks=args.max_ticks, channels=channel_list(args.channels),
                                  **env_options(args))
        groups = [new_group(env) | dict(label=str(env.agents))]
        print(f"stage {s}: {env.agents} agents x {env.n_envs} envs ({env.n_rows} rows), "
              f"scenarios {env.env_scenarios[:len(cur.scenarios)]}")
    return groups


def advance_stage(args: Args, cur: Curriculum, st: dict, window, sr: float) -> None:
    """Moves to the next stage after the stage's agent-step budget, or earlier once the rolling
    SR of a full enough window reaches --promote-sr with a share of the budget spent."""
    s = st["stage"]
    budget = cur.budget[s]
    last_stage = bool(cur.fixed) or s == len(cur.agents) - 1
    full = len(window) >= min(args.window, 50)
    if not last_stage and ((budget and st["stage_step"] >= budget) or
                           (full and sr >= args.promote_sr and st["stage_step"] >= args.promote_min_frac * budget)):
        st["stage"] += 1
        st["stage_step"] = 0
        window.clear()
        print(f"curriculum: stage {s} -> {st['stage']} after {st['global_step']:,} agent-steps (SR {sr:.2f})")


# ---------------------------------------------------------------------------------------------
# Rollout, GAE and the PPO loss, for one group (one BatchEnv) at a time. The rollout helpers
# are imitate.py's too.
# ---------------------------------------------------------------------------------------------
def new_group(env) -> dict:
    """A BatchEnv and what one rollout hands the next: the observation, the features of the
    tick before (its messages are what the next rollout's first tick hears) and those messages."""
    obs = env.reset()
    return dict(env=env, obs=obs, last_x=torch.from_numpy(obs["features"]), prev_msg=torch.zeros(env.n_rows, MSG_DIM))


def tick_buffers(g: dict, T: int) -> dict:
    """The observations a rollout of T ticks of group g stores: features X [T + 1, N, FLAT_LEN]
    (X[0] = the tick before), neighbour rows, whether a row has a previous tick in its
    episode (else it hears no message), and the active rows."""
    N = g["env"].n_rows
    X = torch.zeros(T + 1, N, FLAT_LEN)
    X[0] = g["last_x"]
    return dict(X=X, NB=torch.full((T, N, MAX_NEIGHBORS), -1, dtype=torch.long),
                PREV_OK=torch.zeros(T, N, dtype=torch.bool), ACTIVE=torch.zeros(T, N, dtype=torch.bool),
                DELIV=torch.zeros(T, N, MAX_NEIGHBORS, dtype=torch.bool),
                BUDGET=torch.zeros(T, N, dtype=torch.long))


def record_tick(B: dict, t: int, obs: dict):
    """Stores the observation of tick t in the buffers B; returns the features, neighbour rows,
    active rows, rows with a previous tick, and k = the neighbour slots in use (at least 1).
    B also keeps the channel's verdicts: which slots' replies would arrive (DELIV) and each
    row's request budget (BUDGET)."""
    flat = torch.from_numpy(obs["features"])
    nb = torch.from_numpy(obs["nbr_rows"])
    B["X"][t + 1], B["NB"][t] = flat, nb
    B["PREV_OK"][t] = torch.from_numpy(obs["tick"] > 0)
    B["ACTIVE"][t] = torch.from_numpy(obs["status"] == 0)
    B["DELIV"][t] = torch.from_numpy(obs["nbr_delivered"])
    B["BUDGET"][t] = torch.from_numpy(obs["link_budget"].astype(np.int64))
    return flat, nb, B["ACTIVE"][t], B["PREV_OK"][t], max(1, int(obs["nbr_count"].max()))


def neighbour_messages(prev_msg: torch.Tensor, nb: torch.Tensor, prev_ok: torch.Tensor, k: int,
                       deliv: torch.Tensor | None = None):
    """The previous tick's message of the neighbour in each of the first k slots [N, k, MSG_DIM],
    and which slots have one: a neighbour there, a previous tick in the row's episode, and (with
    `deliv`, the observation's nbr_delivered) a channel that delivers its reply."""
    nbk = nb[:, :k]
    heard = (nbk >= 0) & prev_ok[:, None]
    if deliv is not None:
        heard = heard & deliv[:, :k]
    return prev_msg[nbk.clamp(min=0)], heard


def within_budget(links: torch.Tensor, budget: torch.Tensor) -> torch.Tensor:
    """The chosen links [N, k] the radio lets out: each row's first `budget` [N] chosen slots
    (murmur_agent::asks, which every runtime uses)."""
    return links & (links.long().cumsum(1) <= budget[:, None])


def encode_window(net: Net, X: torch.Tensor, k: int):
    """One encoder pass over the features X [T + 1, n, FLAT_LEN] of T ticks and the tick before:
    the encodings [T*n, E], link logits [T*n, k, 2], neighbour rows [T*n, k, OBS_LEN] and masks
    [T*n, k] of the T ticks, and the messages [T, n, MSG_DIM] that each of them hears (those of
    the tick before it). One pass, so that the loss reaches the senders' message head."""
    T, n = X.shape[0] - 1, X.shape[1]
    enc, msg, link_logits, nbr, mask = net.encode(X.reshape(-1, FLAT_LEN), k, skip_empty=True)
    E = enc.shape[1]
    return (enc.reshape(T + 1, n, E)[1:].reshape(T * n, E), msg.reshape(T + 1, n, MSG_DIM)[:-1],
            link_logits.reshape(T + 1, n, k, 2)[1:].reshape(T * n, k, 2),
            nbr.reshape(T + 1, n, k, OBS_LEN)[1:].reshape(T * n, k, OBS_LEN), mask.reshape(T + 1, n, k)[1:].reshape(T * n, k))


def rollout(net: Net, g: dict, T: int, prof: dict | None = None, ref_net: Net | None = None,
            shield_penalty: float = 0.0) -> dict:
    """T ticks of group g with the stochastic policy (moves and links sampled; a shielded env
    replaces unsafe sampled moves, and ACT keeps the sampled one: the shield is part of the
    dynamics the policy acts on, as in deployment; a replaced move costs `shield_penalty`). Keeps what the
    update needs besides the observations: every row's message of the tick before (PMSG, what
    the critic hears) and, with `ref_net`, the warm start's move log-probabilities on the active
    rows (REF_LP, computed once here rather than in every epoch). With `prof`, adds the seconds
    spent in the simulator (`env.step`: physics, sensing, features, reward, all in Rust) to
    prof["sim"]."""
    env, obs, N = g["env"], g["obs"], g["env"].n_rows
    R = dict(tick_buffers(g, T), ACT=torch.zeros(T, N, dtype=torch.long),
             LINKS=torch.zeros(T, N, MAX_NEIGHBORS, dtype=torch.bool), LOGP=torch.zeros(T, N), VAL=torch.zeros(T, N),
             REW=torch.zeros(T, N), DONE=torch.zeros(T, N, dtype=torch.bool), TRUNC=torch.zeros(T, N, dtype=torch.bool),
             KMAX=torch.zeros(T, dtype=torch.long), PMSG=torch.zeros(T, N, MSG_DIM))
    if ref_net is not None:
        R["REF_LP"] = torch.zeros(T, N, NUM_ACTIONS)
    finished, links_sent, links_possible, overrides = [], 0, 0, 0
    prev_msg = g["prev_msg"]
    scores = torch.zeros(N, NUM_ACTIONS)
    for t in range(T):
        flat, nb, active, prev_ok, k = record_tick(R, t, obs)
        R["KMAX"][t] = k
        with torch.no_grad():
            enc, msg, link_logits, nbr, mask = net.encode(flat, k, skip_empty=True)
            lp = F.log_softmax(link_logits, dim=-1)  # [N, k, 2]
            valid = (mask > 0) & active[:, None]
            links = (torch.rand(N, k) < lp[..., 1].exp()) & valid
            m_nb, heard = neighbour_messages(prev_msg, nb, prev_ok, k, R["DELIV"][t])
            sent = (within_budget(links, R["BUDGET"][t]) & heard).float()
            # Every row is encoded (finished agents keep serving their message), but only the
            # active ones act: the moves, values and reference of the others are never read.
            a = torch.zeros(N, dtype=torch.long)
            idx = active.nonzero(as_tuple=True)[0]
            if idx.numel():
                e_i, nbr_i, m_i, s_i = enc[idx], nbr[idx], m_nb[idx], sent[idx]
                logits = net.actor_logits(e_i, nbr_i, m_i, s_i, skip_silent=True)
                dist = torch.distributions.Categorical(logits=logits)
                a[idx] = dist.sample()
                scores[idx] = logits
                link_lp = (torch.where(links, lp[..., 1], lp[..., 0]) * valid).sum(1)
                R["LOGP"][t, idx] = dist.log_prob(a[idx]) + link_lp[idx]
                R["VAL"][t, idx] = net.value(e_i, nbr_i, m_i, heard[idx].float(), skip_silent=True)
                if ref_net is not None:
                    r_enc, _, _, r_nbr, _ = ref_net.encode(flat[idx], k, skip_empty=True)
                    R["REF_LP"][t, idx] = F.log_softmax(
                        ref_net.actor_logits(r_enc, r_nbr, m_i, s_i, skip_silent=True), dim=-1)
        R["PMSG"][t] = prev_msg
        prev_msg = msg
        R["ACT"][t] = a
        R["LINKS"][t, :, :k] = links
        n_links = links.sum(1)
        links_sent += int(n_links.sum())
        links_possible += int(valid.sum())
        t_sim = time.perf_counter()
        obs = env.step(a.numpy().astype(np.int64), n_links.numpy().astype(np.int64), scores.numpy())
        overrides += int(obs["shield_overrode"].sum())
        if prof is not None:
            prof["sim"] = prof.get("sim", 0.0) + time.perf_counter() - t_sim
        R["REW"][t] = torch.from_numpy(obs["reward"]) - shield_penalty * torch.from_numpy(obs["shield_overrode"]).float()
        R["DONE"][t] = torch.from_numpy(obs["done"])
        R["TRUNC"][t] = torch.from_numpy(obs["done"] & (obs["outcome"] == 3))
        finished += env.pop_episodes()
    # bootstrap value of the observation after the last tick
    nb = torch.from_numpy(obs["nbr_rows"])
    k = max(1, int(obs["nbr_count"].max()))
    with torch.no_grad():
        enc, _, _, nbr, _ = net.encode(torch.from_numpy(obs["features"]), k, skip_empty=True)
        m_nb, heard = neighbour_messages(prev_msg, nb, torch.from_numpy(obs["tick"] > 0), k,
                                         torch.from_numpy(obs["nbr_delivered"]))
        R["next_value"] = net.value(enc, nbr, m_nb, heard.float(), skip_silent=True)
    # the last tick's features are the "tick before" of the next rollout
    g["obs"], g["prev_msg"], g["last_x"] = obs, prev_msg, R["X"][T].clone()
    R.update(n_envs=env.n_envs, agents=env.agents, finished=finished, links_sent=links_sent,
             links_possible=links_possible, overrides=overrides)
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


def ppo_loss(net: Net, R: dict, envs: torch.Tensor, args: Args, kl_coef: float, warmup: bool) -> dict:
    """The PPO loss on the active rows of environments `envs` of one group over the whole
    rollout, plus `kl_coef` * KL(warm start || policy) on the move (from the rollout's REF_LP);
    with `warmup` only the critic learns.

    Only what the loss reads is encoded: each active row at its tick, and each sender an active
    row heard over a link it chose, at the tick before (its message, recomputed here so that
    the policy gradient reaches the sender's message head). Finished rows and unheard senders
    cost nothing. The critic hears every neighbour, but with the messages the rollout recorded
    (PMSG, no gradient): what a message says is trained by the receivers' policy, not by the
    value fit. tests/test_train_loss.py checks this against the whole-window computation."""
    T, N, A = R["REW"].shape[0], R["REW"].shape[1], R["agents"]
    rows = torch.arange(N).reshape(R["n_envs"], A)[envs].reshape(-1)
    ti, ri = R["ACTIVE"][:, rows].nonzero(as_tuple=True)  # the active (tick, row) pairs
    ri = rows[ri]
    k = int(R["KMAX"].max())
    nbk = R["NB"][ti, ri, :k]  # [m, k] the BatchEnv row in each neighbour slot, -1 = none
    base = (nbk >= 0) & R["PREV_OK"][ti, ri, None] & R["DELIV"][ti, ri, :k]
    links = R["LINKS"][ti, ri, :k]
    sent = within_budget(links, R["BUDGET"][ti, ri]) & base
    sm, sk = sent.nonzero(as_tuple=True)
    # X[t + 1] holds tick t's observation, X[t] the tick before (whose messages tick t hears)
    keys = torch.cat([(ti + 1) * N + ri, ti[sm] * N + nbk[sm, sk]])
    uniq, inv = torch.unique(keys, return_inverse=True)
    enc_u, msg_u, ll_u, nbr_u, mask_u = net.encode(R["X"].reshape(-1, FLAT_LEN)[uniq], k, skip_empty=True)
    m = ti.numel()
    own = inv[:m]
    enc, link_logits, nbr, mask = enc_u[own], ll_u[own], nbr_u[own], mask_u[own]
    m_nb = torch.zeros(m, k, MSG_DIM).index_put((sm, sk), msg_u[inv[m:]])
    logits = net.actor_logits(enc, nbr, m_nb, sent.float(), skip_silent=True)
    heard = R["PMSG"][ti[:, None], nbk.clamp(min=0)]  # [m, k, MSG_DIM] as recorded
    if warmup:
        # Only the critic's own layers learn: the encoder and the aggregator are the policy's too.
        e_comm = net.aggregate(nbr, heard, base.float(), skip_silent=True).detach()
        values = net.critic(torch.cat([enc.detach(), e_comm], dim=1)).squeeze(1)
    else:
        values = net.value(enc, nbr, heard, base.float(), skip_silent=True)
    move_lp = F.log_softmax(logits, dim=-1)  # no Categorical: it refuses a minibatch of 0 rows
    lp = F.log_softmax(link_logits, dim=-1)
    valid = mask > 0
    link_lp = (torch.where(links, lp[..., 1], lp[..., 0]) * valid).sum(1)
    newlogp = move_lp.gather(1, R["ACT"][ti, ri][:, None]).squeeze(1) + link_lp
    link_ent = (-(lp.exp() * lp).sum(-1) * valid).sum(1)
    b_adv, b_ret = R["adv"][ti, ri], R["ret"][ti, ri]
    n_act = max(1, m)
    mean = b_adv.sum() / n_act
    std = (((b_adv - mean) ** 2).sum() / n_act).sqrt()
    nadv = (b_adv - mean) / (std + 1e-8)
    logratio = newlogp - R["LOGP"][ti, ri]
    ratio = logratio.exp()
    pg = torch.max(-nadv * ratio, -nadv * ratio.clamp(1 - args.clip, 1 + args.clip))
    pg_loss = pg.sum() / n_act
    v_loss = 0.5 * ((values - b_ret) ** 2).sum() / n_act
    ent = -(move_lp.exp() * move_lp).sum() / n_act
    lent = link_ent.sum() / n_act
    inf_loss, ask, tv = torch.zeros(()), float("nan"), float("nan")
    if args.link_influence > 0 and not warmup:
        inf_loss, ask, tv = influence_loss(net, enc, nbr, heard, sent, base & valid, lp, args.influence_tv,
                                           args.influence_slots)
    ref_kl = torch.zeros(())
    if "REF_LP" in R and kl_coef > 0:
        ref_lp = R["REF_LP"][ti, ri]
        ref_kl = (ref_lp.exp() * (ref_lp - move_lp)).sum() / n_act
    policy = 0.0 if warmup else 1.0
    loss = (policy * (pg_loss - args.ent_coef * ent - args.link_ent_coef * lent + kl_coef * ref_kl
                      + args.link_influence * inf_loss)
            + args.vf_coef * v_loss)
    with torch.no_grad():
        kl = (((ratio - 1) - logratio).sum() / n_act).item()
        cf = (((ratio - 1).abs() > args.clip).float().sum() / n_act).item()
    return dict(loss=loss, pg=pg_loss.item(), v=v_loss.item(), ent=ent.item(), lent=lent.item(), kl=kl, cf=cf,
                ref_kl=ref_kl.item(), inf=inf_loss.item(), ask=ask, tv=tv)


def influence_slots(base: torch.Tensor, n: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to `n` slots per row of `base` [m, k], drawn uniformly without replacement among its
    True slots: (rows, slots) of the pairs drawn. Not all of them: each label costs an actor
    pass on its row."""
    m, k = base.shape
    if m == 0 or k == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    score = torch.where(base, torch.rand(m, k), torch.full((m, k), -1.0))
    top, idx = score.topk(min(n, k), dim=1)
    keep = top >= 0
    rows = torch.arange(m)[:, None].expand_as(idx)[keep]
    return rows, idx[keep]


def total_variation(logits_a: torch.Tensor, logits_b: torch.Tensor) -> torch.Tensor:
    """Half the L1 distance of two move distributions given as logits [m, A]: the probability
    mass that moves, 0 (the same move) to 1 (disjoint)."""
    return 0.5 * (F.softmax(logits_a, dim=-1) - F.softmax(logits_b, dim=-1)).abs().sum(-1)


def influence_loss(net: Net, enc, nbr, heard, sent, base, link_lp, tv_min: float,
                   n_slots: int = 1) -> tuple[torch.Tensor, float, float]:
    """The link head's supervised term (--link-influence): for up to `n_slots` deliverable
    slots j per row,
    the move distribution with and without j's recorded message (the row's other chosen
    messages as sent), no gradient; label 'ask' when they differ by more than `tv_min` in total
    variation. Returns the summed cross-entropy of the link head's log-probabilities `link_lp`
    [m, k, 2] against the labels, the fraction labelled 'ask' and the mean total variation.

    Why: PPO credits a link with the whole tick's advantage, the same for a message that
    changed the move and for one that did not, so the price of a request (eq. (6)'s r_c) is
    the only signal that tells them apart and it closes links everywhere or nowhere (rlsense3:
    NCR 0.53 at three times the price, asking those who see what the asker cannot no more
    often). The label asks exactly whether this message changed this decision."""
    rows, slots = influence_slots(base, n_slots)
    if rows.numel() == 0:
        return torch.zeros(()), float("nan"), float("nan")
    with torch.no_grad():
        with_j, without_j = sent[rows].clone(), sent[rows].clone()
        with_j[torch.arange(rows.numel()), slots] = True
        without_j[torch.arange(rows.numel()), slots] = False
        e, nb, h = enc[rows], nbr[rows], heard[rows]
        tv = total_variation(net.actor_logits(e, nb, h, with_j.float(), skip_silent=True),
                             net.actor_logits(e, nb, h, without_j.float(), skip_silent=True))
        ask = tv > tv_min
    lp = link_lp[rows, slots]  # [r, 2]
    ce = -torch.where(ask, lp[:, 1], lp[:, 0])
    return ce.sum() / max(1, base.shape[0] * n_slots), ask.float().mean().item(), tv.mean().item()


def reference_net(args: Args, net: Net) -> Net | None:
    """The warm start the KL term holds the policy near: a frozen copy of the weights `net`
    begins from (None without --kl-coef)."""
    if args.kl_coef <= 0:
        return None
    ref_net = Net(SIZES[args.size])
    ref_net.load_state_dict(net.state_dict())
    ref_net.requires_grad_(False)
    return ref_net


def schedule(args: Args, st: dict, opt) -> tuple[float, bool]:
    """This update's learning rate (set in `opt`, with --anneal-lr), KL weight and whether it
    is in the critic warm-up. The KL decay and the warm-up count from the first update of this
    run (recorded in the state, so a resume goes on where it stopped)."""
    if args.anneal_lr:
        opt.param_groups[0]["lr"] = args.lr * max(0.05, 1.0 - st["global_step"] / args.total_steps)
    kl_coef = args.kl_coef * max(0.0, 1.0 - (st["global_step"] - st.setdefault("kl_from", st["global_step"]))
                                 / max(1.0, args.kl_steps))
    warmup = st["update"] - st.setdefault("ppo_from", st["update"]) < args.critic_warmup
    return kl_coef, warmup


def ppo_update(net: Net, opt, critic_opt, rolls: list[dict], args: Args, kl_coef: float,
               warmup: bool, prof: dict | None = None) -> dict:
    """`epochs` passes over minibatches of whole environments of one group over the whole
    rollout (the heard messages of t-1 are recomputed inside the minibatch; the KL term reads
    the rollout's REF_LP), in random order across groups; stops early past --target-kl. Returns each loss term of every minibatch. With
    `prof`, adds the seconds of the loss's forward pass, the backward pass and the optimiser
    step to prof["forward"], prof["backward"], prof["step"]."""
    clock = time.perf_counter
    if prof is not None:
        for key in ("forward", "backward", "step"):
            prof.setdefault(key, 0.0)
    stats = dict(pg=[], v=[], ent=[], lent=[], kl=[], cf=[], ref_kl=[], inf=[], ask=[], tv=[])
    step_opt = critic_opt if warmup else opt
    for _ in range(args.epochs):
        batches = []
        for gi, r in enumerate(rolls):
            n_envs = r["n_envs"]
            mb_envs = max(1, n_envs // args.minibatches)
            perm = torch.randperm(n_envs)
            batches += [(gi, perm[i:i + mb_envs]) for i in range(0, n_envs, mb_envs)]
        random.shuffle(batches)
        for gi, envs in batches:
            t0 = clock()
            out = ppo_loss(net, rolls[gi], envs, args, kl_coef, warmup)
            t1 = clock()
            step_opt.zero_grad()
            out["loss"].backward()
            t2 = clock()
            torch.nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
            step_opt.step()
            if prof is not None:
                prof["forward"] += t1 - t0
                prof["backward"] += t2 - t1
                prof["step"] += clock() - t2
            for key in stats:
                stats[key].append(out[key])
            if args.target_kl and out["kl"] > args.target_kl and not warmup:
                return stats
    return stats


# ---------------------------------------------------------------------------------------------
# Logging
# ---------------------------------------------------------------------------------------------
def log_update(log: runs.CsvLog, st: dict, window, rolls: list[dict], stats: dict, t_roll: float, t_upd: float,
               t_start: float, lr: float, kl_coef: float, by_group: runs.GroupWindows | None = None,
               labels: list[str] = ()) -> dict:
    """Counts the update into the run's state and episode window, writes its CSV rows (train.csv,
    and groups.csv per group `labels[i]` of rolls[i]) and prints its line, every 10th update with
    the SR by group; returns the rolling metrics."""
    active = torch.cat([r["ACTIVE"].reshape(-1) for r in rolls])
    finished = [e for r in rolls for e in r["finished"]]
    steps = int(active.sum())
    st["update"] += 1
    st["global_step"] += steps
    st["stage_step"] += steps
    st["episodes"] += len(finished)
    st["wall"] = time.time() - t_start
    window.extend(finished)
    wm = runs.window_metrics(window)
    y = torch.cat([r["ret"].reshape(-1) for r in rolls])[active]
    yhat = torch.cat([r["VAL"].reshape(-1) for r in rolls])[active]
    ev = float(1 - (y - yhat).var() / y.var()) if y.numel() > 1 and y.var() > 0 else float("nan")
    sps = steps / (t_roll + t_upd)
    s, A = st["stage"], max(r["agents"] for r in rolls)
    links_rate = sum(r["links_sent"] for r in rolls) / max(1, sum(r["links_possible"] for r in rolls))
    row = dict(update=st["update"], agent_steps=st["global_step"], wall_s=round(st["wall"], 1), stage=s, agents=A,
               episodes=st["episodes"], ep_return=wm["ep_return"], sr=wm["sr"], cr=wm["cr"], tr=wm["tr"],
               ncr=wm["ncr"], path_ratio=wm["path_ratio"],
               pg_loss=np.mean(stats["pg"]), v_loss=np.mean(stats["v"]), entropy=np.mean(stats["ent"]),
               link_entropy=np.mean(stats["lent"]), link_rate=links_rate,
               approx_kl=np.mean(stats["kl"]), clipfrac=np.mean(stats["cf"]), explained_var=ev, sps=sps,
               lr=lr, ref_kl=np.mean(stats["ref_kl"]), kl_coef=kl_coef,
               shield_rate=sum(r.get("overrides", 0) for r in rolls) / max(1, steps),
               influence_loss=nanmean(stats["inf"]), influence_ask=nanmean(stats["ask"]),
               influence_tv=nanmean(stats["tv"]))
    log.write(row)
    print(f"upd {st['update']:5d} | steps {st['global_step']:>10,} | {st['wall'] / 60:7.1f} min | stage {s} ({A} ag) "
          f"| ret {wm['ep_return']:+.3f} SR {wm['sr']:.2f} CR {wm['cr']:.2f} TR {wm['tr']:.2f} NCR {wm['ncr']:.2f} "
          f"| pg {row['pg_loss']:+.4f} v {row['v_loss']:.4f} ent {row['entropy']:.2f} kl {row['approx_kl']:.4f} "
          f"| {sps:,.0f} sps (roll {t_roll:.1f}s upd {t_upd:.1f}s)"
          + (f" | shield {row['shield_rate']:.4f}" if row["shield_rate"] else "")
          + (f" | ask {row['influence_ask']:.2f} tv {row['influence_tv']:.3f}" if row["influence_ask"] == row["influence_ask"]
             else ""), flush=True)
    if by_group is not None:
        for label, r in zip(labels, rolls):
            by_group.add(label, r["finished"])
        per = by_group.write(st["update"], st["global_step"])
        if st["update"] % 10 == 0 and per:
            print(runs.GroupWindows.line(per), flush=True)
    return wm


# ---------------------------------------------------------------------------------------------
# The training loop
# ---------------------------------------------------------------------------------------------
def main(argv=None):
    args, given = parse_args(argv)
    run_dir = runs.run_dir(args.run_name, args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    args, source, ck = load_source(args, given, run_dir)
    set_threads(args.threads)
    cur = Curriculum.of(args)
    if err := args_error(args):
        sys.exit(f"train.py: {err}")
    net = Net(SIZES[args.size])
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-5)
    st, window = start_state(args, run_dir, net, opt, source, ck)
    log = runs.open_log(run_dir, dataclasses.asdict(args), CSV_FIELDS, args.resume)
    by_group = runs.GroupWindows(run_dir, args.resume)
    print(f"run dir {run_dir}; net {args.size} {SIZES[args.size]} ({param_count(net)} parameters); threads {args.threads}")
    # During the critic warm-up only the critic's layers step (a fresh optimiser: the shared
    # one's moments would move the policy even with zero gradients).
    critic_opt = torch.optim.Adam(net.critic.parameters(), lr=args.lr, eps=1e-5)
    ref_net = reference_net(args, net)

    def checkpoint() -> Path:
        return save_run(run_dir, net, opt, st, window, dataclasses.asdict(args), args.size, args.keep_ckpts)

    def plot() -> None:
        write_curves(str(log.path), str(run_dir / "train.png"), f"{args.run_name} ({args.size})")
        write_group_curves(run_dir / "groups.csv", str(run_dir / "groups.png"), f"{args.run_name}: by group")

    t_start = time.time() - st["wall"]
    last_ckpt, last_ckpt_update = time.time(), st["update"]
    updates_this_run, run_steps, t_run = 0, 0, time.time()
    groups: list[dict] = []  # one per BatchEnv: the curriculum's stage, or every --groups entry
    stopping, restore_signals = runs.stop_on_signals("update")
    while not stopping and not (args.max_updates and st["update"] >= args.max_updates) \
            and st["global_step"] < args.total_steps:
        groups = env_groups(args, cur, st, groups)
        kl_coef, warmup = schedule(args, st, opt)
        t_roll = time.time()
        rolls = [rollout(net, g, args.rollout, ref_net=ref_net if kl_coef > 0 else None,
                         shield_penalty=args.shield_penalty) for g in groups]
        for r in rolls:
            r["adv"], r["ret"] = gae(r, args.gamma, args.gae_lambda)
        t_roll = time.time() - t_roll
        t_upd = time.time()
        stats = ppo_update(net, opt, critic_opt, rolls, args, kl_coef, warmup)
        t_upd = time.time() - t_upd
        wm = log_update(log, st, window, rolls, stats, t_roll, t_upd, t_start, opt.param_groups[0]["lr"], kl_coef,
                        by_group, [g["label"] for g in groups])
        updates_this_run += 1
        run_steps += sum(int(r["ACTIVE"].sum()) for r in rolls)
        if updates_this_run % 10 == 0:
            print(runs.budget_line(st["global_step"], args.total_steps, st["update"], args.max_updates, run_steps,
                                   updates_this_run, time.time() - t_run), flush=True)
        advance_stage(args, cur, st, window, wm["sr"])
        if st["update"] % args.plot_every == 0:
            plot()
        if st["update"] % args.ckpt_every == 0 or time.time() - last_ckpt >= 60 * args.ckpt_minutes:
            path = checkpoint()
            last_ckpt, last_ckpt_update = time.time(), st["update"]
            print(f"checkpoint {path}", flush=True)

    restore_signals()
    if updates_this_run:
        plot()
        if last_ckpt_update != st["update"]:
            print(f"checkpoint {checkpoint()}")
    log.close()
    by_group.close()
    print(f"done: {st['update']} updates, {st['global_step']:,} agent-steps, {st['wall'] / 60:.1f} min; run dir {run_dir}")


if __name__ == "__main__":
    main()
