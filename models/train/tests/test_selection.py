"""scripts/select_model.sh's ranking: SR first, path ratio among the SR-tied."""

import math

import selection


def cand(n, sr, cr, path):
    rows = [dict(scenario="circle", agents=4, radius=0.5, sr=sr, cr=cr, ncr=0.0, path_ratio=path)]
    return selection.candidate(n, 0.5, f"/x/c{n}.pt", rows, dict(update=n))


def test_within_the_tolerance_the_shorter_path_wins():
    a, b, c = cand(0, 0.997, 0.002, 1.52), cand(1, 0.995, 0.003, 1.36), cand(2, 0.980, 0.0, 1.05)
    assert [x["candidate"] for x in selection.rank([a, b, c], 0.005)] == [1, 0, 2]
    # no tolerance: SR alone, then CR
    assert [x["candidate"] for x in selection.rank([a, b, c], 0.0)] == [0, 1, 2]


def test_a_candidate_that_solved_nothing_has_no_path_ratio_and_is_not_preferred():
    solved, none = cand(0, 0.0, 0.1, 1.2), cand(1, 0.0, 0.0, None)
    assert math.isnan(none["mean_path"])
    assert [x["candidate"] for x in selection.rank([none, solved], 0.005)] == [0, 1]


def test_the_table_names_the_winner(tmp_path):
    md = selection.table(selection.rank([cand(0, 1.0, 0.0, 1.3), cand(1, 1.0, 0.0, 1.1)], 0.005), "paper", 100, 5,
                         0.005)
    assert "| 1 | `x/c1.pt` | 1 |" in md
    assert md.rstrip().endswith("mean path ratio 1.100).")


def two_rows(n, srs, path):
    rows = [dict(scenario="circle", agents=a, radius=0.5, sr=sr, cr=1.0 - sr, ncr=0.0, path_ratio=path)
            for a, sr in zip((32, 50), srs)]
    return selection.candidate(n, 0.5, f"/x/c{n}.pt", rows, dict(update=n))


def test_a_tied_candidate_that_loses_a_row_leaves_the_tie():
    # b is tied with a on mean SR (0.985 vs 0.990) and shorter, but loses 0.02 on circle 32
    a, b = two_rows(0, (0.99, 0.99), 1.34), two_rows(1, (0.97, 1.00), 1.30)
    assert [x["candidate"] for x in selection.rank([a, b], 0.005)] == [1, 0]
    ranked = selection.rank([a, b], 0.005, 0.01)
    assert [x["candidate"] for x in ranked] == [0, 1]
    assert [x["row_loss"] for x in ranked] == [False, True]
    # a loss within the row tolerance keeps the tie, and the shorter path wins again
    c = two_rows(2, (0.98, 0.99), 1.30)
    assert [x["candidate"] for x in selection.rank([a, c], 0.005, 0.01)] == [2, 0]
    assert "*row*" in selection.table(ranked, "paper", 100, 10, 0.005, 0.01)


def test_the_row_rule_tells_thresholds_of_one_checkpoint_apart():
    a, b = two_rows(0, (0.99, 0.99), 1.34), two_rows(0, (0.97, 1.00), 1.30)
    b["threshold"] = 0.3
    ranked = selection.rank([b, a], 0.005, 0.01)
    assert [(x["threshold"], x["row_loss"]) for x in ranked] == [(0.5, False), (0.3, True)]


def test_against_an_incumbent_the_best_of_noise_is_not_the_yardstick():
    # Three candidates tied on mean SR; each loses 0.012 on some row against the best of the
    # others, so against the best tied row every one leaves the tie ...
    inc = two_rows(0, (0.994, 0.984), 1.342)
    a, b = two_rows(1, (0.982, 0.996), 1.334), two_rows(2, (0.994, 0.990), 1.338)
    assert all(x["row_loss"] for x in selection.rank([inc, a, b], 0.005, 0.01) if x["candidate"] != 2)
    # ... while against the incumbent only a loses a row (0.012 on circle 32); b is steady and
    # shorter, so it wins; the incumbent itself never leaves the tie.
    ranked = selection.rank([inc, a, b], 0.005, 0.01, incumbent="/x/c0.pt")
    assert [(x["candidate"], x["row_loss"]) for x in ranked] == [(2, False), (0, False), (1, True)]
    md = selection.table(ranked, "paper", 100, 10, 0.005, 0.01, "/x/c0.pt")
    assert "against the incumbent `c0.pt`" in md
