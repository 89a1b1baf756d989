"""The ω page's words: what its sections return for later ones (Answer, Fused), the answers in plain words, the
caveats, and its cells (numbers, intervals and verdicts as text)."""

import math
from typing import NamedTuple

import numpy as np

from omega.estimator import ESTIMATORS
from omega.measures import chance, deciles, fisher_mean, placed, r_interval, t_quantile
from omega.settings import ROOT, Args
from reporting.stats import prob


class Answer(NamedTuple):
    """The answer's correlations r(omega, D), each (mean, lo, hi), that the plain words repeat."""

    summary: dict  # (environment, point or "all") -> raw
    centred: dict  # the same, the estimators centred by their batch means
    overall: tuple  # over all runs, raw
    overall_c: tuple  # over all runs, centred
    runs: int  # how many runs


class Fused(NamedTuple):
    """The fused A against the best of the other three (raw MSE), counted over the environment x point cells."""

    sig: int  # better beyond the seed noise
    worse: int  # worse beyond it
    cells: int


def run_correlations(per: dict, points: list[float], key: str, e: str, seeds: int) -> list[float]:
    """Each seed's mean correlation `key` over the points of environment e (Fisher's z)."""
    return [fisher_mean([m[key] for p in points for m in per[e][p][k : k + 1]]) for k in range(seeds)]


def side(r: float, lo: float, hi: float) -> str:
    """Where an interval lies against 0, in words."""
    return {
        "undetermined": "without an interval",
        "above": "above 0 beyond noise",
        "below": "below 0 beyond noise",
        "within": "within noise",
    }[placed(lo, hi)]


def plain_words(
    args: "Args", results: dict, per: dict, envs: list[str], points: list[float], answer: Answer, fused: Fused
) -> list[str]:
    """In plain words, from the numbers above: the direct question by decile, r(omega, D), the lowest MSE, the
    fused A."""
    summary, centred, overall, overall_c, runs = answer
    claim = {
        "holds": "positive as the paper predicts",
        "reversed": "negative, against the paper (the higher ω, the more `A_s` wins)",
        "not resolved": "the sign is not resolved",
        "undetermined": "no interval (one seed)",
    }

    def by_point(table, e):
        groups = {}
        for p in points:
            if (e, p) in table:
                groups.setdefault(verdict(*table[(e, p)][1:]), []).append(f"{p:.0%}")
        return "; ".join(f"{claim[v]} at {', '.join(ps)}" for v, ps in groups.items())

    words = decile_words(results, per, envs, points)
    for e in envs:
        words.append(
            f"- **{e}**: over all points r(ω, D) = {rci(*summary[(e, 'all')])}, {claim[verdict(*summary[(e, 'all')][1:])]}; "
            f"by training point, {by_point(summary, e)}. With the estimators centred by their batch means: "
            f"r = {rci(*centred[(e, 'all')])}, {claim[verdict(*centred[(e, 'all')][1:])]}; by point, {by_point(centred, e)}."
        )
    looked = [verdict(*table[key][1:]) for table in (summary, centred) for key in table if key[0] in envs]
    n, k = sum(v != "undetermined" for v in looked), {v: looked.count(v) for v in ("holds", "reversed")}
    words.append(
        f"- **Read against how many were looked at**: the bullets above read {n} intervals of r(ω, D) (each "
        f"environment over all points and by point, raw and centred); {k['holds']} lie above 0 (the paper's "
        f"direction) and {k['reversed']} below, where by chance alone about {0.025 * n:.1f} would lie on each side, "
        f"{k['holds']} or more above with probability {prob(chance(k['holds'], n, 0.025))} and {k['reversed']} or "
        f"more below with probability {prob(chance(k['reversed'], n, 0.025))} (one run's points and its raw and centred "
        "r are correlated, which only widens these chances)."
    )
    by_env = {
        key: r_interval([fisher_mean(run_correlations(per, points, key, e, len(args.seeds))) for e in envs])
        for key in ("pearson", "pearson centred")
    }
    words.append(
        f"- **Overall**, the {len(envs)} environments as the unit (each the mean over its seeds): r(ω, D) = "
        f"{rci(*by_env['pearson'])}, {claim[verdict(*by_env['pearson'][1:])]}; centred, r = "
        f"{rci(*by_env['pearson centred'])}, {claim[verdict(*by_env['pearson centred'][1:])]}. Over the {runs} runs "
        f"pooled as if independent (as the first study counted): {rci(*overall)}; centred {rci(*overall_c)}. A "
        "correlation of this size says how much of D's spread ω explains (r²), not whether ω helps training."
    )
    for key, label in (("mse", "raw"), ("cmse", "centred")):
        best = {}
        for e in envs:
            for p in points:
                if per[e][p]:
                    mses = {n: np.mean([m[f"{key} {n}"] for m in per[e][p]]) for n in ESTIMATORS}
                    winner = min(mses, key=mses.get)
                    best[winner] = best.get(winner, 0) + 1
        words.append(
            f"- **Lowest MSE ({label})**, of the {sum(best.values())} environment × point cells: "
            + ", ".join(f"`{n}` in {best.get(n, 0)}" for n in ESTIMATORS)
            + "."
        )
    words.append(
        f"- **The fused A** beats all three others beyond the seed noise (raw MSE) in {fused.sig} of {fused.cells} cells "
        f"and is worse than the best of them beyond it in {fused.worse}."
    )
    return ["## In plain words", "", *words]


