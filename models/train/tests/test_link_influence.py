"""The link head's influence label (train.py --link-influence): which slot is labelled, what
the total variation measures, and that the loss pulls p_link toward the label."""

import torch
import torch.nn.functional as F

import train
from network import MSG_DIM, OBS_LEN, SIZES, Net


def test_slots_only_from_deliverable_rows_and_slots():
    base = torch.tensor([[False, True, False], [False, False, False], [True, False, True]])
    torch.manual_seed(0)
    for _ in range(20):
        rows, slots = train.influence_slots(base)
        assert rows.tolist() == [0, 2]
        assert slots[0].item() == 1
        assert slots[1].item() in (0, 2)
    rows, slots = train.influence_slots(torch.zeros(2, 3, dtype=torch.bool))
    assert rows.numel() == 0 and slots.numel() == 0


def test_several_slots_per_row_without_repeats():
    base = torch.tensor([[True, True, False, True], [False, True, False, False]])
    for _ in range(20):
        rows, slots = train.influence_slots(base, 2)
        pairs = sorted(zip(rows.tolist(), slots.tolist()))
        assert [r for r, _ in pairs] == [0, 0, 1]
        assert pairs[2] == (1, 1)
        assert pairs[0][1] != pairs[1][1] and {pairs[0][1], pairs[1][1]} <= {0, 1, 3}
    rows, slots = train.influence_slots(base, 9)  # more than a row has: all of them
    assert sorted(zip(rows.tolist(), slots.tolist())) == [(0, 0), (0, 1), (0, 3), (1, 1)]


def test_total_variation_exact():
    a = torch.tensor([[0.0, 0.0], [10.0, -10.0], [0.0, 0.0]])
    b = torch.tensor([[0.0, 0.0], [-10.0, 10.0], [0.0, 1.0]])
    tv = train.total_variation(a, b)
    assert tv[0].item() == 0.0
    assert abs(tv[1].item() - 1.0) < 1e-6
    p = torch.sigmoid(torch.tensor(1.0)).item()  # softmax([0, 1])[1]
    assert abs(tv[2].item() - (p - 0.5)) < 1e-6


def batch(m=6, k=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    net = Net(SIZES["small"])
    E = 2 * SIZES["small"].d + 4
    enc = torch.randn(m, E, generator=g)
    nbr = torch.randn(m, k, OBS_LEN, generator=g)
    heard = 3 * torch.randn(m, k, MSG_DIM, generator=g)
    base = torch.ones(m, k, dtype=torch.bool)
    sent = torch.rand(m, k, generator=g) < 0.5
    logits = torch.zeros(m, k, 2, requires_grad=True)
    return net, enc, nbr, heard, sent, base, logits


def test_threshold_decides_the_label_and_the_gradient_follows_it():
    net, enc, nbr, heard, sent, base, logits = batch()
    # Every message moves the distribution by more than 0 and by less than 1: all 'ask', then none.
    loss, ask, tv = train.influence_loss(net, enc, nbr, heard, sent, base, F.log_softmax(logits, -1), 0.0)
    assert ask == 1.0 and 0.0 < tv < 1.0
    loss.backward()
    g = logits.grad
    # Descending the loss raises p_link (node 1) on the labelled slots: one slot per row.
    assert ((g[..., 1] < 0).sum(1) == 1).all() and (g[..., 1] <= 0).all()
    logits.grad = None
    loss, ask, _ = train.influence_loss(net, enc, nbr, heard, sent, base, F.log_softmax(logits, -1), 0.999)
    assert ask == 0.0
    loss.backward()
    assert ((logits.grad[..., 0] < 0).sum(1) == 1).all()


def test_no_deliverable_slot_is_no_loss():
    net, enc, nbr, heard, sent, base, logits = batch()
    loss, ask, tv = train.influence_loss(net, enc, nbr, heard, sent, torch.zeros_like(base),
                                         F.log_softmax(logits, -1), 0.05)
    assert loss.item() == 0.0 and ask != ask and tv != tv
