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
- intervals: 95% percentile bootstrap over seeds (CAPO - PPO per environment), and the interquartile mean of
  min-max normalised final-stage returns across environments with stratified bootstrap CIs (rliable's method).
"""
import json
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parent.parent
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


def bootstrap_diff_ci(a: np.ndarray, b: np.ndarray, n: int, rng: np.random.Generator) -> tuple[float, float]:
    """95% percentile bootstrap interval of mean(a) - mean(b), resampling each group's seeds."""
    da = rng.choice(a, (n, len(a))).mean(1) - rng.choice(b, (n, len(b))).mean(1)
    return float(np.percentile(da, 2.5)), float(np.percentile(da, 97.5))


def stratified_bootstrap_iqm(groups: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """IQM over all (environment, seed) scores, with a 95% CI from resampling seeds within each environment."""
    point = iqm(np.concatenate(groups))
    samples = [iqm(np.concatenate([rng.choice(g, len(g)) for g in groups])) for _ in range(n)]
    return point, float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))


# --- loading and writing ------------------------------------------------------------------------------
def load(args: Args, envs: list[str], algos: list[str]) -> tuple[dict, list[str]]:
    runs, missing = {}, []
    for env_id in envs:
        for algo in algos:
            for seed in args.seeds:
                path = args.results_dir / env_id / algo / f"seed{seed}.json"
                if not path.exists():
                    missing.append(f"{env_id} / {algo} / seed {seed}")
                    continue
                try:
                    runs[env_id, algo, seed] = json.loads(path.read_text())
                except json.JSONDecodeError:
                    sys.exit(f"error: {path} is not valid JSON; delete it and rerun that run.")
    return runs, missing


def trained_steps(run_args: dict) -> int:
    """Steps a run actually trained: whole batches of num_envs x num_steps up to total_timesteps."""
    batch = run_args.get("num_envs", 1) * run_args.get("num_steps", 1)
    return run_args["total_timesteps"] // batch * batch


def fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or np.isnan(x) else f"{x:.{digits}f}"


def fmt_steps(x: float | None) -> str:
    return "–" if x is None else f"{x / 1e3:.0f}k"


