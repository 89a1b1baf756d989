"""Turn the results store into the paper's Table 2, Tables 3-4 and Figure 4, beside the paper's own numbers.

    python scripts/report.py                      # benchmark/results -> benchmark/RESULTS.md + benchmark/figures/
    python scripts/report.py --envs CartPole-v1 Acrobot-v1 --seeds 1 2 3

Definitions (also written into the report):
- final-stage return: mean return of the episodes that ended in the last 30% of the steps a run trained; then mean and
  sample std (ddof 1) over seeds.
- learning curve: on a grid of `grid_points` steps from 0 to the budget, the mean return of the episodes that
  ended in the trailing window of `window_fraction` x budget, carried forward where no episode ended; the
  seed-mean curve averages seeds on that grid. Steps to threshold: the first grid step where the seed-mean
  curve reaches the paper's threshold. Curves are built from episodes that have ended, so early on they see only
  the short episodes; where short means successful (MountainCarContinuous) the first points and the steps to
  threshold are optimistic.
- differences: Welch's 95% t interval of mean(a) - mean(b) over seeds (unequal variances, Welch-Satterthwaite degrees
  of freedom), with n of each group beside it. At 3-10 seeds a percentile bootstrap has few distinct resamples
  (10 at n = 3) and its intervals are too narrow; Welch's interval keeps close to its nominal coverage at small n
  for roughly normal scores and says so honestly by widening (its t quantile at 2 degrees of freedom is 4.3).
- probability of improvement P(a > b) (rliable, Agarwal et al. 2021): the share of seed pairs (i, j) with
  a_i > b_j, ties counting 1/2; per environment, and aggregated as the mean over environments. Its 95% interval is
  rliable's stratified bootstrap (seeds resampled within each environment and arm, percentile interval), which at
  small n is optimistic; read it with the n beside it.
- IQM: the interquartile mean of final-stage returns normalised per environment to [0, 1] by the lowest and highest
  run of the main algorithms there (not of ablation or sensitivity arms, so adding those cannot move it), with a
  stratified-bootstrap 95% CI (rliable's method).
- a missing score (no episode ended in the final stage) is shown as – and left out of means, with n counting the rest.
"""
import json
import math
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
PAPER_ENVS = ("CartPole-v1", "Acrobot-v1", "LunarLander-v3", "MountainCarContinuous-v0", "LunarLanderContinuous-v3", "BipedalWalker-v3")
# The paper's numbers (CAPO_SPEC.md, signs restored): Table 2 final-stage mean and std; Tables 3-4 thresholds and steps.
PAPER_TABLE2 = {
    "CartPole-v1": {"capo": (394.58, 4.90), "ppo": (371.73, 13.79), "a2c": (45.93, 6.29)},
    "Acrobot-v1": {"capo": (-81.51, 1.35), "ppo": (-94.77, 3.55), "a2c": (-250.27, 192.86)},
    "LunarLander-v3": {"capo": (83.79, 19.99), "ppo": (130.04, 30.02), "a2c": (-23.79, 11.47)},
    "MountainCarContinuous-v0": {"capo": (81.87, 2.03), "ppo": (83.11, 1.90), "a2c": (18.24, 58.19)},
    "LunarLanderContinuous-v3": {"capo": (88.26, 14.45), "ppo": (78.56, 29.05), "a2c": (-87.49, 25.12)},
    "BipedalWalker-v3": {"capo": (289.55, 12.71), "ppo": (224.97, 37.18), "a2c": (35.07, 78.56)},
}
THRESHOLDS = {"CartPole-v1": 380, "Acrobot-v1": -100, "LunarLander-v3": 100, "MountainCarContinuous-v0": 80,
              "LunarLanderContinuous-v3": 50, "BipedalWalker-v3": 200}
PAPER_STEPS = {"CartPole-v1": {"capo": 63e3, "ppo": 72e3}, "Acrobot-v1": {"capo": 58e3, "ppo": 99e3},
               "LunarLander-v3": {"capo": 451e3, "ppo": 121e3}, "MountainCarContinuous-v0": {"capo": 27e3, "ppo": 21e3},
               "LunarLanderContinuous-v3": {"capo": 27e3, "ppo": 65e3}, "BipedalWalker-v3": {"capo": 714e3, "ppo": 1524e3}}


