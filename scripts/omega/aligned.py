"""Does a sample's own omega help its own advantage? (issue 43) From each continuation's own triple (omega_m, A_s,m,
A_l,m), m = 1..M, of every sample: the MSE against A* of the fused estimate F = A_s + omega (A_l - A_s) with each
continuation's own omega (aligned), against the same with omega drawn independently of that continuation's A_s and A_l,
from the sample's other continuations (within) or from the other samples' (across), and against a constant mix
omega = c.

Why the differences are unbiased. Write e_m = A_s,m - A*hat and D_m = A_l,m - A_s,m, with A*hat the Monte Carlo
advantage: independent of the continuations (other random numbers), E[A*hat] = A*, variance SE². For one sample,
    aligned = mean_m (e_m + omega_m D_m)²,    within = 1/(M(M-1)) sum_{m != j} (e_m + omega_j D_m)²,
and across = mean_m mean_{omega' of the other samples} (e_m + omega' D_m)². Each is E[(estimate - A*)²] + SE² in
expectation: the continuations are i.i.d. given the sample, so a pair m != j is an independent (omega, A_s, A_l) and
omega', and the square's cross term with A*hat - A* has mean 0. So SE² cancels in aligned - within and aligned -
across, and A*hat enters each difference only linearly (its square cancels: both hold (A*hat)² once per term), so
neither needs A*'s noise removed; the level of each MSE does (less SE², as bias.py does). A permutation of the M
continuations that may keep a continuation's own omega (a fixed point) would shrink aligned - within by (1 - 1/M).

The paper predicts aligned < within and aligned < across: a continuation's own omega, high where its residuals agree,
should pick the better of its own A_s and A_l. The best constant mix c (the c in [0, 1] with the least pooled MSE at a
point) is chosen on the point's samples themselves and so is optimistic in-sample; chosen on the point's other seeds
(leave one seed out) it is not, and the gap between the two says how optimistic."""

import math

import numpy as np

from omega.measures import nanmean, t_interval

TRIPLE = ("omega_m", "A_s_m", "A_l_m")  # (samples, M) each, float32 as stored


def has_triples(r: dict) -> bool:
    return all(k in r for k in TRIPLE)


def per_sample(r: dict) -> dict:
    """Per sample: the aligned, within and across MSE (each less SE², so unbiased for the MSE itself) and the
    coefficients of the constant mix's MSE(c) = a + 2 b c + d c² (a less SE²)."""
    w, a_s, a_l = (np.asarray(r[k], dtype=np.float64) for k in TRIPLE)
    a_star, se2 = np.asarray(r["A_star"], dtype=np.float64), np.asarray(r["se"], dtype=np.float64) ** 2
    S, M = w.shape
    if M < 2 or S < 2:
        raise ValueError("the aligned-minus-permuted MSE needs at least 2 samples and 2 continuations each")
    e, d = a_s - a_star[:, None], a_l - a_s
    aligned = np.mean((e + w * d) ** 2, axis=1)
    every_pair = M * (e**2).sum(1) + 2 * w.sum(1) * (e * d).sum(1) + (w**2).sum(1) * (d**2).sum(1)  # all (m, j)
    within = (every_pair - M * aligned) / (M * (M - 1))  # less the M pairs m = j
    others = (S - 1) * M
    mu = (w.sum() - w.sum(1)) / others  # the other samples' omegas: their mean and mean square
    nu = ((w**2).sum() - (w**2).sum(1)) / others
    across = np.mean(e**2, 1) + 2 * mu * np.mean(e * d, 1) + nu * np.mean(d**2, 1)
    return {
        "aligned": aligned - se2,
        "within": within - se2,
        "across": across - se2,
        "a": np.mean(e**2, 1) - se2,
        "b": np.mean(e * d, 1),
        "d": np.mean(d**2, 1),
    }


def best_constant(parts: list[dict]) -> float:
    """The c in [0, 1] with the least MSE(c) over the samples of parts (per_sample's), pooled."""
    b, d = sum(float(p["b"].sum()) for p in parts), sum(float(p["d"].sum()) for p in parts)
    return float(np.clip(-b / d, 0.0, 1.0)) if d > 0 else 0.0


def constant_mse(p: dict, c: float) -> float:
    return float(np.mean(p["a"] + 2 * c * p["b"] + c * c * p["d"]))


