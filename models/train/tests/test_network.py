"""Network properties the training and the ONNX contract rely on."""

import numpy as np
import torch

import murmur_sim
from network import FLAT_MASK, FLAT_NEIGHBORS, SIZES, Net


def features(seed=0, scen="sparse", agents=8, steps=4):
    env = murmur_sim.BatchEnv([scen], n_envs=2, agents=agents, seed=seed)
    o = env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        o = env.step(rng.integers(9, 27, env.n_rows).astype(np.int64), np.zeros(env.n_rows, dtype=np.int64))
    return torch.from_numpy(o["features"]), o


def test_sizes_and_heads():
    assert SIZES["paper"].d == 128 and SIZES["paper"].vit_blocks == 2 and SIZES["paper"].vit_heads == 16
    assert SIZES["paper"].d % SIZES["paper"].nbr_heads == 0
    for name in SIZES:
        net = Net(SIZES[name])
        flat, _ = features()
        enc, msg, ll, nbr, mask = net.encode(flat)
        assert enc.shape == (flat.shape[0], 4 + 2 * SIZES[name].d) and msg.shape == (flat.shape[0], 32)
        assert ll.shape == (flat.shape[0], 32, 2)


def test_padding_truncation_and_empty_crop_shortcut_are_exact():
    torch.manual_seed(0)
    net = Net(SIZES["small"]).eval()
    flat, o = features()
    k = int(o["nbr_count"].max())
    with torch.no_grad():
        full = net.encode(flat)
        trunc = net.encode(flat, k, skip_empty=True)
        # garbage in padding rows changes nothing
        junk = flat.clone()
        pad = junk[:, FLAT_NEIGHBORS:FLAT_MASK].reshape(-1, 32, 7)
        pad[:, k:] = 123.0
        junked = net.encode(junk)
    for a, b in zip(full[:2], trunc[:2]):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(full[2][:, :k], trunc[2], atol=1e-5, rtol=1e-5)
    for a, b in zip(full[:3], junked[:3]):
        torch.testing.assert_close(a[:, :k] if a.dim() == 3 else a, b[:, :k] if b.dim() == 3 else b, atol=1e-5, rtol=1e-5)


def test_aggregator_ignores_masked_rows_and_order():
    torch.manual_seed(1)
    net = Net(SIZES["small"]).eval()
    flat, _ = features()
    with torch.no_grad():
        enc, msg, _, nbr, mask = net.encode(flat)
        b = flat.shape[0]
        nb, m = nbr[:, :5], torch.randn(b, 5, 32)
        mm = torch.tensor([[1.0, 0.0, 1.0, 1.0, 0.0]]).expand(b, -1)
        base = net.actor_logits(enc, nb, m, mm)
        perm = [3, 1, 0, 4, 2]
        permuted = net.actor_logits(enc, nb[:, perm], m[:, perm], mm[:, perm])
        m2 = m.clone()
        m2[:, 1] = 99.0
        masked_changed = net.actor_logits(enc, nb, m2, mm)
        none1 = net.actor_logits(enc, nb[:, :1], m[:, :1], torch.zeros(b, 1))
        none5 = net.actor_logits(enc, nb, m, torch.zeros(b, 5))
    torch.testing.assert_close(base, permuted, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(base, masked_changed, atol=0, rtol=0)
    torch.testing.assert_close(none1, none5, atol=0, rtol=0)


def test_block_first_is_the_first_token_of_the_full_block():
    torch.manual_seed(3)
    net = Net(SIZES["small"]).eval()
    x = torch.randn(6, 9, net.size.d)
    valid = (torch.rand(6, 9) > 0.4).float()
    valid[:, 0] = 1.0
    bias = torch.randn(6, 9)
    with torch.no_grad():
        for v, b in ((None, None), (valid, None), (valid, bias)):
            torch.testing.assert_close(net.agg_block.first(x, v, b), net.agg_block(x, v, b)[:, 0],
                                       atol=1e-5, rtol=1e-5)


def test_split_link_head_is_the_link_mlp_on_the_concatenation():
    torch.manual_seed(5)
    net = Net(SIZES["small"]).eval()
    h_nbr, e_occ = torch.randn(4, 6, net.size.d), torch.randn(4, net.size.d)
    with torch.no_grad():
        whole = net.link(torch.cat([h_nbr, e_occ.unsqueeze(1).expand(-1, 6, -1)], dim=2))
        torch.testing.assert_close(net.link_logits(h_nbr, e_occ), whole, atol=1e-6, rtol=1e-5)


def test_skip_silent_rows_changes_nothing():
    torch.manual_seed(4)
    net = Net(SIZES["small"]).eval()
    flat, _ = features()
    b = flat.shape[0]
    with torch.no_grad():
        enc, _, _, nbr, _ = net.encode(flat)
        nb, m = nbr[:, :5], torch.randn(b, 5, 32)
        mm = (torch.rand(b, 5) > 0.5).float()
        mm[: b // 2] = 0.0  # half the rows hear nobody
        bias = torch.randn(b, 5)
        for args in ((nb, m, mm), (nb, m, mm, bias), (nb, m, torch.zeros(b, 5))):
            torch.testing.assert_close(net.aggregate(*args, skip_silent=True), net.aggregate(*args),
                                       atol=1e-6, rtol=1e-5)


def test_policy_gradient_reaches_the_senders_message_head():
    torch.manual_seed(2)
    net = Net(SIZES["small"])
    flat, o = features()
    enc, msg, _, nbr, mask = net.encode(flat, 7)
    rows = torch.from_numpy(o["nbr_rows"][:, :7])
    m_nb = msg[rows.clamp(min=0)]
    logits = net.actor_logits(enc, nbr, m_nb, ((rows >= 0).float()))
    logits[:, 0].sum().backward()
    g = net.message[0][-1].weight.grad
    assert g is not None and float(g.abs().sum()) > 0