@dataclass
class Args:
    results_dir: Path = ROOT / "benchmark" / "results"
    """the results store written by scripts/benchmark.py"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the presets, for the budgets section"""
    out: Path = ROOT / "benchmark" / "RESULTS.md"
    """the markdown report"""
    figures_dir: Path = ROOT / "benchmark" / "figures"
    """where the PNG figures go"""
    envs: tuple[str, ...] = PAPER_ENVS
    """environments expected in the report"""
    algos: tuple[str, ...] = ("capo", "ppo", "a2c")
    """algorithms (arms) expected in the report"""
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """seeds expected of each (environment, algorithm)"""
    ablations: tuple[str, ...] = ("capo-adv-only", "capo-clip-only", "capo-batch-mean", "capo-shuffled")
    """ablation arms (scripts/ablations.sh), compared with capo in an Ablations section when any has results"""
    cells: tuple[str, ...] = ("", "+vclip", "+term", "+term+vclip", "+ref")
    """sensitivity cells (scripts/benchmark.py +switches): PPO and CAPO compared in each, where both have results"""
    reference: str = "cleanrl-ppo"
    """the arm holding CleanRL's own ppo.py runs (scripts/import_runs.py), compared with ppo+ref"""
    final_fraction: float = 0.3
    """the share of training at the end that the final-stage return averages"""
    grid_points: int = 200
    """points of the common step grid of the learning curves"""
    window_fraction: float = 0.02
    """trailing smoothing window of the curves, as a share of the budget"""
    bootstrap: int = 10000
    """bootstrap resamples"""


# --- statistics (pure functions, tested by hand) ------------------------------------------------------
def final_stage_return(steps: np.ndarray, returns: np.ndarray, total_steps: float, final_fraction: float = 0.3) -> float:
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


def steps_to_threshold(grid: np.ndarray, mean_curve: np.ndarray, threshold: float) -> float | None:
    """The first grid step where the curve reaches the threshold; None if it never does."""
    hit = np.flatnonzero(mean_curve >= threshold)
    return float(grid[hit[0]]) if len(hit) else None


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (25% trimmed from each end, as scipy's trim_mean)."""
    x = np.sort(np.asarray(x, dtype=float))
    cut = int(0.25 * len(x))
    return float(x[cut : len(x) - cut].mean())


def welch_ci(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Welch's t interval of mean(a) - mean(b): unequal variances, Welch-Satterthwaite degrees of freedom."""
    from scipy import stats

    diff = a.mean() - b.mean()
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return float(diff), float(diff)
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = stats.t.ppf(0.5 + level / 2, df) * math.sqrt(va + vb)
    return float(diff - half), float(diff + half)


def probability_of_improvement(a: np.ndarray, b: np.ndarray) -> float:
    """rliable's P(a > b): the share of pairs (a_i, b_j) with a_i > b_j, ties counting 1/2."""
    return float(((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])).mean())


def aggregate_poi(pairs: list[tuple[np.ndarray, np.ndarray]], n: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """Mean over environments of P(a > b), with rliable's stratified-bootstrap 95% interval (each arm's seeds
    resampled independently within each environment)."""
    point = float(np.mean([probability_of_improvement(a, b) for a, b in pairs]))
    samples = [np.mean([probability_of_improvement(rng.choice(a, len(a)), rng.choice(b, len(b))) for a, b in pairs]) for _ in range(n)]
    return point, float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))


def stratified_bootstrap_iqm(groups: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """IQM over all (environment, seed) scores, with a 95% CI from resampling seeds within each environment."""
    point = iqm(np.concatenate(groups))
    samples = [iqm(np.concatenate([rng.choice(g, len(g)) for g in groups])) for _ in range(n)]
    return point, float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))


# --- loading and writing ------------------------------------------------------------------------------
REQUIRED = {"returns": list, "meta": dict}
REQUIRED_META = {"args": dict, "wall_time_s": (int, float), "sps": (int, float), "git_commit": str}


