"""Bias and variance apart (issue 34): from a study run with --continuations M, each estimator's bias², conditional
variance and MSE against Monte Carlo truth, per point and per omega decile, the noise of both estimates taken out;
the correlation of omega with |bias(A_s)| - |bias(A_l)|; and intervals with the environment as the unit.

For a sample (s, a), E_<name> is the mean of M continuations' estimates (its variance Var/M), Var_<name> their
variance (ddof 1, unbiased for the conditional variance sigma²), A* the Monte Carlo advantage (its variance SE²).
Since E[(E - A*)²] = bias² + sigma²/M + SE², bias² is estimated by the mean of (E - A*)² - Var/M - SE² (unbiased; it
can come out below 0 where the bias is below the noise), the variance by the mean Var, and MSE = bias² + variance.
The batch's own estimate gives the same MSE directly, mean (estimate - A*)² - SE²: a check on the continuations.
*Centred* bias² is the same with E first less the estimator's batch mean (Eq. 15's centring): what is left of the
bias once the policy gradient's normalisation has taken out the part the batch shares, such as a critic's common
offset, which a long horizon sums over more steps (about 1/(1 - gamma lambda)) and so inflates A_l's raw bias.
"""

import math

import numpy as np

from omega.estimator import ESTIMATORS
from omega.measures import (
    OMEGA_HIGH,
    chance,
    correlations,
    decile_order,
    fisher_mean,
    nanmean,
    placed,
    r_interval,
)
from reporting.stats import prob

FIELDS = ("omega", "A_star", "se", *ESTIMATORS, *(f"{p}_{n}" for p in ("E", "Var") for n in ("omega", *ESTIMATORS)))
CENTRED = tuple(f"Ec_{n}" for n in ESTIMATORS)
CBIAS = tuple(f"cbias2 {n}" for n in ESTIMATORS)


def centred(r: dict) -> dict:
    """Each estimator's conditional means less its batch mean (kept where a pooled r already holds them)."""
    return {f"Ec_{n}": r[f"Ec_{n}"] if f"Ec_{n}" in r else r[f"E_{n}"] - r[f"{n}_batch_mean"] for n in ESTIMATORS}


def bias_variance(r: dict) -> dict:
    """bias², variance, MSE and the direct MSE of each estimator over the samples of r (one point's, or a decile's),
    and the correlation of omega with |bias_s| - |bias_l| over them."""
    M, a_star, se2 = int(r["continued"]), r["A_star"], r["se"] ** 2
    out = {"n": len(a_star), "signal": float(np.mean(a_star**2 - se2))}
    # omega itself given the sample: the batch's omega is one draw of it (its window runs into the sampled future)
    out |= {"omega": float(np.mean(r["omega"])), "E omega": float(np.mean(r["E_omega"]))}
    out |= {"Var omega": float(np.mean(r["Var_omega"])), "r omega": correlations(r["omega"], r["E_omega"])[0]}
    c = centred(r)
    for name in ESTIMATORS:
        noise = r[f"Var_{name}"] / M + se2
        bias2 = float(np.mean((r[f"E_{name}"] - a_star) ** 2 - noise))
        out[f"bias2 {name}"], out[f"var {name}"] = bias2, float(np.mean(r[f"Var_{name}"]))
        out[f"mse {name}"] = bias2 + out[f"var {name}"]
        out[f"direct {name}"] = float(np.mean((r[name] - a_star) ** 2 - se2))
        out[f"cbias2 {name}"] = float(np.mean((c[f"Ec_{name}"] - a_star) ** 2 - noise))
    # per sample, each gap positive where A_l is the better estimate; the paper predicts each rises with omega. The
    # bias² gaps are unbiased: each (E - A*)² less Var/M (SE², in both, cancels); the |bias| gaps keep both noises
    bias2 = {n: (r[f"E_{n}"] - a_star) ** 2 - r[f"Var_{n}"] / M for n in ("A_s", "A_l")}  # less SE²
    cbias2 = {n: (c[f"Ec_{n}"] - a_star) ** 2 - r[f"Var_{n}"] / M for n in ("A_s", "A_l")}
    gaps = {
        "r bias2": bias2["A_s"] - bias2["A_l"],
        "r cbias2": cbias2["A_s"] - cbias2["A_l"],
        "r var": r["Var_A_s"] - r["Var_A_l"],
        "r mse": (bias2["A_s"] + r["Var_A_s"]) - (bias2["A_l"] + r["Var_A_l"]),
        "r bias": np.abs(r["E_A_s"] - a_star) - np.abs(r["E_A_l"] - a_star),
        "r cbias": np.abs(c["Ec_A_s"] - a_star) - np.abs(c["Ec_A_l"] - a_star),
    }
    out |= {k: correlations(r["omega"], gap)[0] for k, gap in gaps.items()}
    return out


