"""The per-group rolling figures of groups.csv: windows of the last N episodes per group and
scenario, exact shares of agents, groups sorted by agent count."""

import csv

import runs


def episode(scenario, agents, arrived, collided=0, path_ratio=1.5):
    return dict(scenario=scenario, agents=agents, arrived=arrived, collided=collided,
                timed_out=agents - arrived - collided, broadcast=0, requests=0,
                path_ratio=path_ratio, mean_return=0.0)


def test_each_group_keeps_its_last_episodes_and_writes_a_row(tmp_path):
    w = runs.GroupWindows(tmp_path, resume=False, episodes=2)
    w.add("9@0.6", [episode("formation", 9, 0, collided=9)])
    w.add("9@0.6", [episode("formation", 9, 9), episode("formation", 9, 6, collided=3)])
    w.add("12", [episode("circle", 12, 12, path_ratio=1.25)])
    w.add("4", [episode("free", 4, 3), episode("narrow", 4, 1)])
    per = w.write(update=7, agent_steps=1000)
    assert list(per) == ["4:free", "4:narrow", "9@0.6:formation", "12:circle"]
    # The first formation episode (all collided) fell out of the window of 2.
    assert per["9@0.6:formation"]["sr"] == 15 / 18
    assert per["9@0.6:formation"]["cr"] == 3 / 18
    assert per["12:circle"]["path_ratio"] == 1.25
    assert runs.GroupWindows.line(per).startswith("SR by group: 4:free 0.75 | 4:narrow 0.25 | 9@0.6:formation 0.83")
    w.close()
    rows = list(csv.DictReader(open(tmp_path / "groups.csv")))
    assert [(r["update"], r["group"], r["episodes"]) for r in rows] == [
        ("7", "4:free", "1"), ("7", "4:narrow", "1"), ("7", "9@0.6:formation", "2"), ("7", "12:circle", "1")]


def test_a_resume_appends_and_a_new_run_starts_over(tmp_path):
    for resume, expect in ((False, 1), (True, 2), (False, 1)):
        w = runs.GroupWindows(tmp_path, resume=resume)
        w.add("4", [episode("free", 4, 4)])
        w.write(update=1, agent_steps=10)
        w.close()
        assert len(list(csv.DictReader(open(tmp_path / "groups.csv")))) == expect


def test_labels_are_written_as_groups_reads_them():
    g = runs.parse_groups("16:crossing;9@0.6:formation")
    assert [runs.group_label(x) for x in g] == ["16", "9@0.6"]