def read_result(path: Path) -> dict:
    """A result file, or one sentence on what is wrong with it."""
    try:
        r = json.loads(path.read_text())
    except json.JSONDecodeError:
        sys.exit(f"error: {path} is not valid JSON; delete it and rerun that run.")
    for fields, where in ((REQUIRED, r), (REQUIRED_META, r.get("meta") if isinstance(r, dict) else None)):
        for field, kind in fields.items():
            if not isinstance(where, dict) or not isinstance(where.get(field), kind):
                sys.exit(f"error: {path} has no valid {'meta.' if fields is REQUIRED_META else ''}{field}; it was not written by "
                         "scripts/benchmark.py or scripts/import_runs.py; delete it and rerun that run.")
    if not isinstance(r["meta"]["args"].get("total_timesteps"), int):
        sys.exit(f"error: {path} has no valid meta.args.total_timesteps; delete it and rerun that run.")
    return r


def load(args: Args, envs: list[str], algos: list[str]) -> tuple[dict, dict]:
    """The runs found, and the missing seeds of each (environment, arm)."""
    runs, missing = {}, {}
    for env_id in envs:
        for algo in algos:
            for seed in args.seeds:
                path = args.results_dir / env_id / algo / f"seed{seed}.json"
                if path.exists():
                    runs[env_id, algo, seed] = read_result(path)
                else:
                    missing.setdefault((env_id, algo), []).append(seed)
    return runs, missing


def settings_key(r: dict) -> str:
    """What must be equal across the seeds of one cell: the script and its content hash, every argument but the seed."""
    m = r["meta"]
    return json.dumps([m.get("script"), m.get("script_sha256"), (m.get("external") or {}).get("source"),
                       {k: v for k, v in m["args"].items() if k != "seed"}],
                      sort_keys=True)


def check_cells(runs: dict) -> None:
    """Refuse to average seeds made under different settings or script versions in one cell."""
    cells = {}
    for (env_id, algo, seed), r in runs.items():
        cells.setdefault((env_id, algo), {}).setdefault(settings_key(r), []).append(seed)
    for (env_id, algo), groups in cells.items():
        if len(groups) > 1:
            seeds = "; ".join(", ".join(map(str, sorted(s))) for s in groups.values())
            sys.exit(f"error: {env_id} / {algo} mixes runs made with different settings or script versions (seeds {seeds}); "
                     "rerun the stale ones (python scripts/benchmark.py ... --rerun-stale) before reporting.")


def stale_runs(runs: dict, presets: Path) -> dict:
    """(environment, arm) -> seeds whose record differs from what scripts/benchmark.py would run now."""
    import benchmark

    out, grids = {}, {}
    for (env_id, algo, seed), r in sorted(runs.items()):
        m = r["meta"]
        if "external" in m:
            continue
        key = (env_id, algo, m["args"]["total_timesteps"])
        if key not in grids:
            try:
                grids[key] = {run.seed: run for run in benchmark.build_grid(benchmark.Args(
                    algos=(algo,), envs=(env_id,), seeds=tuple(s for e, a, s in runs if (e, a) == (env_id, algo)),
                    presets=presets, total_timesteps=key[2]))}
            except SystemExit:  # the arm or environment is no longer in the presets: every such run is stale
                grids[key] = {}
        fresh = benchmark.fingerprint(grids[key][seed]) if seed in grids[key] else None
        if fresh is None or (m.get("script"), m.get("script_sha256"), m["args"]) != (fresh["script"], fresh["script_sha256"], fresh["args"]):
            out.setdefault((env_id, algo), []).append(seed)
    return out


def seed_list(seeds: list[int]) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    parts, seeds = [], sorted(seeds)
    for s in seeds:
        if parts and s == parts[-1][1] + 1:
            parts[-1][1] = s
        else:
            parts.append([s, s])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in parts)


def trained_steps(run_args: dict) -> int:
    """Steps a run actually trained: whole batches of num_envs x num_steps up to total_timesteps."""
    batch = run_args.get("num_envs", 1) * run_args.get("num_steps", 1)
    return run_args["total_timesteps"] // batch * batch


def fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or np.isnan(x) else f"{x:.{digits}f}"


def finite(vals) -> np.ndarray:
    vals = np.asarray(vals, dtype=float)
    return vals[np.isfinite(vals)]


def mean_std(vals) -> str:
    """'mean ± std (n=k)' over the finite values; one value alone; – for none."""
    v = finite(vals)
    if len(v) == 0:
        return "–"
    return f"{v.mean():.2f} ± {v.std(ddof=1):.2f} (n={len(v)})" if len(v) > 1 else f"{v[0]:.2f} (n=1)"


