"""average.py: the mean of the weights of checkpoints of one lineage, and what it refuses."""

import pytest
import torch

import average
import export
from network import SIZES, Net, NetSize


def checkpoint(tmp_path, name, fill, parent, update, size=SIZES["small"]):
    """A train.py-format checkpoint whose every weight is `fill`."""
    net = Net(size)
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(fill)
    ck = dict(net=net.state_dict(), opt={"marker": name}, size=size.to_dict(), window=[],
              state=dict(update=update, global_step=1000 * update, wall=3600.0, parent=str(parent)),
              args=dict(run_name=name.split("-")[0]))
    path = tmp_path / f"{name}.pt"
    torch.save(ck, path)
    return path


@pytest.fixture
def warm(tmp_path):
    path = tmp_path / "warm.pt"
    torch.save(dict(state=dict(update=600, global_step=600_000, wall=1800.0), args=dict(run_name="rl9")), path)
    return path


def test_the_soup_is_the_exact_mean_and_keeps_the_last_checkpoints_state(tmp_path, warm):
    paths = [checkpoint(tmp_path, "rl12-650", 1.0, warm, 650), checkpoint(tmp_path, "rl12-675", 2.0, warm, 675),
             checkpoint(tmp_path, "rl11-700", 4.5, warm, 700)]  # two forks of one warm start
    soup = average.average(paths)
    params = {k for k, _ in Net(SIZES["small"]).named_parameters()}
    buffers = torch.load(paths[0], weights_only=False)["net"]
    for k, v in soup["net"].items():  # buffers (fixed tables) are alike in all, so their mean is them
        assert torch.all(v == 2.5) if k in params else torch.equal(v, buffers[k])
    assert soup["opt"] == {"marker": "rl11-700"} and soup["state"]["update"] == 700
    assert [(d["run"], d["update"]) for d in soup["state"]["averaged"]] == [("rl12", 650), ("rl12", 675), ("rl11", 700)]
    export.net_of(soup)  # loads as a network
    phases = export.lineage(tmp_path / "soup.pt", soup)
    assert [p["run"] for p in phases] == ["rl9", "rl11"]
    assert phases[1]["method"] == "PPO (train.py), mean of the weights of 3 checkpoints (rl12 650, rl12 675, rl11 700)"
    # the inputs are untouched
    assert torch.all(torch.load(paths[0], weights_only=False)["net"]["actor.0.weight"] == 1.0)


def test_unrelated_or_mismatched_checkpoints_are_refused(tmp_path, warm):
    other = tmp_path / "other.pt"
    torch.save(dict(state=dict(update=10, global_step=10, wall=1.0), args=dict(run_name="scratch")), other)
    a = checkpoint(tmp_path, "rl12-650", 1.0, warm, 650)
    with pytest.raises(average.AverageError, match="share no phase"):
        average.average([a, checkpoint(tmp_path, "x-10", 1.0, other, 11)])
    tiny = NetSize(d=32, vit_blocks=1, vit_heads=4, nbr_heads=2, agg_heads=2, hidden=32)
    with pytest.raises(average.AverageError, match="network size"):
        average.average([a, checkpoint(tmp_path, "rl12-700", 1.0, warm, 700, size=tiny)])
    with pytest.raises(average.AverageError, match="at least 2"):
        average.average([a])


def test_the_cli_names_a_missing_file(tmp_path, warm):
    a = checkpoint(tmp_path, "rl12-650", 1.0, warm, 650)
    with pytest.raises(SystemExit, match="nope.pt: no such file"):
        average.main(["--out", str(tmp_path / "s.pt"), str(a), str(tmp_path / "nope.pt")])
    average.main(["--out", str(tmp_path / "s.pt"), str(a), str(a)])
    assert (tmp_path / "s.pt").is_file()