def point_table(runs: list[dict]) -> dict:
    """One (environment, point) over its seeds' runs that hold triples: per seed the mean aligned, within and across
    MSE, the differences with their standard error over the samples, and the constant mix chosen in-sample (all seeds'
    samples pooled) and out of sample (the other seeds' samples)."""
    parts = [per_sample(r) for r in runs if has_triples(r)]
    if not parts:
        return {}
    c_in = best_constant(parts)
    seeds = []
    for k, p in enumerate(parts):
        rest = parts[:k] + parts[k + 1 :]
        c_out = best_constant(rest) if rest else math.nan
        row = {name: float(p[name].mean()) for name in ("aligned", "within", "across")}
        for name in ("within", "across"):
            diff = p["aligned"] - p[name]
            row[f"d {name}"], row[f"se {name}"] = float(diff.mean()), float(diff.std(ddof=1) / math.sqrt(len(diff)))
            row[f"rel {name}"] = quotient(row[f"d {name}"], row[name])
        row["const in"] = constant_mse(p, c_in)
        row["const out"] = constant_mse(p, c_out) if math.isfinite(c_out) else math.nan
        row["n"] = len(p["aligned"])
        seeds.append(row)
    return {"c in": c_in, "seeds": seeds}


def env_summary(tables: dict) -> dict:
    """One environment: each seed's relative aligned-minus-permuted difference (its points' mean of d / permuted MSE)
    and its t interval over seeds, and the fused A's MSE over the constant mix's (in and out of sample)."""
    points = [t for t in tables.values() if t]
    if not points:
        return {}
    n_seeds = min(len(t["seeds"]) for t in points)
    out = {"seeds": n_seeds, "points": len(points)}
    for key in ("rel within", "rel across"):
        per_seed = [nanmean([t["seeds"][k][key] for t in points]) for k in range(n_seeds)]
        out[key] = t_interval(per_seed)
    for key in ("const in", "const out"):  # each seed's points' ratio, then the mean over its points
        ratios = [
            nanmean([quotient(t["seeds"][k]["aligned"], t["seeds"][k][key]) for t in points]) for k in range(n_seeds)
        ]
        out[f"fused / {key}"] = t_interval(ratios)
    out["better"] = sum(t["seeds"][k]["d within"] < 0 for t in points for k in range(n_seeds))
    out["runs"] = n_seeds * len(points)
    return out


def quotient(a: float, b: float) -> float:
    """a / b where b, an MSE less the noise, is above 0; else nan."""
    return a / b if b > 0 else math.nan


def over_envs(summaries: dict, envs: list[str], key: str) -> tuple[float, float, float]:
    """The mean of key over environments and its t interval, each environment's seed mean one value."""
    return t_interval([summaries[e][key][0] for e in envs if summaries.get(e)])