def diff_cells(a, b) -> tuple[str, str, str]:
    """(difference, 'Welch CI (n=na, nb)', verdict) of mean(a) - mean(b) over finite values; blanks below 2 each."""
    a, b = finite(a), finite(b)
    if len(a) < 2 or len(b) < 2:
        return "", "", ""
    lo, hi = welch_ci(a, b)
    verdict = "no" if lo <= 0 <= hi else ("yes, higher" if lo > 0 else "yes, lower")
    return f"{a.mean() - b.mean():.2f}", f"[{lo:.2f}, {hi:.2f}] (n={len(a)}, {len(b)})", verdict


def fmt_steps(x: float | None) -> str:
    return "–" if x is None else f"{x / 1e3:.0f}k"


def main(args: Args) -> None:
    # ablation and sensitivity arms are expected only on the environments where some run of them exists
    extra = [*args.ablations, *(f"{a}{c}" for c in args.cells if c for a in ("ppo", "capo")),
             *(f"capo-batch-mean{c}" for c in args.cells if c), args.reference]
    present = {(e, a) for e in args.envs for a in extra if a not in args.algos and (args.results_dir / e / a).is_dir()}
    runs, missing = load(args, list(args.envs), list(args.algos))
    for arm in dict.fromkeys(a for _, a in present):
        more, more_missing = load(args, [e for e in args.envs if (e, arm) in present], [arm])
        runs, missing = {**runs, **more}, {**missing, **more_missing}
    check_cells(runs)
    rng = np.random.default_rng(0)
    finals, curves, grids = {}, {}, {}
    for (env_id, algo, seed), r in runs.items():
        steps_returns = np.array(r["returns"], dtype=float).reshape(-1, 2)
        total = trained_steps(r["meta"]["args"])
        finals[env_id, algo, seed] = final_stage_return(steps_returns[:, 0], steps_returns[:, 1], total, args.final_fraction)
        budget = r["meta"]["args"]["total_timesteps"]
        grid = grids.setdefault(env_id, np.linspace(0, budget, args.grid_points + 1)[1:])
        if grid[-1] != budget:
            sys.exit(f"error: {env_id} has runs with different budgets ({int(grid[-1])} and {budget} steps); report them separately.")
        curves[env_id, algo, seed] = curve(steps_returns[:, 0], steps_returns[:, 1], grid, args.window_fraction * budget)

    def seeds_of(env_id, algo):
        return [s for s in args.seeds if (env_id, algo, s) in runs]

    def scores(env_id, algo):
        return np.array([finals[env_id, algo, s] for s in seeds_of(env_id, algo)])

    lines = ["# Results", "", "Generated by `python scripts/report.py` from the results store (`benchmark/results/`); "
             "do not edit by hand.", "", __doc__.split("Definitions (also written into the report):")[1].strip(), ""]
    presets = tomllib.loads(args.presets.read_text()) if args.presets.exists() else {}
    lines += ["## Budgets (scripts/presets.toml)", "", "| environment | steps | why |", "|---|---|---|"]
    lines += [f"| {e} | {presets[e]['total_timesteps']} | {presets[e].get('budget', '')} |" for e in args.envs if e in presets]
    lines += ["", "## Table 2: final-stage return", "", "| environment | algorithm | per seed | mean ± std | paper |", "|---|---|---|---|---|"]
    for env_id in args.envs:
        for algo in args.algos:
            vals = scores(env_id, algo)
            paper = PAPER_TABLE2.get(env_id, {}).get(algo)
            lines.append(f"| {env_id} | {algo} | {', '.join(fmt(v) for v in vals) or 'no runs'} | {mean_std(vals)} | "
                         f"{f'{paper[0]:.2f} ± {paper[1]:.2f}' if paper else ''} |")

    lines += ["", "## Tables 3–4: steps to the paper's threshold (seed-mean curve)", "",
              "| environment | threshold | " + " | ".join(args.algos) + " | paper CAPO | paper PPO |", "|---" * (len(args.algos) + 4) + "|"]
    mean_curves = {}
    for (env_id, algo) in {(e, a) for e, a, _ in runs}:
        cs = [curves[env_id, algo, s] for s in seeds_of(env_id, algo)]
        mean_curves[env_id, algo] = (np.mean(cs, 0), np.std(cs, 0))
    for env_id in args.envs:
        cells = []
        for algo in args.algos:
            hit = steps_to_threshold(grids[env_id], mean_curves[env_id, algo][0], THRESHOLDS[env_id]) \
                if (env_id, algo) in mean_curves and env_id in THRESHOLDS else None
            cells.append(fmt_steps(hit) if (env_id, algo) in mean_curves else "no runs")
        paper = PAPER_STEPS.get(env_id, {})
        lines.append(f"| {env_id} | {THRESHOLDS.get(env_id, '')} | " + " | ".join(cells) +
                     f" | {fmt_steps(paper.get('capo'))} | {fmt_steps(paper.get('ppo'))} |")

    base = args.algos[0]
    lines += ["", "## Is the difference real?", "",
              f"Difference in final-stage return to {base} with Welch's 95% interval (n of each arm beside it; an interval "
              f"that contains 0 means these seeds cannot tell the two apart), and the probability of improvement "
              f"P({base} > other) with its stratified-bootstrap interval.", "",
              "| environment | comparison | difference | 95% CI (n) | beyond noise? | P(improvement) [95% CI] |", "|---|---|---|---|---|---|"]
    poi_pairs = {other: [] for other in args.algos[1:]}
    for env_id in args.envs:
        for other in args.algos[1:]:
            a, b = finite(scores(env_id, base)), finite(scores(env_id, other))
            diff, ci, verdict = diff_cells(a, b)
            if diff:
                poi_pairs[other].append((a, b))
                point, lo, hi = aggregate_poi([(a, b)], min(args.bootstrap, 2000), rng)
                lines.append(f"| {env_id} | {base} − {other} | {diff} | {ci} | {verdict} | {point:.2f} [{lo:.2f}, {hi:.2f}] |")
    for other, pairs in poi_pairs.items():
        if len(pairs) > 1:
            point, lo, hi = aggregate_poi(pairs, min(args.bootstrap, 2000), rng)
            lines.append(f"| all {len(pairs)} above | P({base} > {other}), mean over environments | | | | {point:.2f} [{lo:.2f}, {hi:.2f}] |")
    envs_full = [e for e in args.envs if all(len(finite(scores(e, a))) > 0 for a in args.algos)]
    if envs_full:
        lines += ["", f"Interquartile mean across {', '.join(envs_full)} of final-stage returns normalised per environment "
                  f"to [0, 1] by the lowest and highest run of {', '.join(args.algos)} there; 95% stratified-bootstrap CI.", "",
                  "| algorithm | IQM | 95% CI |", "|---|---|---|"]
        for algo in args.algos:
            groups = []
            for env_id in envs_full:
                every = np.concatenate([finite(scores(env_id, a)) for a in args.algos])
                lo, hi = every.min(), every.max()
                groups.append((finite(scores(env_id, algo)) - lo) / max(hi - lo, 1e-12))
            point, ci_lo, ci_hi = stratified_bootstrap_iqm(groups, min(args.bootstrap, 2000), rng)
            lines.append(f"| {algo} | {point:.3f} | [{ci_lo:.3f}, {ci_hi:.3f}] |")

    ref_envs = [e for e in args.envs if seeds_of(e, args.reference)]
    if ref_envs:
        lines += ["", "## Reference PPO: ours beside CleanRL's own ppo.py", "",
                  f"`{args.reference}` is CleanRL's `ppo.py` run unchanged in its own environment (gymnasium 0.29.1), imported "
                  "from its TensorBoard events by `scripts/import_runs.py`; `ppo+ref` is `ppo_discrete.py` with the flags "
                  "that make it CleanRL's algorithm (`--truncation terminal --clip-vloss --vf-coef 0.25 --norm-adv-scope "
                  "minibatch`); `ppo` is ours at its defaults. Same seeds, same metric.", "",
                  "| environment | arm | per seed | mean ± std | arm − CleanRL | 95% CI (n) | beyond noise? |", "|---|---|---|---|---|---|---|"]
        for env_id in ref_envs:
            ref = scores(env_id, args.reference)
            for arm in (args.reference, "ppo+ref", "ppo"):
                vals = scores(env_id, arm)
                diff, ci, verdict = diff_cells(vals, ref) if arm != args.reference else ("", "", "")
                lines.append(f"| {env_id} | {arm} | {', '.join(fmt(v) for v in vals) or 'no runs'} | {mean_std(vals)} | {diff} | {ci} | {verdict} |")

    sens_envs = [e for e in args.envs if any(seeds_of(e, f"capo{c}") and seeds_of(e, f"ppo{c}") for c in args.cells if c)]
    if sens_envs:
        lines += ["", "## Sensitivity: CAPO − PPO under the choices the paper does not pin", "",
                  "Each cell changes what PPO and CAPO share (`scripts/benchmark.py` arms): `+vclip` CleanRL's value loss "
                  "(clipped to V_old ± clip_coef, halved: `--clip-vloss --vf-coef 0.25`), `+term` time limits as terminations "
                  "(`--truncation terminal`), `+ref` both plus per-minibatch advantage normalisation (CleanRL's ppo.py). "
                  "`capo-batch-mean` rows give every sample its batch's mean omega: the same average horizon and clip "
                  "without the per-sample signal.", "",
                  "| environment | cell | PPO | CAPO | CAPO − PPO | 95% CI (n) | beyond noise? | P(CAPO > PPO) [95% CI] |",
                  "|---|---|---|---|---|---|---|---|"]
        for env_id in sens_envs:
            for c in args.cells:
                ppo, capo = scores(env_id, f"ppo{c}"), scores(env_id, f"capo{c}")
                if not (len(ppo) and len(capo)):
                    continue
                diff, ci, verdict = diff_cells(capo, ppo)
                poi = ""
                if diff:
                    point, lo, hi = aggregate_poi([(finite(capo), finite(ppo))], min(args.bootstrap, 2000), rng)
                    poi = f"{point:.2f} [{lo:.2f}, {hi:.2f}]"
                lines.append(f"| {env_id} | {c[1:] or 'defaults'} | {mean_std(ppo)} | {mean_std(capo)} | {diff} | {ci} | {verdict} | {poi} |")
                control = scores(env_id, f"capo-batch-mean{c}")
                if len(control):
                    diff, ci, verdict = diff_cells(capo, control)
                    lines.append(f"| {env_id} | {c[1:] or 'defaults'}: capo-batch-mean | | {mean_std(control)} | "
                                 f"CAPO − batch-mean {diff} | {ci} | {verdict} | |")

    ablation_envs = [e for e in args.envs if any(seeds_of(e, a) for a in args.ablations)]
    if ablation_envs:
        lines += ["", "## Ablations", "", "CAPO with one part switched off (`scripts/ablations.sh`): `capo-adv-only` keeps the fused "
                  "advantage with the fixed clip 0.2, `capo-clip-only` keeps the per-sample clip with GAE(0.95), `capo-batch-mean` "
                  "gives every sample the batch-mean omega, `capo-shuffled` permutes omega across the batch. Difference to capo "
                  "with Welch's 95% interval over seeds.", "",
                  "| environment | arm | per seed | mean ± std | arm − capo | 95% CI (n) | beyond noise? |", "|---|---|---|---|---|---|---|"]
        for env_id in ablation_envs:
            base_vals = scores(env_id, "capo")
            for arm in ["capo", *args.ablations, *[a for a in args.algos if a != "capo"]]:
                vals = scores(env_id, arm)
                if not len(vals):
                    lines.append(f"| {env_id} | {arm} | no runs | | | | |")
                    continue
                diff, ci, verdict = diff_cells(vals, base_vals) if arm != "capo" else ("", "", "")
                lines.append(f"| {env_id} | {arm} | {', '.join(fmt(v) for v in vals)} | {mean_std(vals)} | {diff} | {ci} | {verdict} |")

    lines += ["", "## Missing runs", ""]
    if missing:
        lines += ["| environment | arm | missing seeds |", "|---|---|---|"]
        lines += [f"| {e} | {a} | {seed_list(s)} |" for (e, a), s in missing.items()]
    else:
        lines.append("none")
    stale = stale_runs(runs, args.presets)
    lines += ["", "## Stale runs", "", "Runs whose record (script version, settings) differs from what `scripts/benchmark.py` "
              "would run now; they are reported as they were made, and `--rerun-stale` replaces them.", ""]
    if stale:
        lines += ["| environment | arm | seeds |", "|---|---|---|"] + [f"| {e} | {a} | {seed_list(s)} |" for (e, a), s in sorted(stale.items())]
    else:
        lines.append("none")
    lines += ["", "## Runs", "", "| environment | algorithm | seed | steps | wall time (s) | SPS | commit |", "|---|---|---|---|---|---|---|"]
    for (env_id, algo, seed), r in sorted(runs.items()):
        m = r["meta"]
        lines.append(f"| {env_id} | {algo} | {seed} | {m['args']['total_timesteps']} | {m['wall_time_s']} | {m['sps']:.0f} | {m['git_commit'][:8]} |")

    figures = plot(args, runs, grids, mean_curves, [c for c in args.cells if any(seeds_of(e, f"capo{c}") for e in sens_envs)] if sens_envs else [])
    lines += ["", "## Figures", ""] + [f"![{f.stem}](figures/{f.name})" for f in figures]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out} ({len(runs)} runs, {sum(map(len, missing.values()))} missing, "
          f"{sum(map(len, stale.values()))} stale) and {len(figures)} figures")