def decile_words(results: dict, per: dict, envs: list[str], points: list[float]) -> list[str]:
    """The plain words' direct question, counted per environment x point (its top omega decile, seeds pooled): where
    A_l wins; and the fused A against GAE(0.95) per point (MSE, mean over seeds)."""
    cells = [(e, p) for e in envs for p in points if results[e].get(p)]
    if not cells:
        return []
    top = [deciles(results[e][p])[-1] for e, p in cells]
    l_mse = sum(row["mse A_l"] < row["mse A_s"] for row in top)
    l_major = sum(row["l closer"] > 0.5 for row in top)
    ratio_lo, ratio_hi = (f(row["mse A_l"] / row["mse A_s"] for row in top) for f in (min, max))
    mse = {c: {n: np.mean([m[f"mse {n}"] for m in per[c[0]][c[1]]]) for n in ESTIMATORS} for c in cells}
    fused_gae = sum(m["A"] < m["GAE(0.95)"] for m in mse.values())
    strong = (
        "the claim holds at no point"
        if l_mse == 0 and l_major == 0
        else f"the claim holds at {max(l_mse, l_major)} of the {len(cells)} environment × point cells"
    )
    return [
        f"- **The direct question** (is `A_l` the more reliable estimate where ω is high?), in each point's top ω "
        f"decile: {strong}. `A_l` has the lower MSE at {l_mse} of the {len(cells)} points (MSE(A_l)/MSE(A_s) from "
        f"{ratio_lo:.2f} to {ratio_hi:.1f}) and is the closer estimate for most samples at {l_major}; the largest "
        f"share of samples where it is closer, at any point, is {max(row['l closer'] for row in top):.2f}.",
        f"- **The fused A against GAE(0.95)**: the lower MSE at {fused_gae} of the {len(cells)} points.",
    ]


def caveats(args: "Args") -> list[str]:
    """What A* and the seeds leave open, and where the per-sample results are."""
    return [
        "",
        "Caveats: `A*` is itself an estimate (its noise floor is the mean SE² column; it adds equally to every "
        "estimator's MSE and pulls sign agreement towards 0.5 alike), it leans on the critic at the cut "
        "(γ^h ≤ 0.05 of the tail) and at time limits, as training does; the normalisation statistics are "
        f"frozen at the checkpoint's while training's keep moving; {len(args.seeds)} seed{'' if len(args.seeds) == 1 else 's'} give wide t intervals "
        f"(t quantile {t_quantile(len(args.seeds)):.2f}). Per-sample results: `{args.store.relative_to(ROOT) if args.store.is_relative_to(ROOT) else args.store}/*.json`, one file per environment × seed × point.",
        "",
    ]


# --- the page's cells: the training run's return, numbers and verdicts as text -----------------------------------
def fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if abs(x) >= 1000 or (0 < abs(x) < 10**-digits):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}f}"


def ci(mean, lo, hi, digits=3) -> str:
    return f"{fmt(mean, digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


def rci(mean, lo, hi) -> str:
    """A correlation and its interval, in fixed notation."""
    return (
        " ".join(["–" if not math.isfinite(x) else f"{x:.3f}" for x in (mean,)])
        + " ["
        + ", ".join("–" if not math.isfinite(x) else f"{x:.3f}" for x in (lo, hi))
        + "]"
    )


SHOWN = {"holds": "> 0, as claimed", "reversed": "< 0, against", "not resolved": "includes 0", "undetermined": "–"}


def verdict(lo, hi) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "undetermined"
    return "holds" if lo > 0 else "reversed" if hi < 0 else "not resolved"
