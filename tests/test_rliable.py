"""The report's statistics held against rliable 1.2.0 (Agarwal et al. 2021, the library the field reads them from) on
the store's own final-stage returns: probability of improvement, IQM and performance profiles. Points must agree
exactly; intervals, from two independent bootstraps, to within their Monte Carlo error."""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import report  # noqa: E402

from reporting import cells as report_cells  # noqa: E402
from reporting import stats as report_stats  # noqa: E402
from reporting import store as report_store  # noqa: E402

rly = pytest.importorskip("rliable.library", reason="needs rliable (the test extra)")
metrics = pytest.importorskip("rliable.metrics", reason="needs rliable (the test extra)")

# Monte Carlo error of one bootstrap's endpoints, measured here over 20 generator seeds: P(capo > ppo) 0.003 at 4,000
# resamples; LunarLander-v3's IQM 0.008 at 4,000, so 20,000 for it (about 0.004). A wrong method moves them further:
# resampling the pairs jointly or the pooled runs of all environments moved P(I)'s endpoints by 0.05 or more, the
# basic interval instead of the percentile one the IQM's by 0.08. Profiles: the band's mean absolute difference
# over tau between two generator seeds was at most 0.005, between stratified and pooled resampling 0.016-0.029.
TOL, REPS, IQM_REPS, PROFILE_TOL = 0.02, 4000, 20000, 0.01


@pytest.fixture(scope="module")
def paper_grid():
    """The store's paper grid, scored as the report scores it, normalised as its IQM normalises (capo, ppo, a2c)."""
    store = report_store.scan_store(ROOT / "benchmark" / "results", report_store.PAPER_ENVS)
    runs = {
        (e, a, seed): report_store.read_result(ROOT / "benchmark" / "results" / e / a / f"seed{seed}.json")
        for (e, a), seeds in store.items()
        if a in ("capo", "ppo", "a2c")
        for seed in seeds
    }
    s = report_cells.score(report.Args(), runs)
    envs, normalised = report_cells.normalised_scores(s, report_store.PAPER_ENVS, ["capo", "ppo", "a2c"])
    assert len(envs) == 6, envs  # the paper's six environments, all with scores of the three arms
    k = min(len(g) for groups in normalised.values() for g in groups)  # rliable takes a (runs x tasks) matrix
    assert k >= 6
    return s, envs, normalised, {arm: np.stack([g[:k] for g in groups], 1) for arm, groups in normalised.items()}


def test_probability_of_improvement_is_rliables_per_environment_and_over_environments(paper_grid):
    s, envs, _, matrix = paper_grid
    for env_id in envs:
        x, y = report_stats.finite(s.scores(env_id, "capo")), report_stats.finite(s.scores(env_id, "ppo"))
        theirs = metrics.probability_of_improvement(x[:, None], y[:, None])
        assert report_stats.probability_of_improvement(x, y) == pytest.approx(theirs, abs=1e-12), env_id
    x, y = matrix["capo"], matrix["ppo"]
    pairs = [(x[:, t], y[:, t]) for t in range(x.shape[1])]
    point, lo, hi = report_stats.aggregate_poi(pairs, REPS, np.random.default_rng(0))
    theirs, band = rly.get_interval_estimates(
        {"capo,ppo": (x, y)}, metrics.probability_of_improvement, reps=REPS, random_state=np.random.RandomState(0)
    )
    assert point == pytest.approx(theirs["capo,ppo"], abs=1e-12)
    assert np.allclose([lo, hi], np.ravel(band["capo,ppo"]), atol=TOL), ([lo, hi], band)


def test_iqm_is_rliables_per_environment_and_its_interval_too(paper_grid):
    """Per environment the two are one estimator. Over environments ours is the mean of the per-environment IQMs
    (every environment weighs the same whatever its seeds); rliable's aggregate IQM trims the pooled runs of all
    environments, which needs equal runs per environment: the two differ, as RESULTS.md's definitions say."""
    _, envs, normalised, matrix = paper_grid
    for arm, groups in normalised.items():
        for env_id, g in zip(envs, groups):
            assert report_stats.iqm(g) == pytest.approx(metrics.aggregate_iqm(g[:, None]), abs=1e-12), (arm, env_id)
    one = normalised["capo"][envs.index("LunarLander-v3")]
    point, lo, hi = report_stats.stratified_bootstrap_iqm([one], IQM_REPS, np.random.default_rng(0))
    theirs, band = rly.get_interval_estimates(
        {"capo": one[:, None]}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=IQM_REPS,
        random_state=np.random.RandomState(0),
    )  # fmt: skip
    assert point == pytest.approx(theirs["capo"][0], abs=1e-12)
    assert np.allclose([lo, hi], np.ravel(band["capo"]), atol=TOL), ([lo, hi], band)
    # rliable's aggregate IQM of the pooled runs, as the IQM table's column prints it: the point exactly, the interval
    pooled = report_stats.stratified_bootstrap_pooled_iqm(list(matrix["capo"].T), IQM_REPS, np.random.default_rng(0))
    theirs, band = rly.get_interval_estimates(
        {"capo": matrix["capo"]}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=IQM_REPS,
        random_state=np.random.RandomState(0),
    )  # fmt: skip
    assert pooled[0] == pytest.approx(theirs["capo"][0], abs=1e-12)
    assert np.allclose(pooled[1:], np.ravel(band["capo"]), atol=TOL), (pooled, band)
    two = [np.zeros(4), np.arange(1.0, 5.0)]  # by hand: pooled 0,0,0,0,1,2,3,4 -> 0, 0, 1, 2; per environment 0, 2.5
    assert report_stats.stratified_bootstrap_pooled_iqm(two, 10, np.random.default_rng(0))[0] == 0.75
    assert report_stats.stratified_bootstrap_iqm(two, 10, np.random.default_rng(0))[0] == 1.25
    mean_of_iqms = np.mean([metrics.aggregate_iqm(matrix["capo"][:, [t]]) for t in range(len(envs))])
    assert report_stats.stratified_bootstrap_iqm(list(matrix["capo"].T), 10, np.random.default_rng(0))[0] == (
        pytest.approx(mean_of_iqms, abs=1e-12)
    )


def test_performance_profile_is_rliables_score_distribution_with_its_band(paper_grid):
    _, envs, _, matrix = paper_grid
    taus = np.linspace(0, 1, 21)
    state = np.random.get_state()
    np.random.seed(0)  # rliable's profile draws from numpy's global generator
    profiles, bands = rly.create_performance_profile(dict(matrix), taus, reps=REPS)
    np.random.set_state(state)
    for arm, m in matrix.items():
        point, lo, hi = report_stats.stratified_bootstrap_profile(list(m.T), taus, REPS, np.random.default_rng(0))
        assert np.allclose(point, profiles[arm], atol=1e-12), arm
        # a band's endpoints move in steps of one run's share (1/36 here): compared on average over tau
        assert np.abs(np.concatenate([lo - bands[arm][0], hi - bands[arm][1]])).mean() < PROFILE_TOL, arm
    # the profile's area is the mean normalised score: what the note under the figure tells readers
    area = report_stats.score_distribution(list(matrix["ppo"].T), np.linspace(0, 1, 100001)[:-1]).mean()
    assert area == pytest.approx(matrix["ppo"].mean(), abs=1e-4)