def plot(args: Args, runs: dict, grids: dict, mean_curves: dict, cells: list[str]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e in args.envs if e in grids]
    if not envs:
        return []
    args.figures_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.5), squeeze=False)
    for ax, env_id in zip(axes[0], envs):
        for algo in args.algos:
            if (env_id, algo) in mean_curves:
                mean, std = mean_curves[env_id, algo]
                ax.plot(grids[env_id], mean, label=algo)
                ax.fill_between(grids[env_id], mean - std, mean + std, alpha=0.2)
        ax.set(title=env_id, xlabel="environment steps", ylabel="episodic return")
        ax.legend()
    fig.tight_layout()
    paths = [args.figures_dir / "figure4_returns.png"]
    fig.savefig(paths[0], dpi=80)
    plt.close(fig)

    mech = [e for e in envs if any("mechanism" in r for (en, _, _), r in runs.items() if en == e)]
    if mech:
        fig, axes = plt.subplots(1, len(mech), figsize=(4.5 * len(mech), 3.5), squeeze=False)
        for ax, env_id in zip(axes[0], mech):
            for algo in args.algos:
                rows = [np.array(r["mechanism"]["rows"]) for (e, a, _), r in runs.items() if e == env_id and a == algo and "mechanism" in r]
                if rows:
                    n = min(len(x) for x in rows)
                    mean = np.mean([x[:n] for x in rows], 0)
                    ax.plot(mean[:, 0], mean[:, 1], label=f"{algo} mean omega")
                    ax.plot(mean[:, 0], mean[:, 3], "--", label=f"{algo} mean eps_t")
            ax.set(title=env_id, xlabel="environment steps", ylim=(0, 1))
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(args.figures_dir / "capo_mechanism.png")
        fig.savefig(paths[-1], dpi=80)
        plt.close(fig)

    sens = [e for e in envs if any((e, f"capo{c}") in mean_curves for c in cells if c)]
    if sens:
        fig, axes = plt.subplots(len(sens), len(cells), figsize=(3.6 * len(cells), 3.0 * len(sens)), squeeze=False)
        for row, env_id in zip(axes, sens):
            for ax, c in zip(row, cells):
                for arm in (f"ppo{c}", f"capo{c}", f"capo-batch-mean{c}"):
                    if (env_id, arm) in mean_curves:
                        mean, std = mean_curves[env_id, arm]
                        n = sum(1 for e, a, _ in runs if e == env_id and a == arm)
                        ax.plot(grids[env_id], mean, label=f"{arm.split('+')[0]} (n={n})")
                        ax.fill_between(grids[env_id], mean - std, mean + std, alpha=0.15)
                ax.set(title=f"{env_id} {c[1:] or 'defaults'}", xlabel="environment steps")
                ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(args.figures_dir / "sensitivity.png")
        fig.savefig(paths[-1], dpi=70)
        plt.close(fig)
    return paths


if __name__ == "__main__":
    main(tyro.cli(Args))
