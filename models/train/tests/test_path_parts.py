"""path_parts.py's figures on paths and actions built by hand."""
import numpy as np

from path_parts import parts, smoothed_length


def test_a_straight_path_keeps_its_length():
    path = np.stack([np.linspace(0, 10, 101), np.linspace(0, 5, 101)], 1)
    for w in (1, 5, 11, 21):
        assert abs(smoothed_length(path, w) - np.hypot(10, 5)) < 1e-9


def test_smoothing_removes_a_zig_zag():
    x = np.linspace(0, 10, 101)
    zig = np.stack([x, 0.1 * (-1.0) ** np.arange(101)], 1)
    raw = np.linalg.norm(np.diff(zig, axis=0), axis=-1).sum()
    assert raw > 10.5
    assert smoothed_length(zig, 1) == raw
    # What is left is the line and the two joins to the true end points (0.1 m off it).
    assert abs(smoothed_length(zig, 11) - 10.0) < 0.25


def test_parts_counts_speeds_turns_and_reversals():
    # One agent, 4 ticks: left pi/6 at full speed, right pi/6 at full speed, straight at half
    # speed, standing still; actions are speed * 9 + turn index.
    acts = np.array([[2 * 9 + 8], [2 * 9 + 0], [1 * 9 + 4], [0 * 9 + 4]])
    active = np.ones((4, 1), dtype=bool)
    pos = np.array([[[0.0, 0.0]], [[1.0, 0.0]], [[2.0, 0.0]], [[2.5, 0.0]], [[2.5, 0.0]]])
    goal = np.array([[2.5, 0.0]])
    r = parts(pos, acts, active, goal)
    assert r["path_ratio"] == 1.0
    assert r["speed_share"] == [0.25, 0.25, 0.5]
    assert abs(r["turning_share"] - 2 / 3) < 1e-12
    assert abs(r["mean_abs_turn"] - (2 * np.pi / 6) / 3) < 1e-12
    assert r["reversals_per_tick"] == 0.25
