"""train.ppo_loss encodes only the rows it reads (active rows, heard senders) and takes the KL
reference from the rollout: it must give the same loss as the straightforward computation over
the whole window, and the same gradients on the parts whose gradient it does not reroute."""

import copy

import torch
import torch.nn.functional as F

import murmur_sim
import train
from network import FLAT_LEN, MSG_DIM, SIZES, Net


def whole_window_loss(net, ref_net, R, envs, args, kl_coef):
    """The PPO loss as train.py computed it before pruning: every row of every tick encoded,
    masks instead of row selection, the reference evaluated here."""
    X, T = R["X"], R["REW"].shape[0]
    N, A = R["REW"].shape[1], R["agents"]
    rows = torch.arange(N).reshape(R["n_envs"], A)[envs].reshape(-1)
    n = rows.numel()
    lut = torch.full((N,), -1, dtype=torch.long)
    lut[rows] = torch.arange(n)
    k = int(R["KMAX"].max())
    enc, prev, link_logits, nbr, mask = train.encode_window(net, X[:, rows], k)
    nbk = R["NB"][:, rows, :k]
    local = torch.where(nbk >= 0, lut[nbk.clamp(min=0)], torch.zeros_like(nbk))
    tix = torch.arange(T)[:, None, None].expand_as(local)
    m_nb = prev[tix, local].reshape(T * n, k, MSG_DIM)
    base = ((nbk >= 0) & R["PREV_OK"][:, rows, None] & R["DELIV"][:, rows, :k]).reshape(T * n, k)
    links = R["LINKS"][:, rows, :k].reshape(T * n, k)
    act = R["ACTIVE"][:, rows].reshape(-1)
    sent = train.within_budget(links, R["BUDGET"][:, rows].reshape(-1)) & base
    logits = net.actor_logits(enc, nbr, m_nb, sent.float())
    values = net.value(enc, nbr, m_nb, base.float())
    dist = torch.distributions.Categorical(logits=logits)
    lp = F.log_softmax(link_logits, dim=-1)
    valid = (mask > 0) & act[:, None]
    newlogp = dist.log_prob(R["ACT"][:, rows].reshape(-1)) + (torch.where(links, lp[..., 1], lp[..., 0]) * valid).sum(1)
    link_ent = (-(lp.exp() * lp).sum(-1) * valid).sum(1)
    b_adv, b_ret = R["adv"][:, rows].reshape(-1), R["ret"][:, rows].reshape(-1)
    am = act.float()
    n_act = act.sum().clamp(min=1)
    mean = (b_adv * am).sum() / n_act
    std = (((b_adv - mean) ** 2 * am).sum() / n_act).sqrt()
    nadv = (b_adv - mean) / (std + 1e-8)
    ratio = (newlogp - R["LOGP"][:, rows].reshape(-1)).exp()
    pg = torch.max(-nadv * ratio, -nadv * ratio.clamp(1 - args.clip, 1 + args.clip))
    pg_loss = (pg * am).sum() / n_act
    v_loss = 0.5 * (((values - b_ret) ** 2) * am).sum() / n_act
    ent = (dist.entropy() * am).sum() / n_act
    lent = (link_ent * am).sum() / n_act
    with torch.no_grad():
        r_enc, _, _, r_nbr, _ = ref_net.encode(X[1:, rows].reshape(-1, FLAT_LEN), k)
        ref_lp = F.log_softmax(ref_net.actor_logits(r_enc, r_nbr, m_nb.detach(), sent.float()), dim=-1)
    ref_kl = (((ref_lp.exp() * (ref_lp - F.log_softmax(logits, dim=-1))).sum(-1)) * am).sum() / n_act
    loss = pg_loss - args.ent_coef * ent - args.link_ent_coef * lent + kl_coef * ref_kl + args.vf_coef * v_loss
    return dict(loss=loss, pg=pg_loss.item(), v=v_loss.item(), ent=ent.item(), lent=lent.item(), ref_kl=ref_kl.item())


def test_pruned_loss_equals_the_whole_window():
    torch.manual_seed(5)
    train.set_threads(1)
    net = Net(SIZES["small"])
    # a different reference, so that the KL term is not zero
    ref_net = Net(SIZES["small"]).requires_grad_(False)
    # short episodes: rows finish (collide, time out) and restart inside the window, and the
    # fresh network's links are open about half the time, so senders are heard
    env = murmur_sim.BatchEnv(["crossing", "sparse"], n_envs=2, agents=6, seed=123, max_ticks=9)
    g = train.new_group(env)
    train.rollout(net, g, 5)  # a window that starts mid-episode, with messages of the tick before
    R = train.rollout(net, g, 12, ref_net=ref_net)
    R["adv"], R["ret"] = train.gae(R, 0.99, 0.95)
    assert 0 < int(R["ACTIVE"].sum()) < R["ACTIVE"].numel(), "the window should hold finished rows"
    assert int(R["LINKS"].sum()) > 0, "the window should hold chosen links"
    args = train.Args()
    envs = torch.tensor([1, 0])
    pruned_net, full_net = net, copy.deepcopy(net)
    pruned = train.ppo_loss(pruned_net, R, envs, args, kl_coef=0.7, warmup=False)
    full = whole_window_loss(full_net, ref_net, R, envs, args, kl_coef=0.7)
    for key in ("pg", "v", "ent", "lent", "ref_kl"):
        assert abs(pruned[key] - full[key]) <= 1e-5 * max(1.0, abs(full[key])), (key, pruned[key], full[key])
    torch.testing.assert_close(pruned["loss"], full["loss"], atol=1e-5, rtol=1e-5)
    pruned["loss"].backward()
    full["loss"].backward()
    # The critic no longer sends gradient into the senders' message head; everything whose
    # gradient does not pass through the critic's messages must agree.
    for name, p in pruned_net.named_parameters():
        if name.startswith("message.") or name.startswith(("vit.", "nbr_", "ego_type")):
            continue
        q = dict(full_net.named_parameters())[name]
        torch.testing.assert_close(p.grad, q.grad, atol=2e-5, rtol=1e-4, msg=name)


