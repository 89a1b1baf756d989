"""The measures of scripts/omega_mc.py's study, from its per-sample results: per environment x point x seed
(point_measures), per omega decile of the seeds' pooled samples (deciles), and their 95% intervals over seeds."""

import math

import numpy as np

from omega.estimator import ESTIMATORS

OMEGA_HIGH = 0.99  # at or above it the fused A is A_l to within 1%: the report's "omega high" share


def point_measures(r: dict) -> dict:
    """The measures of one (env, point, seed)."""
    a_star, se = r["A_star"], r["se"]
    resolved = (np.abs(a_star) > 2 * se) & (a_star != 0)
    m = {
        "n": len(a_star),
        "resolved": float(resolved.mean()),
        "noise": float(np.mean(se**2)),
        "var_star": float(np.mean(a_star**2)),
    }
    for name in ESTIMATORS:
        m[f"mse {name}"] = float(np.mean((r[name] - a_star) ** 2))
        centred = r[name] - r[f"{name}_batch_mean"]
        m[f"sign {name}"] = (
            float(np.mean(np.sign(centred[resolved]) == np.sign(a_star[resolved]))) if resolved.any() else math.nan
        )
    d = np.abs(r["A_s"] - a_star) - np.abs(r["A_l"] - a_star)
    m["pearson"], m["spearman"] = correlations(r["omega"], d)
    for name in ESTIMATORS:
        m[f"cmse {name}"] = float(np.mean((r[name] - r[f"{name}_batch_mean"] - a_star) ** 2))
    d_c = np.abs(r["A_s"] - r["A_s_batch_mean"] - a_star) - np.abs(r["A_l"] - r["A_l_batch_mean"] - a_star)
    m["pearson centred"] = correlations(r["omega"], d_c)[0]
    m["l closer"] = float(np.mean(d > 0))
    m["omega high"] = float(np.mean(r["omega"] >= OMEGA_HIGH))
    m["return"] = float(np.mean(r["episode_returns"])) if len(r["episode_returns"]) else math.nan
    return m


def deciles(runs: list[dict]) -> list[dict]:
    """The samples of the seeds of one (env, point), pooled and split into ten equal groups by omega."""
    pooled = {k: np.concatenate([r[k] for r in runs]) for k in ("omega", "A_star", "se") + ESTIMATORS}
    pooled_mean = {
        name: np.concatenate([np.full(len(r["omega"]), r[f"{name}_batch_mean"]) for r in runs]) for name in ESTIMATORS
    }
    order = decile_order(pooled["omega"])
    rows = []
    for idx in np.array_split(order, min(10, len(order))):  # fewer groups only at toy sizes
        a_star, se = pooled["A_star"][idx], pooled["se"][idx]
        resolved = (np.abs(a_star) > 2 * se) & (a_star != 0)
        d = np.abs(pooled["A_s"][idx] - a_star) - np.abs(pooled["A_l"][idx] - a_star)
        row = {
            "lo": float(pooled["omega"][idx].min()),
            "hi": float(pooled["omega"][idx].max()),
            "n": len(idx),
            "d": float(d.mean()),
            "l closer": float(np.mean(d > 0)),
            "resolved": int(resolved.sum()),
            "scale": float(np.mean(pooled["A_star"] ** 2)),
        }
        for name in ESTIMATORS:
            row[f"mse {name}"] = float(np.mean((pooled[name][idx] - a_star) ** 2))
            centred = pooled[name][idx] - pooled_mean[name][idx]
            row[f"sign {name}"] = (
                float(np.mean(np.sign(centred[resolved]) == np.sign(a_star[resolved]))) if resolved.any() else math.nan
            )
        rows.append(row)
    return rows


def decile_order(omega: np.ndarray) -> np.ndarray:
    """The samples in the order of their omega, ties (omega = 1 is common) in a fixed random order, not by their
    place in the batch: split into ten equal parts, the deciles."""
    shuffle = np.random.default_rng(0).permutation(len(omega))
    return shuffle[np.argsort(omega[shuffle], kind="stable")]


def correlations(omega, d) -> tuple[float, float]:
    """Pearson's and Spearman's correlation of omega and D over the samples of one batch."""
    from scipy import stats

    if np.std(omega) == 0 or np.std(d) == 0:
        return math.nan, math.nan
    return float(stats.pearsonr(omega, d)[0]), float(stats.spearmanr(omega, d)[0])


# --- intervals over seeds --------------------------------------------------------------------------------------------
def t_interval(x) -> tuple[float, float, float]:
    """Mean and 95% t interval over the values x (seeds)."""
    from scipy import stats

    x = np.asarray([v for v in x if np.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    if len(x) == 1:
        return float(x[0]), math.nan, math.nan
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(x.mean() - half), float(x.mean() + half)


def r_interval(r) -> tuple[float, float, float]:
    """Mean and 95% t interval of correlations over seeds, taken on Fisher's z = atanh(r) and mapped back, so that
    the interval stays inside [-1, 1]."""
    z = np.arctanh(np.clip(np.asarray([v for v in r if np.isfinite(v)], dtype=np.float64), -0.999999, 0.999999))
    return tuple(float(np.tanh(v)) if math.isfinite(v) else math.nan for v in t_interval(z))


def placed(lo: float, hi: float) -> str:
    """Where a 95% interval lies against 0: 'above', 'below', 'within', or 'undetermined' where it has no bounds."""
    return "undetermined" if not math.isfinite(lo + hi) else "above" if lo > 0 else "below" if hi < 0 else "within"


def fisher_mean(r) -> float:
    """The mean of correlations on Fisher's z scale."""
    z = [np.arctanh(np.clip(v, -0.999999, 0.999999)) for v in r if np.isfinite(v)]
    return float(np.tanh(np.mean(z))) if z else math.nan


def t_quantile(n: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.975, max(n - 1, 1)))


def nanmean(x) -> float:
    """The mean of the finite values, nan where there are none (quietly: a toy run may have no defined correlation)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else math.nan


def chance(hits: int, tested: int, level: float = 0.05) -> float:
    """P(hits or more of `tested` independent intervals exclude 0) were there nothing to find, each excluding it
    with probability `level`."""
    from scipy import stats

    return float(stats.binom.sf(hits - 1, tested, level)) if tested else math.nan