def pooled(runs: list[dict]) -> dict:
    """The samples of the seeds of one point, pooled (their M must agree)."""
    if len({int(r["continued"]) for r in runs}) != 1:
        raise ValueError("the seeds of one point were continued with different M")
    runs = [{**r, **centred(r)} for r in runs]
    return {"continued": runs[0]["continued"], **{k: np.concatenate([r[k] for r in runs]) for k in FIELDS + CENTRED}}


def decile_groups(runs: list[dict]) -> list[dict]:
    """A point's pooled samples sorted by omega (ties split at random) and split into ten equal groups."""
    p = pooled(runs)
    split = np.array_split(decile_order(p["omega"]), min(10, len(p["omega"])))
    return [{"continued": p["continued"], **{k: p[k][idx] for k in FIELDS + CENTRED}} for idx in split]


def fmt(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{x:.2e}" if x != 0 and (abs(x) >= 1000 or abs(x) < 1e-3) else f"{x:.4f}"


def r_text(mean: float, lo: float, hi: float) -> str:
    head = f"{mean:.3f}" if math.isfinite(mean) else "–"
    return head + (f" [{lo:.3f}, {hi:.3f}]" if math.isfinite(lo) and math.isfinite(hi) else " [–]")


def parts(
    results: dict, envs: list[str], points: list[float], groups: dict[str, list[str]], cost: dict | None = None
) -> tuple[list, list]:
    """OMEGA.md's answer (what omega tracks, in sentences from the tables beside them) and its part on bias and
    variance, from the points made with --continuations; two empty lists where there are none."""
    cells = {
        (e, p): results[e][p] for e in envs for p in points if results[e].get(p) and "continued" in results[e][p][0]
    }
    if not cells:
        return [], []
    per = {cell: [bias_variance(r) for r in runs] for cell, runs in cells.items()}
    groups_by_cell = {cell: decile_groups(runs) for cell, runs in cells.items()}
    top = {
        cell: (bias_variance(g[-1]), g[-1]["omega"].min(), g[-1]["omega"].max()) for cell, g in groups_by_cell.items()
    }
    decile_means = [bias_variance(g) for gs in groups_by_cell.values() for g in gs]
    return answer(cells, per, top, envs, groups, cost or {}, decile_means), section(cells, per, top, groups_by_cell)


def answer(
    cells: dict, per: dict, top: dict, envs: list[str], groups: dict[str, list[str]], cost: dict, decile_means: list
) -> list[str]:
    """The headline: per gap, the environments where r(omega, gap) is above, below or within noise of 0; the top
    decile's counts; what A_l's MSE is made of; the study's cost (CPU seconds per environment and stage, where given);
    then the two tables they come from."""
    present = [e for e in envs if any(env == e for env, _ in cells)]
    mean = {cell: {k: nanmean([m[k] for m in ms]) for k in ms[0]} for cell, ms in per.items()}
    verdicts = {}
    for key in GAPS:
        by = {"above": [], "below": [], "within": [], "undetermined": []}
        for e in present:
            by[placed(*r_interval(seed_means(per, e, key))[1:])].append(e)
        verdicts[key] = by
    pooled_r = {k: env_unit([seed_means(per, e, k) for e in present]) for k in GAPS}
    named_r = {k: env_unit([seed_means(per, e, k) for e in present]) for k in NAMED}

    def said(key: str) -> str:
        labels = {
            "above": "above 0 beyond noise (the paper's direction)",
            "below": "below 0 beyond noise (against it)",
            "within": "within noise",
            "undetermined": "without an interval (fewer than two seeds with a defined r)",
        }
        where = "; ".join(f"{labels[k]} in {listed(v)}" for k, v in verdicts[key].items() if v)
        return f"{where}; with the {len(present)} environments as the unit {r_text(*pooled_r[key])}"

    pinned = sum(lo >= OMEGA_HIGH for _, lo, _ in top.values())
    level = sum(m["bias2 A_l"] > m["bias2 A_s"] for m in decile_means)
    top = {cell: m for cell, (m, _, _) in top.items()}
    n = len(cells)
    count = {
        "bias": sum(m["bias2 A_l"] < m["bias2 A_s"] for m in top.values()),
        "cbias": sum(m["cbias2 A_l"] < m["cbias2 A_s"] for m in top.values()),
        "fused": sum(m["mse A"] < min(m["mse A_s"], m["mse A_l"]) for m in top.values()),
        "mse": sum(m["mse A_l"] > m["mse A_s"] for m in mean.values()),
        "bias2": sum(m["bias2 A_l"] > m["bias2 A_s"] for m in mean.values()),
        "var": sum(m["var A_l"] > m["var A_s"] for m in mean.values()),
    }
    shares = {e: share([m for (env, _), m in mean.items() if env == e], "A_l") for e in present}
    # how much omega varies: its share at OMEGA_HIGH or above (where the fused A is A_l), per environment over its points,
    # and the points where nine deciles in ten sit there, so that the deciles differ in samples, not in omega
    high = {cell: pooled(runs)["omega"] >= OMEGA_HIGH for cell, runs in cells.items()}
    flat = sum(h.mean() >= 0.9 for h in high.values())
    L = [
        "## The answer: what ω tracks",
        "",
        "The paper's claim, in terms of bias and variance: the higher ω, the smaller `A_l`'s error against `A_s`'s, "
        "in bias, in variance, or in both (MSE). Measured per sample as the gap between the two (positive where `A_l` "
        "is the better), correlated with ω over each batch; the environments are the unit of the intervals.",
        "",
        f"- **Bias.** r(ω, bias² gap) is {said('r bias2')}. Centred by the batch means (what the policy gradient "
        f"sees), it is {said('r cbias2')} (table: r(ω, the gap between A_s and A_l)). Both gaps are noise-corrected, "
        "each (E − A*)² less Var/M (SE² cancels); the first page's |bias| gaps, |E_s − A*| − |E_l − A*|, keep both "
        f"noises: with the environments as the unit {r_text(*named_r['r bias'])}, centred "
        f"{r_text(*named_r['r cbias'])}.",
        f"- **Variance.** r(ω, variance gap) is {said('r var')}.",
        f"- **MSE.** r(ω, MSE gap) is {said('r mse')}.",
        f"- **Where ω is highest** (each point's top ω decile, seeds pooled): `A_l`'s bias is below `A_s`'s in "
        f"{count['bias']} of {n} environment × point cells ({count['cbias']} centred); but it is above `A_s`'s in "
        f"{level} of all {len(decile_means)} ω-decile cells, the lowest deciles included, so this count would read "
        "the same with ω replaced by noise: it tells which λ is the better here, not what ω tells. The fused `A`'s "
        f"MSE below both parts' ({count['fused']} of {n}) cannot happen where the top decile is at ω ≥ {OMEGA_HIGH} "
        f"throughout ({pinned} of {n} cells), where `A` is `A_l`: that count is mechanical there (table: Where ω is "
        "highest).",
        f"- **How much ω varies.** ω ≥ {OMEGA_HIGH} for "
        + ", ".join(
            f"{np.concatenate([h for (env, _), h in high.items() if env == e]).mean():.0%} ({e})" for e in present
        )
        + f" of the samples (per point: table r(ω, D), its ω ≥ {OMEGA_HIGH} column); in {flat} of {n} points for 90% "
        "or more of them, so there the deciles, the top one included, differ in their samples, not in ω; the top "
        f"decile is at ω ≥ {OMEGA_HIGH} throughout in {pinned} of {n}.",
        f"- **What the MSE is made of.** `A_l`'s MSE is above `A_s`'s in {count['mse']} of {n} points; its bias² above "
        f"`A_s`'s in {count['bias2']}, its variance in {count['var']}; bias² is "
        + ", ".join(f"{shares[e]} ({e})" for e in present)
        + " of `A_l`'s MSE over the points (table: What the MSE is made of). A critic offset c common to the batch "
        f"would give that level whatever ω is: it enters each GAE as about −c(1 − γ)/(1 − γλ), −{offset(0.97):.2f}c "
        f"in `A_l` against −{offset(0.85):.2f}c in `A_s` at γ 0.99, and the centring of Eq. 15 takes it out.",
        "",
        " ".join([conclusion(verdicts, pooled_r, len(present)), *caveat(verdicts, high)]),
        "",
        *(
            [
                f"The study cost {sum(sum(c.values()) for c in cost.values()) / 3600:.2f} core-hours, "
                f"{sum(c.get('continued', 0.0) for c in cost.values()) / 3600:.2f} of them the continuations that split "
                "bias from variance (Settings: the cost table).",
                "",
            ]
            if cost
            else []
        ),
        *correlation_table(per, envs, groups),
        "",
        "### What the MSE is made of",
        "",
        "Per environment, bias² / MSE for each estimator (the ratio of the two means over its points, each point the "
        "mean over seeds; – where the MSE is not above 0), and "
        "the points where `A_l`'s MSE, bias², variance and centred bias² are above `A_s`'s.",
        "",
        "| environment | points | bias² / MSE "
        + " | bias² / MSE ".join(ESTIMATORS)
        + " | MSE A_l > A_s | bias² A_l > A_s | variance A_l > A_s | centred bias² A_l > A_s |",
        "|---|---|" + "---|" * (len(ESTIMATORS) + 4),
    ]
    for e in present:
        ms = [m for (env, _), m in mean.items() if env == e]
        L.append(
            f"| {e} | {len(ms)} | "
            + " | ".join(share(ms, k) for k in ESTIMATORS)
            + " | "
            + " | ".join(
                f"{sum(m[f'{q} A_l'] > m[f'{q} A_s'] for m in ms)} of {len(ms)}"
                for q in ("mse", "bias2", "var", "cbias2")
            )
            + " |"
        )
    return L + [""]


def offset(lam: float, gamma: float = 0.99) -> float:
    """How much of a critic offset common to the batch a GAE(lam) carries over a long episode: (1 - gamma) / (1 -
    gamma lam) (each delta carries -(1 - gamma) c)."""
    return (1 - gamma) / (1 - gamma * lam)


def conclusion(verdicts: dict, pooled_r: dict, n_envs: int) -> str:
    """The answer in a sentence or two, read against the number of intervals looked at: the environment x gap
    intervals that exclude 0, by side, and the chance of as many with nothing to find; "ω tracks" only where that
    chance is below 5%. Then the environments-as-unit intervals, read the same way."""
    above = {k: by["above"] for k, by in verdicts.items() if by["above"]}
    below = {k: by["below"] for k, by in verdicts.items() if by["below"]}
    if all(not by["above"] and not by["below"] and not by["within"] for by in verdicts.values()):
        return "So what ω tracks is undetermined here: no environment has an interval (fewer than two seeds)."
    tested = sum(len(v) for by in verdicts.values() for side, v in by.items() if side != "undetermined")
    k = {"above": sum(map(len, above.values())), "below": sum(map(len, below.values()))}
    p = {side: chance(n, tested, 0.025) for side, n in k.items()}
    where = lambda side: "; ".join(f"the {GAPS[g]} in {listed(v)}" for g, v in side.items())  # noqa: E731
    words = (
        f"Of the {tested} environment × gap intervals, {k['above']} lie above 0 (with the paper"
        + (f": {where(above)}" if above else "")
        + f") and {k['below']} below (against it"
        + (f": {where(below)}" if below else "")
        + f"). Each side is a 2.5% test: about {0.025 * tested:.1f} would lie on each by chance alone, "
        + f"{k['above']} or more above with probability {prob(p['above'])}, {k['below']} or more below with "
        + f"probability {prob(p['below'])} (the gaps of one environment are correlated, which only widens these chances)"
    )
    if k["above"] and p["above"] < 0.05:
        words += f": beyond chance, so ω tracks, as the paper predicts, {where(above)}"
    else:
        words += ": so this page does not say that ω tracks any of the gaps, as the paper predicts, anywhere"
    if k["below"] and p["below"] < 0.05:
        words += f"; and it runs against the paper, beyond chance, for {where(below)}"
    sides = {s: [GAPS[g] for g, (_, lo, hi) in pooled_r.items() if placed(lo, hi) == s] for s in ("above", "below")}
    unit = [
        f"{side} 0 for the {listed(v)} ({len(v)} or more of {len(pooled_r)} with probability "
        f"{prob(chance(len(v), len(pooled_r), 0.025))} by chance, were the gaps independent)"
        for side, v in sides.items()
        if v
    ]
    return words + (
        f". With the environments as the unit, r is beyond noise {' and '.join(unit)}."
        if unit
        else ". With the environments as the unit, no gap's r is beyond noise."
    )


def caveat(verdicts: dict, high: dict) -> list[str]:
    """The environments among those named where omega is at OMEGA_HIGH for 90% or more of the samples, so that r
    rests on the rest."""
    named = sorted({e for by in verdicts.values() for e in by["above"] + by["below"]})
    shares = {e: np.concatenate([h for (env, _), h in high.items() if env == e]).mean() for e in named}
    return [
        f"In {e}, ω ≥ {OMEGA_HIGH} for {v:.0%} of the samples: its r rests on the other {1 - v:.0%}."
        for e, v in shares.items()
        if v >= 0.9
    ]


def share(ms: list[dict], name: str) -> str:
    """bias² / MSE of estimator name over the points ms: the ratio of the means; – where the MSE is not above 0."""
    bias2, mse = nanmean([m[f"bias2 {name}"] for m in ms]), nanmean([m[f"mse {name}"] for m in ms])
    return f"{bias2 / mse:.0%}" if mse > 0 else "–"


def listed(envs: list[str]) -> str:
    return "none" if not envs else envs[0] if len(envs) == 1 else ", ".join(envs[:-1]) + " and " + envs[-1]


def section(cells: dict, per: dict, top: dict, groups_by_cell: dict) -> list[str]:
    """The bias and variance tables: per point, centred, the top decile, by decile."""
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
    for (e, p), ms in per.items():
        mean = {k: nanmean([m[k] for m in ms]) for k in ms[0]}
        L.append(
            f"| {e} | {p:.0%} | {fmt(mean['signal'])} | "
            + " | ".join(fmt(mean[f"{k} {n}"]) for k in ("bias2", "var", "mse") for n in ESTIMATORS)
            + f" | {fmt(mean['direct A'])} |"
        )
    L += continuation_check(per)
    L += [
        "",
        "Centred bias² (each conditional mean less its estimator's batch mean, Eq. 15's centring, then as above): the "
        "bias the policy gradient still sees once the batch's shared part is taken out. Beside it, ω itself given the "
        "sample: the batch's mean ω, the mean of E[ω | s, a] and of Var(ω | s, a) over the continuations, and "
        "r(ω, E[ω | s, a]) over the batch (mean over seeds on Fisher's z): how much of a sample's ω its state and "
        "action fix, and how much is the draw of the steps after it.",
        "",
        "| environment | point | "
        + " | ".join(f"centred bias² {n}" for n in ESTIMATORS)
        + r" | ω | E[ω \| s, a] | Var(ω \| s, a) | r(ω, E[ω \| s, a]) |",
        "|---|---|" + "---|" * (len(ESTIMATORS) + 4),
    ]
    for (e, p), ms in per.items():
        r_omega = fisher_mean([m["r omega"] for m in ms])
        L.append(
            f"| {e} | {p:.0%} | "
            + " | ".join(fmt(nanmean([m[k] for m in ms])) for k in (*CBIAS, "omega", "E omega", "Var omega"))
            + (f" | {r_omega:.3f} |" if math.isfinite(r_omega) else " | – |")
        )
    L += [
        "",
        "### Where ω is highest (each point's top decile, seeds pooled)",
        "",
        "The paper's claim in these terms: where ω is high, `A_l`'s bias is below `A_s`'s, and the fused `A`'s MSE is "
        "below both.",
        "",
        "| environment | point | ω | n | bias² A_s | bias² A_l | A_l's bias below A_s's? | centred bias² A_s | "
        "centred bias² A_l | centred: A_l's below? | MSE A | MSE A_s | MSE A_l | A's MSE below both? |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    held = {"bias": 0, "cbias": 0, "mse": 0}
    for (e, p), (m, lo, hi) in top.items():
        lower, clower = m["bias2 A_l"] < m["bias2 A_s"], m["cbias2 A_l"] < m["cbias2 A_s"]
        best = m["mse A"] < min(m["mse A_s"], m["mse A_l"])
        held = {"bias": held["bias"] + lower, "cbias": held["cbias"] + clower, "mse": held["mse"] + best}
        L.append(
            f"| {e} | {p:.0%} | {lo:.2f}–{hi:.2f} | {m['n']} | {fmt(m['bias2 A_s'])} | {fmt(m['bias2 A_l'])} | "
            f"{'yes' if lower else 'no'} | {fmt(m['cbias2 A_s'])} | {fmt(m['cbias2 A_l'])} | "
            f"{'yes' if clower else 'no'} | {fmt(m['mse A'])} | {fmt(m['mse A_s'])} | {fmt(m['mse A_l'])} | "
            f"{'yes' if best else 'no'} |"
        )
    L += [
        "",
        f"Counted per point: `A_l`'s bias below `A_s`'s in {held['bias']} of {len(cells)} environment × point cells "
        f"({held['cbias']} centred), the fused `A`'s MSE below both in {held['mse']} (point estimates; the decile's "
        "samples share one batch and one critic, so the cells of one run are not independent).",
    ]
    return L + decile_tables(groups_by_cell)


# the gaps the answer reads (each unbiased), then the first page's |bias| gaps, shown beside them and not counted
def continuation_check(per: dict) -> list[str]:
    """The check the continuations set up: per environment, the batch's own estimates' MSE (direct) over the
    continuations' bias² + variance, the same quantity measured two ways, over its points and estimators."""
    ratios = {}
    for (e, _), ms in per.items():
        mean = {k: nanmean([m[k] for m in ms]) for k in ms[0]}
        ratios.setdefault(e, []).extend(
            mean[f"direct {n}"] / mean[f"mse {n}"] for n in ESTIMATORS if mean[f"mse {n}"] > 0
        )
    close = [e for e, v in ratios.items() if v and abs(np.mean(v) - 1) <= 0.1]
    apart = [e for e, v in ratios.items() if v and e not in close]
    L = [
        "",
        "The check the continuations set up: the batch's own estimate's MSE (direct) against the continuations' "
        "bias² + variance, the same quantity measured two ways (the batch's estimate is one draw of what the "
        "continuations draw M times). Per environment, their ratio over its points and the four estimators:",
        "",
        "| environment | direct / continuations' MSE, mean | lowest | highest | ratios |",
        "|---|---|---|---|---|",
    ]
    for e, v in ratios.items():
        L.append(f"| {e} | {np.mean(v):.3f} | {min(v):.3f} | {max(v):.3f} | {len(v)} |")
    L += [
        "",
        f"The mean ratio is within ±10% of 1 in {listed(close)}"
        + ("; outside it in " + ", ".join(f"{e} ({np.mean(ratios[e]):.3f})" for e in apart) if apart else "")
        + ". A single point's ratio varies more (lowest, highest): the direct MSE rests on one draw per sample, so "
        "each point's carries that draw's noise.",
    ]
    return L


GAPS = {"r bias2": "bias² gap", "r cbias2": "centred bias² gap", "r var": "variance gap", "r mse": "MSE gap"}
NAMED = {"r bias": r"\|bias\| gap", "r cbias": r"centred \|bias\| gap"}  # escaped: a bare | splits a table cell
SHOWN_GAPS = GAPS | NAMED


def seed_means(per: dict, e: str, key: str) -> list[float]:
    """Per seed of environment e, the Fisher mean of key over its points (a seed's points share one training run)."""
    runs = [ms for (env, _), ms in per.items() if env == e]
    return [fisher_mean([ms[i][key] for ms in runs]) for i in range(len(runs[0]))] if runs else []


def correlation_table(per: dict, envs: list[str], groups: dict[str, list[str]]) -> list[str]:
    """r(omega, gap) per environment (over seeds) and per group (environments as the unit), for each gap."""
    present = [e for e in envs if any(env == e for env, _ in per)]
    groups = {name: [e for e in members if e in present] for name, members in groups.items()}
    groups = {name: members for name, members in groups.items() if members}
    if len(groups) > 1:
        groups["all"] = present
    L = [
        "### r(ω, the gap between A_s and A_l)",
        "",
        "Per sample, the gap between the two estimates, positive where `A_l` is the better one: the bias² gap "
        "[(E_s − A*)² − Var_s/M] − [(E_l − A*)² − Var_l/M] (unbiased: SE² cancels), the centred bias² gap (the same "
        "with each conditional mean less its batch mean), the variance gap Var_s − Var_l, and the MSE gap (the bias² "
        "gap plus the variance gap); beside them, not counted in the answer, the first page's |bias| gaps "
        "|E_s − A*| − |E_l − A*| (raw and centred), which keep A*'s noise and Var/M. Each is correlated "
        "with ω over the samples of a batch: the paper predicts r > 0 for each (the higher ω, the better `A_l`). Per "
        "environment: each seed's mean over its points first (Fisher's z; a seed's points share one training run), then "
        "the mean with its 95% t interval over seeds. Per group: the environment as the unit (each environment's mean "
        "over seeds first, then the t interval over environments; two or three environments give wide intervals).",
        "",
        "| environment or group | n | " + " | ".join(f"r(ω, {g}) [95% CI]" for g in SHOWN_GAPS.values()) + " |",
        "|---|---|" + "---|" * len(SHOWN_GAPS),
    ]
    for e in present:
        seeds = len(seed_means(per, e, "r bias"))
        L.append(
            f"| {e} | {seeds} seed{'s' * (seeds > 1)} | "
            + " | ".join(r_text(*r_interval(seed_means(per, e, k))) for k in SHOWN_GAPS)
            + " |"
        )
    for name, members in groups.items():
        L.append(
            f"| {name} | {len(members)} environment{'s' * (len(members) > 1)} | "
            + " | ".join(r_text(*env_unit([seed_means(per, e, k) for e in members])) for k in SHOWN_GAPS)
            + " |"
        )
    return L


def env_unit(rs_per_env: list[list[float]]) -> tuple[float, float, float]:
    """r with its 95% t interval, the environment as the unit: each environment's Fisher mean first."""
    return r_interval([fisher_mean(rs) for rs in rs_per_env])


def decile_tables(groups_by_cell: dict) -> list[str]:
    """Per environment and point, the seeds' samples pooled and split by omega into ten: bias², variance and MSE."""
    L = [
        "",
        "### By ω decile",
        "",
        "Per environment and point, the seeds' samples pooled, sorted by ω (ties in a fixed random order) and split "
        "into ten equal groups: bias², variance and MSE (noise taken out, as above) of each estimator.",
    ]
    head = " | ".join(f"{k} {n}" for k in ("bias²", "variance", "MSE") for n in ESTIMATORS)
    for (e, p), deciles in groups_by_cell.items():
        L += ["", f"{e}, {p:.0%}:", "", f"| decile | ω range | n | {head} |", "|---|---|---|" + "---|" * 12]
        for k, g in enumerate(deciles, 1):
            m = bias_variance(g)
            L.append(
                f"| {k} | {g['omega'].min():.3f}–{g['omega'].max():.3f} | {m['n']} | "
                + " | ".join(fmt(m[f"{s} {n}"]) for s in ("bias2", "var", "mse") for n in ESTIMATORS)
                + " |"
            )
    return L
