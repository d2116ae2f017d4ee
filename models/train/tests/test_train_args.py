"""train.py's argument handling: a resume keeps the checkpoint's hyper-parameters unless a flag
overrides them (it once silently fell back to the defaults), and bookkeeping flags never carry over."""

import dataclasses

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
