"""train.py's and imitate.py's argument handling: every flag has help; a resume keeps the
checkpoint's hyper-parameters unless a flag overrides them (it once silently fell back to the
defaults), and bookkeeping flags never carry over."""

import dataclasses
import math

import numpy as np
import pytest

import imitate
import murmur_sim
import runs
import train


def saved(**over):
    return dataclasses.asdict(dataclasses.replace(train.Args(), **over))


def test_resume_keeps_checkpoint_values_not_given_again():
    ck = saved(scenarios="free,circle", lr=1e-4, stage_steps="1e6,2e6,0")
    args, given = train.parse_args(["--run-name", "small", "--resume"])
    out = train.resumed_args(ck, given)
    assert out.scenarios == "free,circle"
    assert out.lr == 1e-4
    assert out.stage_steps == "1e6,2e6,0"
    assert out.resume is True


def test_resume_flag_given_now_overrides_checkpoint(capsys):
    ck = saved(scenarios="free,circle", max_updates=4)
    _, given = train.parse_args(["--resume", "--max-updates", "6", "--scenarios", "free"])
    out = train.resumed_args(ck, given)
    assert (out.max_updates, out.scenarios) == (6, "free")
    printed = capsys.readouterr().out
    assert "max_updates = 6 (checkpoint had 4)" in printed
    assert "scenarios = 'free' (checkpoint had 'free,circle')" in printed


def test_resume_never_inherits_run_location_or_fork_source():
    ck = saved(run_name="old", run_dir="/somewhere/else", init_from="/parent/latest.pt")
    _, given = train.parse_args(["--run-name", "new", "--resume"])
    out = train.resumed_args(ck, given)
    assert (out.run_name, out.run_dir, out.init_from) == ("new", "", "")


def test_resume_ignores_keys_this_version_does_not_know():
    ck = saved()
    ck["retired_flag"] = 3
    _, given = train.parse_args(["--resume"])
    assert not hasattr(train.resumed_args(ck, given), "retired_flag")


def test_curriculum_needs_one_value_per_stage():
    args = dataclasses.replace(train.Args(), stage_envs="32,16")
    assert train.args_error(args) == (
        "one value per stage: --stage-agents has 3, --stage-envs has 2, --stage-steps has 3")


def test_curriculum_start_stage_must_exist():
    args = dataclasses.replace(train.Args(), start_stage=3)
    assert train.args_error(args) == "--start-stage 3: the curriculum has stages 0..2"


def test_stage_with_fewer_envs_than_scenarios_is_refused():
    args = dataclasses.replace(train.Args(), scenarios="free,intersection,narrow,sparse,circle",
                               stage_agents="2,4,8,16", stage_envs="32,16,8,4", stage_steps="1,1,1,0", start_stage=3)
    assert train.args_error(args) == (
        "--stage-envs: stage 3 has 4 environments, fewer than the 5 scenarios "
        "(free,intersection,narrow,sparse,circle); scenario 'circle' would never be played")
    assert train.args_error(dataclasses.replace(args, stage_envs="32,16,8,5")) is None


def test_stages_before_the_start_stage_are_not_checked():
    args = dataclasses.replace(train.Args(), stage_envs="1,16,8", start_stage=1)
    assert train.args_error(args) is None
    assert "stage 0 has 1 environments" in train.args_error(dataclasses.replace(args, start_stage=-1))


def test_shield_flags_are_checked():
    base = train.Args()
    assert train.args_error(dataclasses.replace(base, shield_margin=0.05, shield_penalty=0.1)) is None
    assert train.args_error(dataclasses.replace(base, shield_margin=1.5)) == (
        "--shield-margin = 1.5: must be a finite number of metres in [0, 1)")
    assert train.args_error(dataclasses.replace(base, shield_penalty=0.1)) == (
        "--shield-penalty = 0.1: only with --shield-margin (no shield replaces a move)")
    assert train.args_error(dataclasses.replace(base, shield_margin=0.05, shield_penalty=-1.0)) == (
        "--shield-penalty = -1.0: must be a finite number >= 0")
    assert train.args_error(dataclasses.replace(base, detour_scale=2.0)) is None
    assert train.args_error(dataclasses.replace(base, detour_scale=math.nan)) == (
        "--detour-scale = nan: must be a finite number >= 0 (0 = eq. (6))")


def test_smoke_and_default_curricula_are_valid():
    assert train.args_error(train.Args()) is None
    assert train.args_error(dataclasses.replace(train.Args(), **train.SMOKE)) is None


@pytest.mark.parametrize("module", [train, imitate])
def test_help_explains_every_flag(module, capsys):
    with pytest.raises(SystemExit):
        module.parse_args(["--help"])
    out = "".join(capsys.readouterr().out.split())  # argparse wraps lines (also at hyphens)
    for f in dataclasses.fields(module.Args):
        assert f.metadata.get("help"), f"{module.__name__}.Args.{f.name} has no help"
        assert "--" + f.name.replace("_", "-") in out
        assert "".join(f.metadata["help"].split()) + "(default:" in out, f.name



