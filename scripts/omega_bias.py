"""Bias and variance apart (issue 34): from a study run with --continuations M, each estimator's bias², conditional
variance and MSE against Monte Carlo truth, per point and per omega decile, the noise of both estimates taken out;
the correlation of omega with |bias(A_s)| - |bias(A_l)|; and intervals with the environment as the unit.

For a sample (s, a), E_<name> is the mean of M continuations' estimates (its variance Var/M), Var_<name> their
variance (ddof 1, unbiased for the conditional variance sigma²), A* the Monte Carlo advantage (its variance SE²).
Since E[(E - A*)²] = bias² + sigma²/M + SE², bias² is estimated by the mean of (E - A*)² - Var/M - SE² (unbiased; it
can come out below 0 where the bias is below the noise), the variance by the mean Var, and MSE = bias² + variance.
The batch's own estimate gives the same MSE directly, mean (estimate - A*)² - SE²: a check on the continuations.
"""

import math

import numpy as np
from omega_estimator import ESTIMATORS
from omega_measures import correlations, decile_order, fisher_mean, nanmean, r_interval, t_interval

FIELDS = ("omega", "A_star", "se", *ESTIMATORS, *(f"{p}_{n}" for p in ("E", "Var") for n in ("omega", *ESTIMATORS)))


def bias_variance(r: dict) -> dict:
    """bias², variance, MSE and the direct MSE of each estimator over the samples of r (one point's, or a decile's),
    and the correlation of omega with |bias_s| - |bias_l| over them."""
    M, a_star, se2 = int(r["continued"]), r["A_star"], r["se"] ** 2
    out = {"n": len(a_star), "signal": float(np.mean(a_star**2 - se2))}
    for name in ESTIMATORS:
        bias2 = float(np.mean((r[f"E_{name}"] - a_star) ** 2 - r[f"Var_{name}"] / M - se2))
        out[f"bias2 {name}"], out[f"var {name}"] = bias2, float(np.mean(r[f"Var_{name}"]))
        out[f"mse {name}"] = bias2 + out[f"var {name}"]
        out[f"direct {name}"] = float(np.mean((r[name] - a_star) ** 2 - se2))
    d = np.abs(r["E_A_s"] - a_star) - np.abs(r["E_A_l"] - a_star)
    out["r bias"] = correlations(r["omega"], d)[0]
    return out


def pooled(runs: list[dict]) -> dict:
    """The samples of the seeds of one point, pooled (their M must agree)."""
    if len({int(r["continued"]) for r in runs}) != 1:
        raise ValueError("the seeds of one point were continued with different M")
    return {"continued": runs[0]["continued"], **{k: np.concatenate([r[k] for r in runs]) for k in FIELDS}}


def top_decile(runs: list[dict]) -> tuple[dict, float, float]:
    """The tenth of a point's pooled samples with the highest omega (ties split at random, as the deciles), and its
    omega range."""
    p = pooled(runs)
    idx = np.array_split(decile_order(p["omega"]), min(10, len(p["omega"])))[-1]
    top = {"continued": p["continued"], **{k: p[k][idx] for k in FIELDS}}
    return top, float(top["omega"].min()), float(top["omega"].max())


