"""The ω study's aligned-minus-permuted test (scripts/omega/aligned.py, issue 43): its estimates are unbiased, shown by
exact enumeration of every draw of a small case, and the best constant mix is the least-MSE c."""

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
from omega import aligned  # noqa: E402

# two samples, each continuation an i.i.d. draw of (omega, A_s, A_l) from the sample's atoms: (value..., probability)
ATOMS = (
    [((0.9, 1.0, 3.0), 0.5), ((0.2, -1.0, 0.5), 0.3), ((0.6, 0.5, -2.0), 0.2)],
    [((0.1, 2.0, 1.0), 0.6), ((0.8, 0.0, 1.5), 0.4)],
)
A_STAR, SIGMA = (0.7, -0.3), (0.4, 1.1)  # the true advantage; the Monte Carlo estimate is A* +- sigma, each half


def truths(i: int) -> dict:
    """The MSE of the fused estimate at sample i with its own omega, with an independent omega of the same sample,
    with one of the other sample's, and the constant mix's coefficients: expectations over the atoms."""
    own, other, a = ATOMS[i], ATOMS[1 - i], A_STAR[i]
    sq = lambda w, s, lg: (s + w * (lg - s) - a) ** 2  # noqa: E731
    return {
        "aligned": sum(p * sq(w, s, lg) for (w, s, lg), p in own),
        "within": sum(p * q * sq(w2, s, lg) for ((_, s, lg), p), ((w2, _, _), q) in itertools.product(own, own)),
        "across": sum(p * q * sq(w2, s, lg) for ((_, s, lg), p), ((w2, _, _), q) in itertools.product(own, other)),
        "a": sum(p * (s - a) ** 2 for (_, s, _), p in own),
        "b": sum(p * (s - a) * (lg - s) for (_, s, lg), p in own),
        "d": sum(p * (lg - s) ** 2 for (_, s, lg), p in own),
    }


@pytest.mark.parametrize("M", [2, 3])
def test_each_estimate_is_unbiased_over_every_draw(M):
    expected = {k: np.zeros(2) for k in ("aligned", "within", "across", "a", "b", "d")}
    draws = [itertools.product(range(len(atoms)), repeat=M) for atoms in ATOMS]
    for pick0, pick1, eps in itertools.product(*draws, itertools.product((-1.0, 1.0), repeat=2)):
        picks = (pick0, pick1)
        prob = np.prod([ATOMS[i][k][1] for i in range(2) for k in picks[i]]) * 0.25
        rows = [[ATOMS[i][k][0] for k in picks[i]] for i in range(2)]
        r = {name: np.array([[row[m][j] for m in range(M)] for row in rows]) for j, name in enumerate(aligned.TRIPLE)}
        r["A_star"] = np.array([A_STAR[i] + SIGMA[i] * eps[i] for i in range(2)])
        r["se"] = np.array(SIGMA)  # SE² = the Monte Carlo estimate's variance exactly
        got = aligned.per_sample(r)
        for k in expected:
            expected[k] += prob * got[k]
    for i in range(2):
        truth = truths(i)
        for k, v in truth.items():
            assert expected[k][i] == pytest.approx(v, rel=1e-12, abs=1e-12), (i, k)
        # the case can tell the estimates apart: a sample's own omega matters in it, and the other sample's differs
        assert abs(truth["aligned"] - truth["within"]) > 0.3 and abs(truth["within"] - truth["across"]) > 0.1


def test_the_best_constant_is_the_least_mse_c_in_0_1():
    rng = np.random.default_rng(3)
    parts = []
    for _ in range(2):
        w, s = rng.uniform(size=(5, 4)), rng.normal(size=(5, 4))
        r = {"omega_m": w, "A_s_m": s, "A_l_m": s + rng.normal(1.0, 1.0, size=(5, 4)), "A_star": rng.normal(size=5)}
        parts.append(aligned.per_sample({**r, "se": np.full(5, 0.1)}))
    grid = np.linspace(0, 1, 100_001)
    pooled = [sum(aligned.constant_mse(p, c) * len(p["a"]) for p in parts) for c in grid]
    c = aligned.best_constant(parts)
    assert 0 < c < 1 and c == pytest.approx(grid[int(np.argmin(pooled))], abs=2e-5)
    shifted = [{**p, "b": p["b"] + 100.0} for p in parts]  # MSE rising in c everywhere on [0, 1]: c = 0
    assert aligned.best_constant(shifted) == 0.0


def test_too_few_samples_or_continuations_are_refused():
    r = {k: np.zeros((3, 1)) for k in aligned.TRIPLE} | {"A_star": np.zeros(3), "se": np.zeros(3)}
    with pytest.raises(ValueError, match="at least 2 samples and 2 continuations"):
        aligned.per_sample(r)