def test_pruned_loss_handles_a_minibatch_with_no_active_row():
    torch.manual_seed(6)
    net = Net(SIZES["small"])
    env = murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, seed=7, max_ticks=4)
    g = train.new_group(env)
    R = train.rollout(net, g, 3)
    R["ACTIVE"][:] = False
    R["adv"], R["ret"] = train.gae(R, 0.99, 0.95)
    out = train.ppo_loss(net, R, torch.tensor([0]), train.Args(), kl_coef=0.0, warmup=False)
    assert out["loss"].item() == 0.0


def test_reopen_links_gives_every_valid_slot_the_prior():
    torch.manual_seed(7)
    net = Net(SIZES["small"])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net.link[-1].bias.data[:] = torch.tensor([5.0, -5.0])  # a closed head, as after imitation
    train.reopen_links(net, opt, 0.3)
    env = murmur_sim.BatchEnv(["crossing"], n_envs=1, agents=6, seed=3, max_ticks=20)
    obs = env.reset()
    with torch.no_grad():
        _, _, link_logits, _, mask = net.encode(torch.from_numpy(obs["features"]), 8)
    p = torch.softmax(link_logits, dim=-1)[..., 1][mask > 0]
    torch.testing.assert_close(p, torch.full_like(p, 0.3), atol=1e-6, rtol=0)
    assert train.args_error(train.Args(link_prior=1.0)).startswith("--link-prior = 1.0")
    assert "--init-from" in train.args_error(train.Args(link_prior=0.3))


def test_a_fork_starts_its_own_kl_decay_and_critic_warm_up(tmp_path):
    """A fork (--init-from) of a run whose KL term had ended gets the full KL weight and its
    warm-up again; a resume goes on where it stopped."""
    net = Net(SIZES["small"])
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    parent_state = dict(update=452, global_step=3_000_000, stage=0, stage_step=0, wall=1.0, episodes=9,
                        kl_from=1_000_000, ppo_from=100)
    ck = dict(net=net.state_dict(), opt=opt.state_dict(), state=dict(parent_state), window=[],
              torch_rng=torch.get_rng_state(), np_rng=None, py_rng=None)
    src = tmp_path / "parent_src.pt"
    torch.save(ck, src)
    args = train.Args(init_from=str(src), kl_coef=1.0, kl_steps=1e6, critic_warmup=10)
    st, _ = train.start_state(args, tmp_path, net, opt, src, torch.load(src, weights_only=False))
    kl, warm = train.schedule(args, st, opt)
    assert (kl, warm) == (1.0, True)
    # it records its parent: a copy, and that copy's phases (for a machine without the copy)
    assert st["parent"] == str(tmp_path / "parent.pt") and (tmp_path / "parent.pt").is_file()
    assert [(ph["method"], ph["update"], ph["agent_steps"]) for ph in st["ancestry"]] == [
        ("PPO (train.py)", 452, 3_000_000)]
    resumed = train.Args(resume=True, kl_coef=1.0, kl_steps=1e6, critic_warmup=10)
    ck["state"] = dict(parent_state)
    ck["np_rng"], ck["py_rng"] = __import__("numpy").random.get_state(), __import__("random").getstate()
    st, _ = train.start_state(resumed, tmp_path, net, opt, src, ck)
    kl, warm = train.schedule(resumed, st, opt)
    assert kl == 0.0 and not warm


def test_an_imitation_fork_records_its_parent_as_a_ppo_fork_does(tmp_path):
    """imitate.py --init-from used to start the counters at 0 and name no parent, so the model
    card's phase table began at the DAgger run and lost every phase before it."""
    import imitate

    net = Net(SIZES["small"])
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    ck = dict(net=net.state_dict(), opt=opt.state_dict(), window=[], args=dict(run_name="rlcw2"),
              state=dict(update=278, global_step=2_743_672, stage=0, stage_step=0, wall=1.0, episodes=9))
    src = tmp_path / "shipped.pt"
    torch.save(ck, src)
    run = tmp_path / "run"
    run.mkdir()
    args = imitate.Args(init_from=str(src))
    st, _ = imitate.start_state(args, run, net, opt, src, torch.load(src, weights_only=False))
    assert (st["update"], st["global_step"], st["phase"]) == (0, 0, "dagger")
    assert st["parent"] == str(run / "parent.pt") and (run / "parent.pt").is_file()
    assert [(ph["update"], ph["agent_steps"]) for ph in st["ancestry"]] == [(278, 2_743_672)]
    # A run without --init-from names none.
    st, _ = imitate.start_state(imitate.Args(), run, net, opt, None, None)
    assert "parent" not in st and "ancestry" not in st