def fmt(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{x:.2e}" if x != 0 and (abs(x) >= 1000 or abs(x) < 1e-3) else f"{x:.4f}"


def r_text(mean: float, lo: float, hi: float) -> str:
    head = f"{mean:.3f}" if math.isfinite(mean) else "–"
    return head + (f" [{lo:.3f}, {hi:.3f}]" if math.isfinite(lo) and math.isfinite(hi) else " [–]")


def section(results: dict, envs: list[str], points: list[float], groups: dict[str, list[str]]) -> list[str]:
    """OMEGA.md's part on bias and variance, from the points made with --continuations."""
    cells = {
        (e, p): results[e][p] for e in envs for p in points if results[e].get(p) and "continued" in results[e][p][0]
    }
    if not cells:
        return []
    M = sorted({int(r["continued"]) for runs in cells.values() for r in runs})
    L = [
        "",
        "## Bias and variance apart",
        "",
        f"Each sample's estimators again from {', '.join(map(str, M))} continuations of the batch from it "
        "(`--continuations`; the batch's action, then the policy, to the episode's or the batch's end): their mean "
        "given the sample and their conditional variance. bias² is the mean of (E − A*)² − Var/M − SE², the noise of "
        "both estimates taken out (below 0 where the bias is under the noise); variance the mean conditional variance; "
        "MSE = bias² + variance; *direct* the batch's own estimate's MSE, mean (estimate − A*)² − SE², the same "
        "quantity measured without continuations. Signal: mean A*² − SE². Means over seeds.",
        "",
        "| environment | point | signal | "
        + " | ".join(f"{k} {n}" for k in ("bias²", "variance", "MSE") for n in ESTIMATORS)
        + " | direct A |",
        "|---|---|---|" + "---|" * (3 * len(ESTIMATORS) + 1),
    ]
    per = {cell: [bias_variance(r) for r in runs] for cell, runs in cells.items()}
    for (e, p), ms in per.items():
        mean = {k: nanmean([m[k] for m in ms]) for k in ms[0]}
        L.append(
            f"| {e} | {p:.0%} | {fmt(mean['signal'])} | "
            + " | ".join(fmt(mean[f"{k} {n}"]) for k in ("bias2", "var", "mse") for n in ESTIMATORS)
            + f" | {fmt(mean['direct A'])} |"
        )
    L += [
        "",
        "### Where ω is highest (each point's top decile, seeds pooled)",
        "",
        "The paper's claim in these terms: where ω is high, `A_l`'s bias is below `A_s`'s, and the fused `A`'s MSE is "
        "below both.",
        "",
        "| environment | point | ω | n | bias² A_s | bias² A_l | |bias| of A_l below A_s's? | MSE A | MSE A_s | MSE A_l | "
        "A's MSE below both? |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    held = {"bias": 0, "mse": 0}
    for (e, p), runs in cells.items():
        top, lo, hi = top_decile(runs)
        m = bias_variance(top)
        lower = m["bias2 A_l"] < m["bias2 A_s"]
        best = m["mse A"] < min(m["mse A_s"], m["mse A_l"])
        held["bias"], held["mse"] = held["bias"] + lower, held["mse"] + best
        L.append(
            f"| {e} | {p:.0%} | {lo:.2f}–{hi:.2f} | {m['n']} | {fmt(m['bias2 A_s'])} | {fmt(m['bias2 A_l'])} | "
            f"{'yes' if lower else 'no'} | {fmt(m['mse A'])} | {fmt(m['mse A_s'])} | {fmt(m['mse A_l'])} | "
            f"{'yes' if best else 'no'} |"
        )
    L += [
        "",
        f"Counted per point: `A_l`'s bias below `A_s`'s in {held['bias']} of {len(cells)} environment × point cells, the "
        f"fused `A`'s MSE below both in {held['mse']} (point estimates; the decile's samples share one batch and one "
        "critic, so the cells of one run are not independent).",
        "",
        "### r(ω, |bias(A_s)| − |bias(A_l)|)",
        "",
        "Per sample |E_s − A*| − |E_l − A*|, correlated with ω over the samples of a batch (the paper predicts > 0); "
        "per environment the mean over its points and seeds (Fisher's z) with a 95% t interval over seeds; per group "
        "with the environment as the unit (each environment's mean first; two or three environments give wide "
        "intervals, or none).",
        "",
        "| environment or group | r [95% CI] | n |",
        "|---|---|---|",
    ]
    by_env = {e: [m["r bias"] for (env, _), ms in per.items() if env == e for m in ms] for e in envs}
    by_env = {e: rs for e, rs in by_env.items() if rs}
    for e, rs in by_env.items():
        L.append(f"| {e} | {r_text(*r_interval(rs))} | {len(rs)} points × seeds |")
    for name, members in groups.items():
        fishers = [np.arctanh(np.clip(fisher_mean(by_env[e]), -0.999999, 0.999999)) for e in members if e in by_env]
        if fishers:
            r = (float(np.tanh(v)) if math.isfinite(v) else math.nan for v in t_interval(fishers))
            L.append(f"| {name} | {r_text(*r)} | {len(fishers)} environment{'s' * (len(fishers) > 1)} |")
    return L
