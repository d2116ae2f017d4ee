"""Training curves: a fork's curve continues its parent's up to the fork point only, and the PNG
is written whatever columns the runs have."""

import csv
import struct
from pathlib import Path

from plot import lineage_rows, write_curves

FIELDS = ["update", "agent_steps", "ep_return", "sr", "cr", "tr", "ncr", "pg_loss", "v_loss"]


def write(path, updates):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for u in updates:
            w.writerow(dict(update=u, agent_steps=100 * u, ep_return=0.1, sr=0.5, cr=0.2, tr=0.3, ncr=0.4,
                            pg_loss=0.0, v_loss=0.1))


def test_parent_is_cut_where_the_fork_begins(tmp_path):
    write(tmp_path / "parent.csv", range(1, 11))  # the parent went on to update 10
    write(tmp_path / "fork.csv", range(6, 9))  # forked from its checkpoint at update 5
    rows = lineage_rows([str(tmp_path / "parent.csv"), str(tmp_path / "fork.csv")])
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4, 5, 6, 7, 8]


def png_size(path):
    """(width, height) of a PNG file, after checking its signature and that IHDR comes first."""
    data = path.read_bytes()
    assert len(data) > 1000, f"{path}: {len(data)} bytes"
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_png_of_a_lineage_is_written(tmp_path):
    write(tmp_path / "a.csv", range(1, 4))
    write(tmp_path / "b.csv", range(3, 6))
    out = tmp_path / "c.png"
    write_curves([str(tmp_path / "a.csv"), str(tmp_path / "b.csv")], str(out), "x")
    assert png_size(out) == (1000, 700)


def test_png_of_a_single_row_and_of_columns_a_run_lacks(tmp_path):
    # an imitation run's CSV: no policy or value loss, a cross-entropy instead, one update so far
    with open(tmp_path / "dagger.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["update", "agent_steps", "sr", "ce_loss"])
        w.writeheader()
        w.writerow(dict(update=1, agent_steps=64, sr=0.5, ce_loss=2.1))
    out = tmp_path / "dagger.png"
    write_curves(str(tmp_path / "dagger.csv"), str(out))
    assert png_size(out) == (1000, 700)


def test_checkpoint_lineage_follows_parents_to_the_first_run(tmp_path):
    from plot import checkpoint_lineage

    cks = {
        "c/shipped.pt": dict(state=dict(update=1529, parent="b/parent.pt"), args=dict(run_name="c", run_dir=str(tmp_path / "c"))),
        "b/parent.pt": dict(state=dict(update=985), args=dict(run_name="b", run_dir=str(tmp_path / "b"))),
    }
    csvs, update = checkpoint_lineage("c/shipped.pt", load=cks.__getitem__, exists=cks.__contains__)
    assert csvs == [tmp_path / "b" / "train.csv", tmp_path / "c" / "train.csv"]
    assert update == 1529
    # the first run's files are gone (another machine): the curve starts at the fork
    del cks["b/parent.pt"]
    assert checkpoint_lineage("c/shipped.pt", load=cks.__getitem__, exists=cks.__contains__)[0] == [
        tmp_path / "c" / "train.csv"]


def test_checkpoint_lineage_refuses_a_loop():
    import pytest
    from plot import checkpoint_lineage

    cks = {"a": dict(state=dict(update=1, parent="b"), args=dict(run_name="a")),
           "b": dict(state=dict(update=1, parent="a"), args=dict(run_name="b"))}
    with pytest.raises(ValueError, match="loops at a"):
        checkpoint_lineage("a", load=cks.__getitem__, exists=cks.__contains__)


def test_curve_of_a_checkpoint_ends_at_its_update(tmp_path):
    write(tmp_path / "parent.csv", range(1, 11))
    write(tmp_path / "fork.csv", range(6, 20))  # the fork went on past the shipped update 8
    rows = lineage_rows([str(tmp_path / "parent.csv"), str(tmp_path / "fork.csv")], until=8)
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4, 5, 6, 7, 8]


def test_a_parent_rotated_away_is_found_through_its_run_directory(tmp_path):
    from plot import checkpoint_lineage

    # the fork recorded b/ckpt_5.pt, which run b later deleted; b/latest.pt still knows b's parent
    cks = {
        "c/latest.pt": dict(state=dict(update=9, parent="b/ckpt_5.pt"), args=dict(run_name="c", run_dir="c")),
        "b/latest.pt": dict(state=dict(update=40, parent="a/latest.pt"), args=dict(run_name="b", run_dir="b")),
        "a/latest.pt": dict(state=dict(update=3), args=dict(run_name="a", run_dir="a")),
    }
    csvs, update = checkpoint_lineage("c/latest.pt", load=cks.__getitem__, exists=cks.__contains__)
    assert csvs == [Path("a/train.csv"), Path("b/train.csv"), Path("c/train.csv")]
    assert update == 9


def test_group_curves_are_drawn_once_there_are_rows(tmp_path):
    from plot import write_group_curves
    path = tmp_path / "groups.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["update", "agent_steps", "group", "episodes", "sr", "cr", "tr", "path_ratio"])
        w.writeheader()
    assert not write_group_curves(path, str(tmp_path / "none.png"))
    assert not (tmp_path / "none.png").exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["update", "agent_steps", "group", "episodes", "sr", "cr", "tr", "path_ratio"])
        for u in (1, 2):
            for g in ("4:free", "9@0.6:formation"):
                w.writerow(dict(update=u, agent_steps=100 * u, group=g, episodes=1, sr=0.5, cr=0.1, tr=0.4,
                                path_ratio="nan"))
    assert write_group_curves(path, str(tmp_path / "g.png"), "run: by group")
    assert png_size(tmp_path / "g.png") == (1200, 500)
