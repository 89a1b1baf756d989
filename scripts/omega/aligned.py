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

from omega.measures import t_interval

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
        "omega": w.mean(1),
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
            row[f"rel {name}"] = row[f"d {name}"] / row[name] if row[name] > 0 else math.nan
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
        per_seed = [np.mean([t["seeds"][k][key] for t in points]) for k in range(n_seeds)]
        out[key] = t_interval(per_seed)
        out[f"{key} seeds"] = per_seed
    for key in ("const in", "const out"):
        ratios = [np.mean([t["seeds"][k]["aligned"] / t["seeds"][k][key] for t in points]) for k in range(n_seeds)]
        out[f"fused / {key}"] = t_interval(ratios)
    out["better"] = sum(t["seeds"][k]["d within"] < 0 for t in points for k in range(n_seeds))
    out["runs"] = n_seeds * len(points)
    return out


def over_envs(summaries: dict, envs: list[str], key: str) -> tuple[float, float, float]:
    """The mean of key over environments and its t interval, each environment's seed mean one value."""
    return t_interval([summaries[e][key][0] for e in envs if summaries.get(e)])
