"""The report's statistics: pure functions of score arrays, each checked against hand-computed cases (tests/test_report.py)."""

import hashlib
import math

import numpy as np


def final_stage_return(
    steps: np.ndarray, returns: np.ndarray, total_steps: float, final_fraction: float = 0.3
) -> float:
    """Mean of the returns of episodes that ended after (1 - final_fraction) * total_steps; nan if none did."""
    last = returns[steps > (1 - final_fraction) * total_steps]
    return float(last.mean()) if len(last) else float("nan")


def curve(steps: np.ndarray, returns: np.ndarray, grid: np.ndarray, window: float) -> np.ndarray:
    """At each grid step g, the mean return of episodes ending in (g - window, g], carried forward if none."""
    out, last = np.full(len(grid), np.nan), np.nan
    for i, g in enumerate(grid):
        inside = returns[(steps > g - window) & (steps <= g)]
        last = out[i] = inside.mean() if len(inside) else last
    return out


def seed_mean_curve(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The seed-mean curve and the sample std (ddof 1) over seeds, the figures' band; no band (nan) for one seed."""
    curves = np.asarray(curves, dtype=float)
    std = curves.std(0, ddof=1) if len(curves) > 1 else np.full(curves.shape[1], np.nan)
    return curves.mean(0), std


def steps_to_threshold(grid: np.ndarray, mean_curve: np.ndarray, threshold: float) -> float | None:
    """The first grid step where the curve reaches the threshold; None if it never does."""
    hit = np.flatnonzero(mean_curve >= threshold)
    return float(grid[hit[0]]) if len(hit) else None


def iqm(x: np.ndarray) -> float | np.ndarray:
    """Interquartile mean: the mean of the middle 50% (25% trimmed from each end, as scipy's trim_mean), along the
    last axis (so over each of a batch of resamples at once)."""
    x = np.sort(np.asarray(x, dtype=float), axis=-1)
    cut = int(0.25 * x.shape[-1])
    return x[..., cut : x.shape[-1] - cut].mean(-1)


def welch_from_stats(
    mean_a: float, std_a: float, n_a: int, mean_b: float, std_b: float, n_b: int, level: float = 0.95
) -> tuple[float, float]:
    """Welch's t interval of mean_a - mean_b from sample means and stds: Welch-Satterthwaite degrees of freedom."""
    from scipy import stats

    diff = mean_a - mean_b
    va, vb = std_a**2 / n_a, std_b**2 / n_b
    if va + vb == 0:
        return float(diff), float(diff)
    df = (va + vb) ** 2 / (va**2 / (n_a - 1) + vb**2 / (n_b - 1))
    half = stats.t.ppf(0.5 + level / 2, df) * math.sqrt(va + vb)
    return float(diff - half), float(diff + half)


def welch_ci(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Welch's t interval of mean(a) - mean(b): unequal variances, Welch-Satterthwaite degrees of freedom."""
    return welch_from_stats(a.mean(), a.std(ddof=1), len(a), b.mean(), b.std(ddof=1), len(b), level)


def probability_of_improvement(a: np.ndarray, b: np.ndarray) -> float:
    """rliable's P(a > b): the share of pairs (a_i, b_j) with a_i > b_j, ties counting 1/2. Batched over leading axes."""
    a, b = a[..., :, None], b[..., None, :]
    return ((a > b) + 0.5 * (a == b)).mean((-2, -1))


def comparison_rng(name: str) -> np.random.Generator:
    """A generator seeded by a comparison's name: the same comparison draws the same resamples wherever it is printed."""
    return np.random.default_rng(int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little"))


def resample(x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n bootstrap resamples of x, shaped (n, len(x))."""
    return x[rng.integers(0, len(x), (n, len(x)))]


def percentile_interval(samples: np.ndarray) -> tuple[float, float]:
    """The 95% percentile interval of bootstrap samples."""
    return float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))


def aggregate_poi(
    pairs: list[tuple[np.ndarray, np.ndarray]], n: int, rng: np.random.Generator
) -> tuple[float, float, float]:
    """Mean over environments of P(a > b), with rliable's stratified-bootstrap 95% interval (each arm's seeds
    resampled independently within each environment), from n resamples."""
    point = float(np.mean([probability_of_improvement(a, b) for a, b in pairs]))
    samples = np.mean([probability_of_improvement(resample(a, n, rng), resample(b, n, rng)) for a, b in pairs], 0)
    return (point, *percentile_interval(samples))


def stratified_bootstrap_iqm(groups: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """The mean over environments (groups) of each environment's IQM, with a 95% CI from n resamples of seeds
    within each environment. Every environment weighs the same, whatever its number of seeds."""
    point = float(np.mean([iqm(g) for g in groups]))
    samples = np.mean([iqm(resample(g, n, rng)) for g in groups], 0)
    return (point, *percentile_interval(samples))


def stratified_bootstrap_pooled_iqm(
    groups: list[np.ndarray], n: int, rng: np.random.Generator
) -> tuple[float, float, float]:
    """rliable's aggregate IQM: the IQM of the runs of every environment pooled (the same number of runs in each),
    with the stratified bootstrap's 95% interval (seeds resampled within each environment, then pooled)."""
    samples = iqm(np.concatenate([resample(g, n, rng) for g in groups], axis=1))
    return (float(iqm(np.concatenate(groups))), *percentile_interval(samples))


def score_distribution(groups: list[np.ndarray], taus: np.ndarray) -> np.ndarray:
    """rliable's performance profile (its score distribution): for each tau, the share of an environment's runs whose
    normalised score is above tau, then the mean over environments (each weighs the same, as in the IQM). Batched over
    the leading axes of the groups (bootstrap resamples)."""
    return np.mean([(np.asarray(g)[..., None] > taus).mean(-2) for g in groups], 0)


def stratified_bootstrap_profile(
    groups: list[np.ndarray], taus: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The score distribution at each tau with its 95% percentile band from n resamples of seeds within each
    environment, as rliable's create_performance_profile."""
    samples = score_distribution([resample(g, n, rng) for g in groups], taus)
    lo, hi = np.percentile(samples, [2.5, 97.5], axis=0)
    return score_distribution(groups, taus), lo, hi


def finite(vals) -> np.ndarray:
    vals = np.asarray(vals, dtype=float)
    return vals[np.isfinite(vals)]


def prob(p: float) -> str:
    """A probability in words for a sentence: two decimals, three below 0.01, and "below 0.001" below that."""
    return "below 0.001" if p < 0.001 else f"{p:.3f}" if p < 0.01 else f"{p:.2f}"
