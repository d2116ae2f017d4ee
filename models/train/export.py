"""Export a checkpoint to the two ONNX graphs murmur's Rust agents run (ort), plus MODEL.md.

    python export.py --run small --out ../selcomm_small       # latest.pt of ~/.cache/murmur/train/small
    python export.py --checkpoint path/to/ckpt.pt --out DIR

Writes DIR/encoder.onnx, DIR/actor.onnx, DIR/model.json (sizes, provenance, check results) and
DIR/MODEL.md (the I/O contract). Legacy TorchScript exporter, opset 17, dynamic batch and
neighbour axes. Before writing MODEL.md, both graphs are run with onnxruntime on fixed inputs
(real simulator features and random ones, several batch and neighbour sizes) and compared with
PyTorch; any difference above 1e-4 is an error.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import runs  # noqa: E402
from network import (  # noqa: E402
    FLAT_LEN, FLAT_MASK, FLAT_NEIGHBORS, MAX_NEIGHBORS, MSG_DIM, NUM_ACTIONS, OBS_LEN, ActorGraph, EncoderGraph, Net, NetSize,
    param_count,
)

OPSET = 17
CONTRACT = "murmur-selcomm-v1"
LINK_THRESHOLD = 0.5
TOL = 1e-4
ENCODER_IN = ["features"]
ENCODER_OUT = ["message", "link_prob", "encoding"]
ACTOR_IN = ["encoding", "nbr_features", "messages", "msg_mask"]
ACTOR_OUT = ["logits"]


def net_of(ck: dict) -> Net:
    """The network of a loaded checkpoint, in eval mode."""
    net = Net(NetSize(**ck["size"]))
    net.load_state_dict(ck["net"])
    net.eval()
    return net


def is_dagger(args: dict) -> bool:
    """Whether a checkpoint's arguments are imitate.py's (train.py has --groups too)."""
    return "buffer_iters" in args


def method_of(ck: dict) -> str:
    """How a checkpoint was made: DAgger or PPO, and whether its weights are a mean of several
    (average.py)."""
    method = "DAgger (imitate.py)" if is_dagger(ck.get("args", {})) else "PPO (train.py)"
    soup = ck["state"].get("averaged")
    if soup:
        method += (f", mean of the weights of {len(soup)} checkpoints ("
                   + ", ".join(f"{d['run'] or '?'} {d['update']}" for d in soup) + ")")
    return method


def lineage(ck_path: Path, ck: dict, limit: int = 20) -> list[dict]:
    """The training phases behind a checkpoint, oldest first: the run itself and every run it
    was forked from (a fork keeps its parent's checkpoint as `state["parent"]`), each with its
    method and the agent-steps and hours it added (the counters continue across a fork, so a
    phase adds the difference to its parent's). It stops where a parent file is gone (another
    machine's cache): there it takes the phases the checkpoint recorded of its parents
    (`state["ancestry"]`, written by a fork and by `record_ancestry`), else the card lists fewer
    phases."""
    chain, c, seen = [], ck, set()
    while c is not None and len(chain) < limit:
        st, args = c["state"], c.get("args", {})
        chain.append(dict(method=method_of(c),
                          run=args.get("run_name", ""), update=st["update"], agent_steps=st["global_step"],
                          wall_h=st["wall"] / 3600, args=args))
        parent = st.get("parent", "")
        if not parent or parent in seen:
            break
        if not Path(parent).is_file():
            chain.extend(dict(ph) for ph in reversed(st.get("ancestry", [])))  # copies: the sums below write
            break
        seen.add(parent)
        c = torch.load(parent, map_location="cpu", weights_only=False)
    chain.reverse()
    steps = hours = 0.0
    for ph in chain:
        ph["steps_added"], ph["hours_added"] = ph["agent_steps"] - steps, ph["wall_h"] - hours
        steps, hours = ph["agent_steps"], ph["wall_h"]
    return chain


def ancestry(ck_path: Path, ck: dict) -> list[dict]:
    """The phases before `ck` (its lineage without itself), as a fork records them: a checkpoint
    that carries them names its whole lineage on a machine where its parents' files are gone
    (the committed `models/<name>/checkpoint.pt` on a fresh clone)."""
    return recorded(lineage(ck_path, ck)[:-1])


def recorded(phases: list[dict]) -> list[dict]:
    """Phases as a checkpoint keeps them: without the per-phase differences, which `lineage`
    works out again for the chain it ends in."""
    return [{k: v for k, v in ph.items() if k not in ("steps_added", "hours_added")} for ph in phases]


def record_ancestry(path: Path, ck: dict | None = None) -> list[dict]:
    """Writes `ancestry` into the checkpoint at `path` (release_model.sh does, on the shipped
    copy, while the parents' files are still on the machine); returns it. `ck`: the
    checkpoint already loaded from `path`, updated in place."""
    if ck is None:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    ck["state"]["ancestry"] = ancestry(path, ck)
    torch.save(ck, path)
    return ck["state"]["ancestry"]


def _export(module, inputs, path, in_names, out_names, dynamic):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's DeprecationWarning
        torch.onnx.export(module, inputs, str(path), input_names=in_names, output_names=out_names,
                          dynamic_axes=dynamic, opset_version=OPSET, dynamo=False, do_constant_folding=True)


def _set_metadata(path: Path, meta: dict):
    import onnx

    m = onnx.load(str(path))
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, str(v)
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def sample_features(n_per: int = 4, seed: int = 7) -> np.ndarray:
    """Real flat features from the simulator (obstacles in view, several neighbour counts),
    after a few ticks of random moves so that velocities are non-zero."""
    import murmur_sim

    rng = np.random.default_rng(seed)
    rows = []
    for scen, agents in (("narrow", 4), ("sparse", 8), ("intersection", 3), ("obstacles", 32)):
        env = murmur_sim.BatchEnv([scen], n_envs=1, agents=agents, seed=seed)
        o = env.reset()
        for _ in range(5):
            o = env.step(rng.integers(9, 27, env.n_rows).astype(np.int64), np.zeros(env.n_rows, dtype=np.int64))
        rows.append(o["features"][:n_per])
    return np.concatenate(rows).astype(np.float32)


def check(net: Net, enc_path: Path, act_path: Path, seed: int = 0) -> dict:
    """onnxruntime vs PyTorch on fixed inputs; raises if any output differs by more than TOL."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    enc_s = ort.InferenceSession(str(enc_path), so, providers=["CPUExecutionProvider"])
    act_s = ort.InferenceSession(str(act_path), so, providers=["CPUExecutionProvider"])
    assert [i.name for i in enc_s.get_inputs()] == ENCODER_IN
    assert [o.name for o in enc_s.get_outputs()] == ENCODER_OUT
    assert [i.name for i in act_s.get_inputs()] == ACTOR_IN
    assert [o.name for o in act_s.get_outputs()] == ACTOR_OUT
    g = torch.Generator().manual_seed(seed)
    real = sample_features()
    rand = torch.rand(5, FLAT_LEN, generator=g).numpy()
    rand[:, 235:267] = (rand[:, 235:267] > 0.5)  # a valid 0/1 mask
    worst = {}
    enc_g, act_g = EncoderGraph(net).eval(), ActorGraph(net).eval()
    cases = [real, real[:1], rand]
    for flat in cases:
        with torch.no_grad():
            ref = [t.numpy() for t in enc_g(torch.from_numpy(flat))]
        got = enc_s.run(None, {"features": flat})
        for name, r, o in zip(ENCODER_OUT, ref, got):
            assert r.shape == o.shape, (name, r.shape, o.shape)
            worst[name] = max(worst.get(name, 0.0), float(np.abs(r - o).max()))
        encoding = ref[2]
        b = flat.shape[0]
        for k in (1, 3, 7, MAX_NEIGHBORS):
            nbr = flat[:, FLAT_NEIGHBORS:FLAT_NEIGHBORS + MAX_NEIGHBORS * OBS_LEN].reshape(b, MAX_NEIGHBORS, OBS_LEN)[:, :k]
            msgs = (torch.rand(b, k, MSG_DIM, generator=g) * 2 - 1).numpy()
            mask = (torch.rand(b, k, generator=g) > 0.4).float().numpy()
            mask[0] = 0.0  # one row with no message at all
            with torch.no_grad():
                ref = act_g(*(torch.from_numpy(np.ascontiguousarray(x)) for x in (encoding, nbr, msgs, mask))).numpy()
            got = act_s.run(None, {"encoding": encoding, "nbr_features": np.ascontiguousarray(nbr), "messages": msgs,
                                   "msg_mask": mask})[0]
            assert got.shape == (b, NUM_ACTIONS)
            worst["logits"] = max(worst.get("logits", 0.0), float(np.abs(ref - got).max()))
    bad = {k: v for k, v in worst.items() if not v <= TOL}
    if bad:
        raise AssertionError(f"onnxruntime differs from torch by more than {TOL}: {bad}")
    return worst


def write_fixture(net: Net, path: Path, seed: int = 3) -> None:
    """PyTorch's outputs on a few real feature rows, at batch 1 each, for the Rust test that runs
    the same rows through `murmur_agent::LearnedModel` (ort): it checks the Rust side's tensor
    plumbing (names, shapes, row layout of the received messages), not just the graphs."""
    g = torch.Generator().manual_seed(seed)
    enc_g, act_g = EncoderGraph(net).eval(), ActorGraph(net).eval()
    feats = sample_features()
    # Rows with 1, several and many neighbours (the narrow, sparse and obstacles maps).
    picks = [0, 4, 12]
    cases = []
    for i in picks:
        flat = torch.from_numpy(feats[i:i + 1])
        with torch.no_grad():
            message, link_prob, encoding = enc_g(flat)
        count = int(feats[i, FLAT_MASK:FLAT_MASK + MAX_NEIGHBORS].sum())
        slots = list(range(min(count, 3)))
        msgs = torch.rand(1, max(len(slots), 1), MSG_DIM, generator=g) * 2 - 1
        nbr = torch.zeros(1, max(len(slots), 1), OBS_LEN)
        for r, k in enumerate(slots):
            nbr[0, r] = flat[0, FLAT_NEIGHBORS + OBS_LEN * k:FLAT_NEIGHBORS + OBS_LEN * (k + 1)]
        mask = torch.zeros(1, max(len(slots), 1))
        mask[0, :len(slots)] = 1.0
        with torch.no_grad():
            logits = act_g(encoding, nbr, msgs, mask)
            silent = act_g(encoding, torch.zeros(1, 1, OBS_LEN), torch.zeros(1, 1, MSG_DIM), torch.zeros(1, 1))
        cases.append(dict(features=feats[i].tolist(), message=message[0].tolist(), link_prob=link_prob[0].tolist(),
                          encoding=encoding[0].tolist(), slots=slots, messages=msgs[0, :len(slots)].tolist(),
                          logits=logits[0].tolist(), logits_silent=silent[0].tolist()))
    path.write_text(json.dumps(dict(tolerance=TOL, cases=cases)) + "\n")


def threshold_error(t: float) -> str | None:
    """Why `t` cannot be a link threshold (p_link lies in [0, 1]; 1 would never link), or None."""
    return None if 0.0 <= t < 1.0 else f"link_threshold = {t}: must be in [0, 1)"


def shield_error(m: float | None, name: str = "shield_margin") -> str | None:
    """Why `m` cannot be a shield margin (metres of clearance, as murmur_agent::shield checks it
    at load), or None; the message names the value `name`. None means no shield."""
    if m is None or (math.isfinite(m) and 0.0 <= m < 1.0):
        return None
    return f"{name} = {m}: must be a finite number of metres in [0, 1)"


ACTIONS_CHOICE = ("argmax", "sample")
LINKS_CHOICE = ("threshold", "sample")


def export(net: Net, out: Path, name: str, provenance: dict | None = None, evaluation: str = "",
           link_threshold: float = LINK_THRESHOLD, shield_margin: float | None = None,
           action: str = "argmax", links: str = "threshold") -> dict:
    if err := threshold_error(link_threshold) or shield_error(shield_margin):
        raise ValueError(err)
    if action not in ACTIONS_CHOICE:
        raise ValueError(f"action = {action!r}: must be argmax or sample")
    if links not in LINKS_CHOICE:
        raise ValueError(f"links = {links!r}: must be threshold or sample")
    out.mkdir(parents=True, exist_ok=True)
    net.eval()
    E = net.enc_dim
    b, k = 3, 5
    flat = torch.from_numpy(sample_features()[:b])
    enc_path, act_path = out / "encoder.onnx", out / "actor.onnx"
    _export(EncoderGraph(net), (flat,), enc_path, ENCODER_IN, ENCODER_OUT,
            {n: {0: "batch"} for n in ENCODER_IN + ENCODER_OUT})
    with torch.no_grad():
        encoding = EncoderGraph(net)(flat)[2]
    inputs = (encoding, torch.zeros(b, k, OBS_LEN), torch.zeros(b, k, MSG_DIM), torch.ones(b, k))
    dyn = {"encoding": {0: "batch"}, "nbr_features": {0: "batch", 1: "k"}, "messages": {0: "batch", 1: "k"},
           "msg_mask": {0: "batch", 1: "k"}, "logits": {0: "batch"}}
    _export(ActorGraph(net), inputs, act_path, ACTOR_IN, ACTOR_OUT, dyn)
    meta = {"murmur.contract": CONTRACT, "murmur.flat_len": FLAT_LEN, "murmur.encoding_dim": E,
            "murmur.msg_dim": MSG_DIM, "murmur.max_neighbors": MAX_NEIGHBORS, "murmur.num_actions": NUM_ACTIONS,
            "murmur.link_threshold": link_threshold, "murmur.model": name}
    if shield_margin is not None:
        meta["murmur.shield_margin"] = shield_margin
    meta["murmur.action"] = action
    meta["murmur.links"] = links
    for p in (enc_path, act_path):
        _set_metadata(p, meta)
    worst = check(net, enc_path, act_path)
    write_fixture(net, out / "torch_fixture.json")
    info = dict(name=name, contract=CONTRACT, opset=OPSET, encoding_dim=E, size=net.size.to_dict(),
                parameters=param_count(net), link_threshold=link_threshold, shield_margin=shield_margin,
                action=action, links=links,
                check_max_abs_diff=worst,
                exported_utc=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
                sha256={p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (enc_path, act_path)},
                **(provenance or {}))
    (out / "model.json").write_text(json.dumps(info, indent=2) + "\n")
    (out / "MODEL.md").write_text(model_card(info) + evaluation)
    return info


def rewrite_card(out: Path, evaluation: str) -> dict:
    """Writes out/MODEL.md again from out/model.json plus `evaluation`, without exporting: the
    release step adds the evaluation of exactly these files. Refuses when either graph is not
    the one model.json describes (its sha256), so a card never reports on other weights."""
    meta = out / "model.json"
    if not meta.is_file():
        raise ValueError(f"{meta}: no such file (export the checkpoint first)")
    info = json.loads(meta.read_text())
    for g, want in info["sha256"].items():
        f = out / g
        got = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else "missing"
        if got != want:
            raise ValueError(f"{f}: sha256 {got[:12]}, model.json says {want[:12]}: not the exported graph")
    (out / "MODEL.md").write_text(model_card(info) + evaluation)
    return info


def group_list(spec: str) -> str:
    """--groups as prose: "4 agents on free / sparse; 8 agents on crossing"."""
    return "; ".join(str(g) for g in runs.parse_groups(spec)) if spec else ""


def reward_weights(args: dict) -> str:
    """The reward weights a run set apart from eq. (6), as prose ("" when it used the paper's)."""
    names = (("proximity_scale", "r_prox"), ("action_scale", "r_a"), ("collision_scale", "r_coll"), ("comm_scale", "r_c"))
    parts = [f"{term} × {args[k]:g}" for k, term in names if args.get(k, 1.0) != 1.0]
    if args.get("detour_scale", 0.0) > 0:
        parts.append(f"a detour cost × {args['detour_scale']:g} (not in eq. (6))")
    return f"; weighted apart from the paper: {', '.join(parts)} (`RewardWeights` says why)" if parts else ""


def kl_schedule(args: dict) -> str:
    """How the KL weight moved: constant when its decay is longer than the run could be."""
    steps = args.get("kl_steps", 0)
    if steps >= args.get("total_steps", math.inf):
        return "constant"
    return f"decaying linearly to 0 over {steps:,.0f} agent-steps"


def phases_table(phases: list[dict]) -> str:
    """Agent-steps and hours per training phase, as a Markdown table."""
    rows = "\n".join(f"| {i + 1} | {ph['method']} | `{ph['run']}` | {ph['update']} | {ph['steps_added']:,.0f} | "
                     f"{ph['hours_added']:.1f} |" for i, ph in enumerate(phases))
    return ("| phase | method | run | last update | agent-steps added | hours added |\n"
            "|---:|---|---|---:|---:|---:|\n" + rows)


DAGGER_HEADING = "## Training (models/train/imitate.py): DAgger from a teacher, not the paper's GA3C"


def teacher_words(args: dict) -> str:
    """The card's description of the teacher imitate.py ran (its --teacher)."""
    d = args.get("switch_distance", 1.0)
    if args.get("teacher", "teacher") == "teacher-cw":
        return (f"`--policy teacher-cw`: ORCA within {d} m of an obstacle, elsewhere ORCA whose preferred velocity "
                "leans clockwise (5°, 45° while stalled), its command as a distribution over the neighbouring "
                "speeds × turns whose mean is the command")
    if args.get("teacher") == "teacher-orca":
        return (f"`--policy teacher-orca`: ORCA within {d} m of an obstacle and wherever it makes progress, "
                "GA3C-CADRL elsewhere, always over the 27 actions")
    return (f"`murmur_agent::teacher`: the published GA3C-CADRL checkpoint in open space, ORCA within {d} m of an "
            "obstacle, always over the 27 actions; GA3C-CADRL is uncertain, mean entropy about 1 nat in crowds")


def dagger_section(args: dict, heading: str = DAGGER_HEADING) -> str:
    """The DAgger paragraph, from imitate.py's arguments, under `heading`."""
    groups = group_list(args.get("groups", ""))
    return f"""{heading}
A deviation from the paper, which trained GA3C from scratch on a GPU: PPO from scratch on this
2-core machine reached circles of 16 agents at most (the previous model), so this one imitates a
teacher run in murmur's own world ({teacher_words(args)}; the
table that chose it is `models/train/teachers.md`). DAgger: every tick each agent executes the
teacher's {'move drawn from its distribution' if args.get('teacher_act') == 'sample' else 'action'} with probability beta (from {args.get('beta0', 1.0)}, times {args.get('beta_decay', 0.98)} per iteration), else
its own {'move drawn from its softmax' if args.get('student_act') == 'sample' else 'argmax'}{' (both behind the collision shield, margin ' + str(args['shield_margin']) + ' m)' if args.get('shield_margin', -1) >= 0 else ''}; every visited state is labelled with the teacher's distribution (soft
cross-entropy), and the last
{args.get('buffer_iters')} iterations form the aggregated data set. Messages of the previous tick are
recomputed in each minibatch as in PPO, so the imitation loss trains what to say; links are a
relaxed gate (log p_link added to the aggregator's attention score) with a cost of
{args.get('link_cost')} per unit of p_link, and the teacher needs nothing the student cannot see, so
the links closed (NCR 0): communication is not learned yet. Environments of several agent counts
in every iteration: {groups}; circles only at counts the evaluation never uses, all at seeds far
from 0..9 and 100..104. Hyper-parameters: `args` in `checkpoint.pt`."""


def training_section(tr: dict) -> str:
    """The card's account of how the weights were trained: DAgger (imitate.py), PPO (train.py),
    or PPO fine-tuning a DAgger warm start, read from the checkpoint's own arguments and those
    of the runs it was forked from (`lineage`)."""
    args = tr.get("args", {})
    phases = tr.get("lineage", [])
    warm = next((ph for ph in phases if is_dagger(ph["args"])), None)
    if is_dagger(args):
        return dagger_section(args)
    if warm is not None:
        channels = args.get("channels") or "ideal"
        head = dagger_section(warm["args"], "## Training: DAgger warm start (models/train/imitate.py), then PPO "
                                            "(models/train/train.py)")
        return head + f"""

Then PPO on eq. (6) (`murmur_world::reward`, n_c = links requested{reward_weights(args)}) from that warm start:
parameter sharing over all agents, factored action (27-way move + one Bernoulli link per valid
neighbour), a critic warm-up of {args.get('critic_warmup')} updates that trains only the critic, and a
KL(warm start || policy) term on the move of weight {args.get('kl_coef')}, {kl_schedule(args)}; lr {args.get('lr')}, entropy weight {args.get('ent_coef')}, {args.get('rollout')} ticks
per rollout, {args.get('epochs')} epochs.{shield_training(args)} Environments, all in every update: {group_list(args.get('groups', ''))};
channels: {channels}. The policy gradient trains what to say through the receivers' moves; the
critic hears every neighbour's recorded message.

Phases (`lineage` in model.json):

{phases_table(phases)}"""
    curriculum = " → ".join(args.get("stage_agents", "2,4,8").split(","))
    maps = " / ".join(args.get("scenarios", "free,intersection,narrow,sparse").split(","))
    return f"""## Training (models/train/train.py)
PPO with parameter sharing over all agents (why not GA3C: synchronous batched rollouts from the
vectorised Rust simulator on one CPU process, stable clipped updates with the factored action;
GA3C's asynchronous GPU queues buy nothing on 2 CPU cores). Factored action: 27-way move + one
Bernoulli link per valid neighbour, log-probabilities summed. Messages of the previous tick,
recomputed inside each minibatch (minibatch = whole environments × whole rollout) so gradients
reach the message head through the neighbours' actions. Critic: encoding + aggregator over all
neighbours' previous-tick messages (same weights). Reward eq. (6) from `murmur_world::reward`
with n_c = links requested. Collision/arrival terminal, time-out bootstrapped. Curriculum {curriculum}
agents on {maps}. Hyper-parameters: `args` in the checkpoint and
the run directory's `args.json`."""


def where_trained(tr: dict) -> str:
    """"groups of 4-50 agents" for a run with --groups (DAgger or PPO: no curriculum), else the
    curriculum stage and its agent count."""
    groups = tr.get("args", {}).get("groups", "")
    counts = sorted(g.agents for g in runs.parse_groups(groups)) if groups else []
    if counts:
        return f"groups of {counts[0]}-{counts[-1]} agents" if len(counts) > 1 else f"groups of {counts[0]} agents"
    return f"curriculum stage {tr.get('stage')} ({tr.get('agents')} agents)"


def shield_training(args: dict) -> str:
    """The card's sentence on a PPO phase trained behind the shield (train.py --shield-margin)."""
    m = args.get("shield_margin", -1.0)
    if m is None or m < 0:
        return ""
    p = args.get("shield_penalty", 0.0) or 0.0
    cost = (f"; a replaced move cost {p} (shaping outside eq. (6)), so that the policy learns to need the shield less"
            if p > 0 else "")
    return (f" This phase trained **behind the collision shield** (margin {m} m, `murmur_agent::shield`, in "
            "`murmur_sim.BatchEnv`): every sampled move passed it before the world applied it, and PPO learned from "
            f"the sampled move, so the shield was part of the dynamics, as at deployment{cost}.")


def shield_meta(i: dict) -> str:
    m = i.get("shield_margin")
    return "" if m is None else (f", `murmur.shield_margin={m}` (optional, absent = no shield; the loader reads the "
                                 "encoder's)")


def shield_step(i: dict) -> str:
    m = i.get("shield_margin")
    if m is None:
        return ""
    return (f" **through the collision shield** (`murmur_agent::shield`, margin {m} m; a deviation from the "
            "paper, which acts on the argmax alone). Keep the argmax if, one tick on "
            "(`murmur_protocol::unicycle`), it leaves more than the margin between the robots' edges, against "
            "every observed neighbour both where it is and where its observed velocity takes it; else take the "
            "best-scored action that does; else the one that keeps the most clearance "
            "(`--policy learned-unshielded` runs the bare argmax)")


def action_step(i: dict) -> str:
    """The card's words for how deployment picks the move (model.json's `action`)."""
    if i.get("action", "argmax") == "sample":
        return ("deployment **draws** the move from Categorical(softmax(logits)), with u = "
                "`learned::draw(agent_id, tick)` (SplitMix64, so runs repeat; `--policy learned-greedy` takes the "
                "argmax instead), and passes it")
    return "deterministic deployment takes argmax"


def shield_code(i: dict) -> str:
    m = i.get("shield_margin")
    drawn = i.get("action", "argmax") == "sample"
    if m is None:
        return "ACTIONS[sample(logits, draw(id, t))]" if drawn else "ACTIONS[argmax(logits)]"
    if drawn:
        return (f"ACTIONS[shield::choose_from(&obs, &logits, sample(logits, draw(id, t)), {m}).index]"
                f"  // the draw unless it closes within {m} m")
    return f"ACTIONS[shield::choose(&obs, &logits, {m}).index]            // argmax unless it closes within {m} m"


def model_card(i: dict) -> str:
    E = i["encoding_dim"]
    s = i["size"]
    tr = i.get("training", {})
    if tr:
        train_line = (f"checkpoint `{tr.get('checkpoint')}`: update {tr.get('update')}, {tr.get('agent_steps'):,} agent-steps, "
                      f"{tr.get('wall_h', 0):.1f} h, {where_trained(tr)}; rolling "
                      f"SR {tr.get('sr', float('nan')):.2f}, CR {tr.get('cr', float('nan')):.2f}, "
                      f"TR {tr.get('tr', float('nan')):.2f}, NCR {tr.get('ncr', float('nan')):.2f} over the last "
                      f"{tr.get('window_episodes')} training episodes (stochastic policy, training maps).")
    else:
        train_line = "untrained weights (export smoke test)."
    diffs = ", ".join(f"{k} {v:.1e}" for k, v in i["check_max_abs_diff"].items())
    return f"""# {i['name']} — learned selective communication (paper §IV), ONNX

Contract `{i['contract']}`; exported {i['exported_utc']} UTC by `models/train/export.py`.
Training state: {train_line}

Network size `{s}` ({i['parameters']:,} parameters): ViT over 25 patches of 6×6 → d={s['d']},
{s['vit_blocks']} block(s), {s['vit_heads']} heads; neighbour self-attention d={s['d']} with
{s['nbr_heads']} heads (the paper's 10 does not divide 128: the paper size uses 8); message head 3 FC
→ 32 (tanh); link head 2 FC → 2-way softmax; aggregator 3 dense + self-attention
({s['agg_heads']} heads) over [null token, [s_obs_j, m_j]...]; actor 3 FC → 27 logits. Encoding
width E = 4 + 2·d = **{E}**. Input scaling is inside the graphs: feed the raw features.

## Files
| file | what |
|---|---|
| `encoder.onnx` | per-tick encoder of one agent's own observation |
| `actor.onnx` | the action head, after the message exchange |
| `model.json` | sizes, training provenance, ONNX-vs-torch check, sha256 of both graphs |
| `torch_fixture.json` | fixed inputs and PyTorch outputs; the Rust test `ort` vs torch reads it |
| `selection.md` | which checkpoint and link threshold, chosen how (`scripts/select_model.sh`; release step) |
| `fig5.png` | NCR heatmap of `murmur eval --suite fig5` (release step) |
| `training.png` | training curves of the run lineage (`models/train/plot.py`; release step) |
| `checkpoint.pt` | the training checkpoint behind these graphs: weights, optimiser, counters, arguments; resume or fork from it on a fresh clone (release step) |

Files marked "release step" are added beside the export by `scripts/release_model.sh`; a bare
export has the first four.

Both: ONNX opset {i['opset']} (legacy TorchScript exporter), all tensors **float32**, batch axis
dynamic (`batch`), neighbour axis of the actor dynamic (`k`). Metadata props on both graphs:
`murmur.contract={i['contract']}`, `murmur.encoding_dim={E}`, `murmur.flat_len=1167`,
`murmur.msg_dim=32`, `murmur.max_neighbors=32`, `murmur.num_actions=27`,
`murmur.link_threshold={i['link_threshold']}`{shield_meta(i)}, `murmur.action={i.get('action', 'argmax')}`
(optional, absent = argmax), `murmur.links={i.get('links', 'threshold')}` (optional, absent = threshold:
ask the neighbours whose p_link exceeds the threshold; `sample`: ask each with probability p_link, a
draw fixed by agent id, tick and neighbour id) — check them at load time.
Checked with onnxruntime 1.31.1 against PyTorch on fixed inputs (real simulator features and random
ones, several batch sizes incl. 1, K = 1/3/7/32): max |diff| {diffs} (limit {TOL:g}).

## encoder.onnx
| | name | shape | meaning |
|---|---|---|---|
| in | `features` | [B, 1167] | `murmur_agent::Features::write_flat` of the agent's Observation, unchanged: ego 4, ego token 7, 32 neighbour rows × 7 (nearest first, zero padded), mask 32 (1.0 = valid row), occupancy 900 |
| out | `message` | [B, 32] | m_i(t): this agent's message of this tick, in (−1, 1). Keep it and serve it from tick t+1 on (MsgReply.message) |
| out | `link_prob` | [B, 32] | p_link per neighbour **slot** k = the k-th neighbour of the Observation (same order as `Observation.neighbors` / `Features.neighbor_ids`); exactly 0 on padding slots (k ≥ neighbor_count) |
| out | `encoding` | [B, {E}] | observed-state encoding [s_ego scaled, e_obs, e_occ]; pass to the actor unchanged |

## actor.onnx
| | name | shape | meaning |
|---|---|---|---|
| in | `encoding` | [B, {E}] | the encoder's `encoding` of this tick |
| in | `nbr_features` | [B, K, 7] | for each received message, the 7-float neighbour row of the *receiver's* features for that sender, i.e. `features[11 + 7·k .. 18 + 7·k]` where k is the sender's slot (raw, unscaled) |
| in | `messages` | [B, K, 32] | the senders' messages m_j(t−1) (MsgReply.message), row-aligned with `nbr_features` |
| in | `msg_mask` | [B, K] | 1.0 = use this row, 0.0 = ignore it (no reply, `valid == 0`, padding). Rows with 0 have no effect at all |
| out | `logits` | [B, 27] | unnormalised scores over `murmur_protocol::ACTIONS` (index = 9·speed_index + turn_index; speed = speed_factor · v_pref) |

Order of the K rows does not matter (the aggregator is permutation invariant); K may differ per
call (1..=32 checked). **K = 0 is not supported** (onnxruntime's MatMul refuses the empty axis):
with nothing received pass K = 1 with mask 0 — any K with an all-zero mask gives exactly the same
"no message" logits. Padding rows (mask 0) may hold anything.

## Per tick, per agent (what training did)
1. `features` ← Features of Observation(t); run the encoder (batch 1).
2. Own message m_i(t) ← `message`; serve it to requests from t+1 on. Training computed the
   message every tick for **every** agent, also agents already arrived or collided, so keep
   running the encoder for finished agents (they keep serving) if you can.
3. Links (selective): request slot k iff `link_prob[k] > {i['link_threshold']}` (training sampled a
   Bernoulli(p_link) per valid slot, whose mode is p > 0.5; a threshold other than 0.5 was
   chosen on selection seeds apart from the evaluation's, see Evaluation). Broadcast: every
   valid slot; none: no slot. The reward's communication term counted every request made, answered or not.
4. Requests carry tick t; replies are m_j(t−1) (the previous tick's message, architecture §2). At the
   first tick of an episode nobody has a message yet (`valid == 0`) → mask 0, as in training.
5. Actor with the rows of the replies that arrived valid → `logits`; {action_step(i)}{shield_step(i)}.
   Training sampled Categorical(softmax(logits)).
6. Finished agents (status ≠ active) do not act.

```text
flat      = Features::from_observation(&obs)?.to_flat()                 // [1167]
(m_i, p, enc) = encoder(features = flat[1, 1167])
serve m_i from tick t+1 on
links     = [k for k in 0..obs.neighbor_count if p[k] > {i['link_threshold']}]           // selective
replies   = request(links, tick t)                                      // m_j(t-1), may be invalid
rows      = [(flat[11+7k .. 18+7k], r.message) for each valid reply r from slot k]
K         = max(1, rows.len()); pad with (zeros, zeros, mask 0)
logits    = actor(enc, nbr_features[1,K,7], messages[1,K,32], msg_mask[1,K])
action    = {shield_code(i)}
```

{training_section(tr)}
"""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", help="a .pt checkpoint of train.py")
    p.add_argument("--run", help="run name: uses ~/.cache/murmur/train/RUN/latest.pt")
    p.add_argument("--run-dir", help="run directory: uses RUN_DIR/latest.pt")
    p.add_argument("--out", required=True, help="output directory (e.g. models/selcomm_small)")
    p.add_argument("--name", help="model name (default: the output directory's name)")
    p.add_argument("--untrained", choices=["small", "paper"], help="export fresh weights of this size (tests)")
    p.add_argument("--evaluation", nargs="*", default=[], metavar="MD",
                   help="Markdown files (e.g. murmur eval's results.md, a written summary) appended to MODEL.md "
                        "under '## Evaluation', in order")
    p.add_argument("--card-only", action="store_true",
                   help="do not export: write OUT/MODEL.md again from OUT/model.json and --evaluation, after "
                        "checking that both graphs are the ones model.json lists")
    p.add_argument("--link-threshold", type=float, default=None,
                   help="deployment links slot k iff link_prob[k] > this (written to the metadata; default: "
                        "0.5, the mode of training's Bernoulli); choose it on seeds apart from the evaluation's")
    p.add_argument("--shield-margin", type=float, default=None,
                   help="metres: deployment passes the argmax through the one-step collision shield with this "
                        "clearance margin (murmur_agent::shield; written to the encoder's metadata); default: no "
                        "shield. Choose it on seeds apart from the evaluation's")
    p.add_argument("--action", choices=ACTIONS_CHOICE, default=None,
                   help="how `--policy learned` picks the move (written to the metadata as murmur.action): argmax "
                        "(default) or sample, a draw from softmax(logits) fixed by agent id and tick")
    p.add_argument("--links", choices=LINKS_CHOICE, default=None,
                   help="how `--policy learned` picks whom to ask (murmur.links): threshold (default; "
                        "--link-threshold) or sample, each neighbour asked with its p_link as in training's "
                        "Bernoulli links, the draw fixed by agent id, tick and neighbour id")
    p.add_argument("--record-ancestry", action="store_true",
                   help="first write the checkpoint's lineage into it (state.ancestry), so that it names its "
                        "phases where its parents' files are gone (release_model.sh, on the shipped copy)")
    a = p.parse_args(argv)
    if a.record_ancestry and not a.checkpoint:
        sys.exit("export: --record-ancestry writes into the file of --checkpoint; give one")
    if a.card_only:
        given = [f for f, v in (("--checkpoint", a.checkpoint), ("--run", a.run), ("--run-dir", a.run_dir),
                                ("--untrained", a.untrained), ("--name", a.name),
                                ("--link-threshold", a.link_threshold), ("--shield-margin", a.shield_margin),
                                ("--action", a.action), ("--links", a.links))
                 if v is not None]
        if given:
            sys.exit(f"export: --card-only: {', '.join(given)} would change the export; the card "
                     "takes everything from model.json")
    if a.link_threshold is None:
        a.link_threshold = LINK_THRESHOLD
    if err := threshold_error(a.link_threshold):  # before loading anything
        sys.exit(f"export: --link-threshold: {err}")
    if err := shield_error(a.shield_margin):
        sys.exit(f"export: --shield-margin: {err}")
    a.action = a.action or "argmax"
    a.links = a.links or "threshold"
    evaluation = ""
    if a.evaluation:
        parts = []
        for f in a.evaluation:
            fp = Path(f)
            if not fp.is_file():
                sys.exit(f"export: --evaluation {f}: no such file")
            parts.append(fp.read_text().rstrip() + "\n")
        evaluation = "\n## Evaluation\n\n" + "\n".join(parts)
    out = Path(a.out)
    if a.card_only:
        try:
            info = rewrite_card(out, evaluation)
        except ValueError as e:
            sys.exit(f"export: --card-only: {e}")
        print(f"wrote {out / 'MODEL.md'} for {info['name']} (graphs unchanged)")
        return
    torch.set_num_threads(1)
    name = a.name or out.resolve().name
    if a.untrained:
        from network import SIZES

        torch.manual_seed(0)
        info = export(Net(SIZES[a.untrained]), out, name, evaluation=evaluation, link_threshold=a.link_threshold,
                      shield_margin=a.shield_margin, action=a.action, links=a.links)
    else:
        if a.checkpoint:
            ck_path = Path(a.checkpoint)
        else:
            ck_path = runs.run_dir(a.run or "small", a.run_dir) / "latest.pt"
        if not ck_path.exists():
            sys.exit(f"export: no checkpoint at {ck_path}")
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        if a.record_ancestry:
            phases = record_ancestry(ck_path, ck)
            print(f"recorded in {ck_path}: {len(phases)} earlier phase(s) "
                  f"{', '.join(ph['run'] or '?' for ph in phases) or '(none)'}")
        net = net_of(ck)
        stw = ck.get("window", [])
        agents_n = sum(e["agents"] for e in stw) or 1
        bc = sum(e["broadcast"] for e in stw)
        st = ck["state"]
        prov = dict(training=dict(
            checkpoint=str(ck_path), update=st["update"], agent_steps=st["global_step"], wall_h=st["wall"] / 3600,
            stage=st["stage"], agents=[int(x) for x in ck["args"]["stage_agents"].split(",")][st["stage"]],
            window_episodes=len(stw),
            sr=sum(e["arrived"] for e in stw) / agents_n, cr=sum(e["collided"] for e in stw) / agents_n,
            tr=sum(e["timed_out"] for e in stw) / agents_n,
            ncr=sum(e["requests"] for e in stw) / bc if bc else float("nan"),
            args=ck["args"], lineage=lineage(ck_path, ck)))
        info = export(net, out, name, prov, evaluation, link_threshold=a.link_threshold,
                      shield_margin=a.shield_margin, action=a.action, links=a.links)
    print(f"exported {name} to {out}: encoding_dim {info['encoding_dim']}, check {info['check_max_abs_diff']}")


if __name__ == "__main__":
    main()
