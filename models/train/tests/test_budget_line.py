"""runs.budget_line: a long run's share of its budget and its time left, exactly."""

import runs


def test_steps_budget_and_time_left_at_this_runs_rate():
    # 1 M of 4 M steps done; this invocation did 0.5 M in 600 s: 3 M left take 3600 s.
    line = runs.budget_line(1_000_000, 4e6, 120, 0, 500_000, 60, 600.0)
    assert line == "120 updates, 1,000,000 agent-steps: 25.0 % of the budget, about 1 h 00 min left"


def test_the_limit_that_ends_the_run_first_is_reported():
    # 200 of 250 updates (50 left at 10 s each = 500 s) ends before the steps (hours left).
    line = runs.budget_line(1_000_000, 1e9, 200, 250, 100_000, 100, 1000.0)
    assert line.endswith("80.0 % of the budget, about 8 min 20 s left")


def test_no_rate_yet_or_no_budget_says_what_is_known():
    assert runs.budget_line(5, 0, 1, 0, 5, 1, 1.0) == "1 updates, 5 agent-steps"
    assert runs.budget_line(5, 10, 1, 0, 0, 0, 0.0, unit="iteration") == "1 iterations, 5 agent-steps"
    assert runs.budget_line(10, 10, 3, 0, 10, 3, 7.0).endswith("100.0 % of the budget, about 0 s left")
