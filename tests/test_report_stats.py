"""The report's statistics by hand: the final-stage return, the curve and steps to a threshold, the IQM and its
bootstrap, Welch's interval (also against scipy), the probability of improvement, and the seed list."""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
from reporting import cells as report_cells  # noqa: E402
from reporting import stats as report_stats  # noqa: E402


def test_final_stage_return_by_hand():
    steps, returns = np.array([100, 500, 800, 900, 1000]), np.array([1.0, 2, 3, 4, 5])
    assert report_stats.final_stage_return(steps, returns, 1000) == 4.0  # episodes after step 700: 3, 4, 5
    assert report_stats.final_stage_return(steps, returns, 1000, final_fraction=0.5) == 4.0
    assert np.isnan(report_stats.final_stage_return(np.array([10]), np.array([1.0]), 1000))


def test_curve_and_steps_to_threshold_by_hand():
    grid = np.array([10, 20, 30, 40, 50, 60])
    c = report_stats.curve(np.array([10, 20, 50]), np.array([1.0, 3, 5]), grid, window=15)
    assert c.tolist() == [1, 2, 3, 3, 5, 5]  # (g-15, g] means; 40 carries 30's value forward
    assert report_stats.steps_to_threshold(grid, c, 3) == 30
    assert report_stats.steps_to_threshold(grid, c, 6) is None  # never reached
    assert report_stats.steps_to_threshold(grid[:3], np.array([-500.0, -150, -90]), -100) == 30  # Acrobot-style


def test_iqm_and_bootstrap_by_hand():
    assert report_stats.iqm(np.array([1, 2, 3, 4, 5, 6, 7, 100])) == 4.5
    rng = np.random.default_rng(0)
    point, lo, hi = report_stats.stratified_bootstrap_iqm(
        [np.array([0.0, 1, 1, 1]), np.array([1.0, 1, 1, 0])], 200, rng
    )
    assert point == 1.0 and lo <= point <= hi


def test_welch_interval_by_hand_and_against_scipy():
    # a = [1, 2, 3], b = [0, 0, 0]: se^2 = 1/3, df = 2, t(0.975, 2) = 4.302653 (the textbook table value)
    lo, hi = report_stats.welch_ci(np.array([1.0, 2, 3]), np.array([0.0, 0, 0]))
    half = 4.302653 * (1 / 3) ** 0.5
    assert (lo, hi) == pytest.approx((2 - half, 2 + half), abs=1e-5)
    # no spread: the difference itself
    assert report_stats.welch_ci(np.array([1.0, 1, 1]), np.array([0.0, 0, 0])) == (1.0, 1.0)
    from scipy import stats

    a, b = np.array([1.0, 2, 3, 4]), np.array([2.0, 4, 6])
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert report_stats.welch_ci(a, b) == pytest.approx((ci.low, ci.high), rel=1e-9)
    # a percentile bootstrap at n = 3 would have given about [1, 3] for the first case: too narrow to be honest
    assert hi - lo > 4.9


def test_probability_of_improvement_by_hand():
    # pairs (1,2)x2 -> 0, (2,2)x2 -> 1/2 each, (3,2)x2 -> 1: 3 of 6
    assert report_stats.probability_of_improvement(np.array([1.0, 2, 3]), np.array([2.0, 2])) == 0.5
    assert report_stats.probability_of_improvement(np.array([3.0, 4]), np.array([1.0, 2])) == 1.0
    rng = np.random.default_rng(0)
    point, lo, hi = report_stats.aggregate_poi(
        [(np.array([1.0, 2, 3]), np.array([2.0, 2])), (np.array([3.0, 4]), np.array([1.0, 2]))], 500, rng
    )
    assert point == 0.75 and lo <= 0.75 <= hi and hi <= 1.0
    # no overlap: no spread
    assert report_stats.aggregate_poi([(np.array([3.0, 4]), np.array([1.0, 2]))], 100, rng) == (1.0, 1.0, 1.0)


def test_seed_list():
    assert report_cells.seed_list([5, 1, 2, 3, 7, 8]) == "1-3, 5, 7-8"