# --- the page's section -----------------------------------------------------------------------------------------------
def section(results: dict, envs: list[str], points: list[float], wins: tuple[str, ...]) -> list[str]:
    """OMEGA.md's opening answer: per environment (seeds as the unit) and over environments (environments as the
    unit; where CAPO beats PPO, `wins`, apart from where it does not), the relative aligned-minus-permuted MSE, with
    the paper's prediction first; the fused A against the best constant mix; then per point. Empty where no point
    holds triples."""
    tables = {e: {p: point_table(results[e].get(p, [])) for p in points} for e in envs}
    summaries = {e: env_summary(tables[e]) for e in envs}
    held = [e for e in envs if summaries[e]]
    if not held:
        return []
    runs = [r for e in envs for p in points for r in results[e].get(p, [])]
    kept = sum(has_triples(r) for r in runs)
    L = [
        "## The answer, first: does a sample's own ω help its own advantage?",
        "",
        "CAPO fuses each sample's two estimates with the ω its own future produced: `A = A_s + ω (A_l − A_s)`. If ω "
        "carries information about which of that sample's `A_s` and `A_l` is the better, the fused estimate with each "
        "continuation's own ω (*aligned*) has a lower MSE against `A*` than the same with ω drawn independently of that "
        "continuation: from the same sample's other continuations (*within*: same state and action, same distribution "
        "of ω, its pairing with this future's residuals broken) or from the other samples of the batch (*across*). "
        "**The paper predicts aligned < permuted: Δ = MSE(aligned) − MSE(permuted) below 0.** Δ is unbiased as "
        "estimated here (scripts/omega/aligned.py: `A*`'s noise SE² cancels in the difference and the Monte Carlo "
        "estimate enters it only linearly); the levels are given less SE². Δ is given relative to the permuted MSE "
        "(Δ / MSE(permuted), each point's, then the mean over a seed's points), so that environments of different "
        "advantage scales can be set side by side.",
        "",
    ]
    if kept < len(runs):
        count = lambda e: [has_triples(r) for p in points for r in results[e].get(p, [])]  # noqa: E731
        L += [
            f"So far {kept} of the {len(runs)} stored points hold each continuation's triple ("
            + ", ".join(f"{e} {sum(count(e))} of {len(count(e))}" for e in envs)
            + "): the rows below are over those points only.",
            "",
        ]
    L += [
        "| environment | CAPO against PPO | points × seeds | Δ within, relative [95% CI] | Δ across, relative [95% CI] "
        "| own ω better (runs) | fused / best constant, in-sample c [95% CI] | fused / best constant, other seeds' c "
        "[95% CI] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in held:
        s = summaries[e]
        L.append(
            f"| {e} | {'wins (capo+ref)' if e in wins else 'no win'} | {s['points']} × {s['seeds']} | "
            f"{rel(*s['rel within'])} | {rel(*s['rel across'])} | {s['better']} of {s['runs']} | "
            f"{ratio(*s['fused / const in'])} | {ratio(*s['fused / const out'])} |"
        )
    L += ["", *verdicts(summaries, held, wins), ""]
    L += [
        "Per point, seed means: the MSE (less SE²) of the fused `A` aligned and with ω permuted, Δ with its standard "
        "error over the samples (the seeds' pooled), the best constant c (least pooled MSE over the point's samples) "
        "and the fused `A`'s MSE against that mix's, with c chosen on the point's samples (in-sample: optimistic) and "
        "on its other seeds' (out of sample).",
        "",
        "| environment | point | seeds | aligned | within | across | Δ within ± SE | Δ across ± SE | c | MSE at c, "
        "in-sample | MSE at c, other seeds' |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in held:
        for p, t in tables[e].items():
            if not t:
                continue
            rows, n = t["seeds"], len(t["seeds"])
            mean = {k: float(np.mean([row[k] for row in rows])) for k in rows[0]}
            se = {k: math.sqrt(sum(row[f"se {k}"] ** 2 for row in rows)) / n for k in ("within", "across")}
            L.append(
                f"| {e} | {p:.0%} | {n} | {num(mean['aligned'])} | {num(mean['within'])} | {num(mean['across'])} | "
                f"{num(mean['d within'])} ± {num(se['within'])} | {num(mean['d across'])} ± {num(se['across'])} | "
                f"{t['c in']:.3f} | {num(mean['const in'])} | {num(mean['const out'])} |"
            )
    return L + [""]


def verdicts(summaries: dict, held: list[str], wins: tuple[str, ...]) -> list[str]:
    """Per permutation: where Δ is below 0 beyond noise (the paper's direction), above, within, counted against chance;
    then over environments, all, where CAPO wins and where it does not."""
    from scipy import stats

    out = []
    for key, name in (("rel within", "within a sample"), ("rel across", "across samples")):
        by = {"below": [], "above": [], "within": [], "undetermined": []}
        for e in held:
            by[placed(*summaries[e][key][1:])].append(e)
        n = len(held) - len(by["undetermined"])
        chance = ", ".join(
            f"{k} {side}" + (f" (P ≥ {k} by chance {stats.binom.sf(k - 1, n, 0.025):.2f})" if k else "")
            for side, k in ((side, len(by[side])) for side in ("below", "above"))
        )
        groups = [("all", held), ("where CAPO wins", [e for e in held if e in wins])]
        groups.append(("where it does not", [e for e in held if e not in wins]))
        pooled = "; ".join(
            f"{label} ({len(es)}) {rel(*over_envs(summaries, es, key))}" for label, es in groups if len(es) > 0
        )
        where = "; ".join(f"{WORDS[k]}: {', '.join(v)}" for k, v in by.items() if v)
        out.append(
            f"- **ω permuted {name}.** {where}. Of the {n} environment intervals, {chance}, each side a 2.5% test. "
            f"Environments as the unit: {pooled}."
        )
    return out


WORDS = {
    "below": "own ω better beyond noise (the paper's direction)",
    "above": "own ω worse beyond noise (against it)",
    "within": "within noise",
    "undetermined": "without an interval (one seed)",
}


def placed(lo: float, hi: float) -> str:
    return "undetermined" if not math.isfinite(lo + hi) else "below" if hi < 0 else "above" if lo > 0 else "within"


def num(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{x:.3e}" if x != 0 and (abs(x) >= 1000 or abs(x) < 1e-3) else f"{x:.4f}"


def rel(mean: float, lo: float, hi: float) -> str:
    f = lambda x: "–" if not math.isfinite(x) else f"{x:+.2%}"  # noqa: E731
    return f"{f(mean)} [{f(lo)}, {f(hi)}]"


def ratio(mean: float, lo: float, hi: float) -> str:
    f = lambda x: "–" if not math.isfinite(x) else f"{x:.3f}"  # noqa: E731
    return f"{f(mean)} [{f(lo)}, {f(hi)}]"
