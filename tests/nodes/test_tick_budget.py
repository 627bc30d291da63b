"""The policy node's tick budget: an inference slower than the tick period is named, with the NFE that fits."""

from __future__ import annotations

from tp_policy_node.serve.budget import nfe_that_fits, tick_budget_problem


def test_a_tick_within_its_period_is_fine():
    assert tick_budget_problem(0.099, 0.02, 10, 10.0) is None


def test_a_slow_tick_names_the_nfe_that_fits():
    # 10 Hz, 370 ms at NFE 10 with a 20 ms encoder: 35 ms a step; 0.8 * 100 ms - 20 ms leaves 60 ms: NFE 1
    text = tick_budget_problem(0.37, 0.02, 10, 10.0)
    assert "370 ms > 100 ms at 10 Hz" in text and "10 steps x 35.0 ms" in text and "nfe 1 fits" in text
    # 150 ms at NFE 10 with a 10 ms encoder: 14 ms a step; 70 ms left: NFE 5
    assert "nfe 5 fits" in tick_budget_problem(0.15, 0.01, 10, 10.0)
    # the encoder alone overruns: no NFE fits
    assert "even nfe 1 does not fit" in tick_budget_problem(0.2, 0.09, 2, 10.0)


def test_nfe_that_fits_is_the_largest_within_the_margin():
    assert nfe_that_fits(0.1, 0.02, 0.01) == 6  # 80 ms - 20 ms = 60 ms / 10 ms
    assert nfe_that_fits(0.1, 0.09, 0.01) == 0