def test_imitation_move_choices_are_checked_by_name():
    for flag_name in ("--teacher-act", "--student-act"):
        args, _ = imitate.parse_args(["--run-name", "x", flag_name, "mode"])
        assert imitate.args_error(args) == f"{flag_name} = 'mode': must be argmax or sample"
        args, _ = imitate.parse_args(["--run-name", "x", flag_name, "sample"])
        assert imitate.args_error(args) is None


def test_groups_take_an_optional_robot_radius():
    g = runs.parse_groups("4:free+narrow; 9@0.6:formation")
    assert g == [runs.Group(4, ["free", "narrow"]), runs.Group(9, ["formation"], 0.6)]
    assert str(g[1]) == "9 agents on formation (radius 0.6 m)"
    for bad, says in (("9@:formation", "is not AGENTS"), ("9@x:formation", "radius 'x'"),
                      ("9@-1:formation", "radius '-1'"), ("x:free", "is not AGENTS")):
        with pytest.raises(SystemExit, match=says):
            runs.parse_groups(bad)


def test_groups_take_an_optional_sensing_model():
    g = runs.parse_groups("16/lidar:doorway+blind-l; 9@0.6/full:formation")
    assert g == [runs.Group(16, ["doorway", "blind-l"], None, "lidar"), runs.Group(9, ["formation"], 0.6)]
    assert str(g[0]) == "16 agents on doorway / blind-l under lidar sensing"
    assert [runs.group_label(x) for x in g] == ["16/lidar", "9@0.6"]
    with pytest.raises(SystemExit, match="is not AGENTS"):
        runs.parse_groups("16/:doorway")
    g = runs.parse_groups("12/lidar,subgoals:blind-l;4/nosubgoals:narrow")
    assert g == [runs.Group(12, ["blind-l"], None, "lidar", True), runs.Group(4, ["narrow"], None, "full", False)]
    assert [runs.group_label(x) for x in g] == ["12/lidar,subgoals", "4/nosubgoals"]
    assert str(g[0]) == "12 agents on blind-l under lidar sensing with subgoals"


def test_a_group_subgoals_option_overrides_the_runs():
    """A routed group shows subgoals round the walls (the observed goal moves off the real one
    for some row), a group without keeps every robot's goal, whatever the run's --subgoals."""
    [routed, plain] = [train.batch_envs(runs.parse_groups(spec), seed=0, update=0, max_ticks=5, subgoals=False)[0]
                       for spec in ("8/lidar,subgoals:blind-t", "8/lidar:blind-t")]
    goals = [np.asarray(e.world_state(0)["goal"]) for e in (routed, plain)]
    assert (goals[0] == goals[1]).all(), "the world's goals are the same"
    feats = [np.asarray(e.observe()["features"]) for e in (routed, plain)]
    assert not np.array_equal(feats[0], feats[1]), "subgoals changed what some robot is shown"


def test_a_group_sensing_reaches_its_environments():
    """Under lidar the narrow map's wall hides robots from each other, so some rows observe fewer
    neighbours than the same episode under full sensing; an unknown name is the binding's error."""
    # One group each, so both are the first group and step the same episodes.
    [full] = train.batch_envs(runs.parse_groups("8:narrow"), seed=0, update=0, max_ticks=5)
    [lidar] = train.batch_envs(runs.parse_groups("8/lidar:narrow"), seed=0, update=0, max_ticks=5)
    seen = {}
    for name, env in (("full", full), ("lidar", lidar)):
        seen[name] = env.observe()["nbr_count"]
    assert (seen["lidar"] <= seen["full"]).all() and (seen["lidar"] < seen["full"]).any()
    with pytest.raises(ValueError, match="sensing = sonar"):
        murmur_sim.BatchEnv(["narrow"], n_envs=1, agents=4, sensing="sonar")


def test_a_group_radius_reaches_its_environments():
    envs = train.batch_envs(runs.parse_groups("4:free;9@0.6:formation"), seed=0, update=0, max_ticks=5)
    assert [e.agents for e in envs] == [4, 9]
    own = murmur_sim.BatchEnv(["formation"], n_envs=1, agents=9).world_state(0)["radius"]
    assert set(own) == {0.5}
    assert set(envs[1].world_state(0)["radius"]) == {0.6}


def test_reward_scales_are_checked_by_name():
    for flag_name in ("--proximity-scale", "--action-scale", "--collision-scale", "--comm-scale"):
        args, _ = train.parse_args(["--run-name", "x", flag_name, "-1"])
        assert train.args_error(args).startswith(f"{flag_name} = -1.0")