def main(args: Args) -> None:
    # ablation arms are expected only on the environments where some ablation run exists
    present = {(e, a) for e in args.envs for a in args.ablations if a not in args.algos and (args.results_dir / e / a).is_dir()}
    ablations = [a for a in args.ablations if any((e, a) in present for e in args.envs)]
    runs, missing = load(args, list(args.envs), list(args.algos))
    more, more_missing = load(args, [e for e in args.envs if any((e, a) in present for a in ablations)], ablations)
    runs, missing = {**runs, **more}, missing + more_missing
    rng = np.random.default_rng(0)
    finals, curves, grids = {}, {}, {}
    for (env_id, algo, seed), r in runs.items():
        steps_returns = np.array(r["returns"], dtype=float).reshape(-1, 2)
        total = trained_steps(r["meta"]["args"])
        finals[env_id, algo, seed] = final_stage_return(steps_returns[:, 0], steps_returns[:, 1], total, args.final_fraction)
        grid = grids.setdefault(env_id, np.linspace(0, total, args.grid_points + 1)[1:])
        curves[env_id, algo, seed] = curve(steps_returns[:, 0], steps_returns[:, 1], grid, args.window_fraction * total)

    def seeds_of(env_id, algo):
        return [s for s in args.seeds if (env_id, algo, s) in runs]

    lines = ["# Results", "", "Generated by `python scripts/report.py` from the results store (`benchmark/results/`); "
             "do not edit by hand.", "", __doc__.split("Definitions (also written into the report):")[1].strip(), ""]
    presets = tomllib.loads(args.presets.read_text()) if args.presets.exists() else {}
    lines += ["## Budgets (scripts/presets.toml)", "", "| environment | steps | why |", "|---|---|---|"]
    lines += [f"| {e} | {presets[e]['total_timesteps']} | {presets[e].get('budget', '')} |" for e in args.envs if e in presets]
    lines += ["", "## Table 2: final-stage return", "", "| environment | algorithm | per seed | mean ± std | paper |", "|---|---|---|---|---|"]
    for env_id in args.envs:
        for algo in args.algos:
            vals = [finals[env_id, algo, s] for s in seeds_of(env_id, algo)]
            per_seed = ", ".join(fmt(v) for v in vals) or "no runs"
            mean_std = f"{np.mean(vals):.2f} ± {np.std(vals, ddof=1):.2f} (n={len(vals)})" if len(vals) > 1 else fmt(vals[0] if vals else None)
            paper = PAPER_TABLE2.get(env_id, {}).get(algo)
            lines.append(f"| {env_id} | {algo} | {per_seed} | {mean_std} | {f'{paper[0]:.2f} ± {paper[1]:.2f}' if paper else ''} |")

    lines += ["", "## Tables 3–4: steps to the paper's threshold (seed-mean curve)", "",
              "| environment | threshold | " + " | ".join(args.algos) + " | paper CAPO | paper PPO |", "|---" * (len(args.algos) + 4) + "|"]
    mean_curves = {}
    for env_id in args.envs:
        cells = []
        for algo in args.algos:
            cs = [curves[env_id, algo, s] for s in seeds_of(env_id, algo)]
            if cs:
                mean_curves[env_id, algo] = (np.mean(cs, 0), np.std(cs, 0))
            hit = steps_to_threshold(grids[env_id], mean_curves[env_id, algo][0], THRESHOLDS[env_id]) if cs and env_id in THRESHOLDS else None
            cells.append(fmt_steps(hit) if cs else "no runs")
        paper = PAPER_STEPS.get(env_id, {})
        lines.append(f"| {env_id} | {THRESHOLDS.get(env_id, '')} | " + " | ".join(cells) +
                     f" | {fmt_steps(paper.get('capo'))} | {fmt_steps(paper.get('ppo'))} |")

    lines += ["", "## Is the difference real?", ""]
    base = args.algos[0]
    lines += [f"Difference in final-stage return to {base}, with a 95% bootstrap interval over seeds "
              "(an interval that contains 0 means these seeds cannot tell the two apart).", "",
              "| environment | comparison | difference | 95% CI |", "|---|---|---|---|"]
    for env_id in args.envs:
        for other in args.algos[1:]:
            a = np.array([finals[env_id, base, s] for s in seeds_of(env_id, base)])
            b = np.array([finals[env_id, other, s] for s in seeds_of(env_id, other)])
            if len(a) > 1 and len(b) > 1:
                lo, hi = bootstrap_diff_ci(a, b, args.bootstrap, rng)
                lines.append(f"| {env_id} | {base} − {other} | {a.mean() - b.mean():.2f} | [{lo:.2f}, {hi:.2f}] |")
    envs_full = [e for e in args.envs if all(len(seeds_of(e, a)) > 0 for a in args.algos)]
    if envs_full:
        lines += ["", f"Interquartile mean across {', '.join(envs_full)} of final-stage returns normalised per environment "
                  "to [0, 1] by the lowest and highest run of any algorithm there; 95% stratified-bootstrap CI.", "",
                  "| algorithm | IQM | 95% CI |", "|---|---|---|"]
        for algo in args.algos:
            groups = []
            for env_id in envs_full:
                every = np.array([v for (e, _, _), v in finals.items() if e == env_id])
                lo, hi = every.min(), every.max()
                groups.append((np.array([finals[env_id, algo, s] for s in seeds_of(env_id, algo)]) - lo) / max(hi - lo, 1e-12))
            point, ci_lo, ci_hi = stratified_bootstrap_iqm(groups, min(args.bootstrap, 2000), rng)
            lines.append(f"| {algo} | {point:.3f} | [{ci_lo:.3f}, {ci_hi:.3f}] |")

    if ablations:
        lines += ["", "## Ablations", "", "CAPO with one part switched off (`scripts/ablations.sh`): `capo-adv-only` keeps the fused "
                  "advantage with the fixed clip 0.2, `capo-clip-only` keeps the per-sample clip with GAE(0.95), `capo-batch-mean` "
                  "gives every sample the batch-mean omega, `capo-shuffled` permutes omega across the batch. Difference to capo "
                  "with a 95% bootstrap interval over seeds.", "",
                  "| environment | arm | per seed | mean ± std | arm − capo | 95% CI |", "|---|---|---|---|---|---|"]
        for env_id in [e for e in args.envs if any(seeds_of(e, a) for a in ablations)]:
            base_vals = np.array([finals[env_id, "capo", s] for s in seeds_of(env_id, "capo")])
            for arm in ["capo", *ablations, *[a for a in args.algos if a not in ("capo",)]]:
                vals = np.array([finals[env_id, arm, s] for s in seeds_of(env_id, arm)])
                if not len(vals):
                    lines.append(f"| {env_id} | {arm} | no runs | | | |")
                    continue
                spread = f"{vals.mean():.2f} ± {vals.std(ddof=1):.2f}" if len(vals) > 1 else fmt(vals[0])
                diff = ci = ""
                if arm != "capo" and len(vals) > 1 and len(base_vals) > 1:
                    lo, hi = bootstrap_diff_ci(vals, base_vals, args.bootstrap, rng)
                    diff, ci = f"{vals.mean() - base_vals.mean():.2f}", f"[{lo:.2f}, {hi:.2f}]"
                lines.append(f"| {env_id} | {arm} | {', '.join(fmt(v) for v in vals)} | {spread} | {diff} | {ci} |")

    lines += ["", "## Missing runs", ""] + ([f"- {m}" for m in missing] or ["none"])
    lines += ["", "## Runs", "", "| environment | algorithm | seed | steps | wall time (s) | SPS | commit |", "|---|---|---|---|---|---|---|"]
    for (env_id, algo, seed), r in sorted(runs.items()):
        m = r["meta"]
        lines.append(f"| {env_id} | {algo} | {seed} | {m['args']['total_timesteps']} | {m['wall_time_s']} | {m['sps']:.0f} | {m['git_commit'][:8]} |")

    figures = plot(args, runs, grids, mean_curves)
    lines += ["", "## Figures", ""] + [f"![{f.stem}](figures/{f.name})" for f in figures]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out} ({len(runs)} runs, {len(missing)} missing) and {len(figures)} figures")


def plot(args: Args, runs: dict, grids: dict, mean_curves: dict) -> list[Path]:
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
    return paths


if __name__ == "__main__":
    main(tyro.cli(Args))
