"""Turn the results store into the paper's Table 2, Tables 3-4 and Figure 4 beside the paper's own numbers, and a
verdict per environment: does CAPO beat PPO, and is it the coherence signal?

    python scripts/report.py                      # benchmark/results -> benchmark/RESULTS.md + benchmark/figures/
    python scripts/report.py --out /tmp/r/RESULTS.md --figures-dir /tmp/r/figures
    python scripts/report.py --envs CartPole-v1 Acrobot-v1 --seeds 1 2 3

Definitions (also written into the report):
- final-stage return: the mean return of the episodes that ended after 0.7 x the run's budget, the total_timesteps it
  records in meta.args (the last 30% of the budget, however the batch size rounds the steps actually trained); then
  mean and sample std (ddof 1) over seeds. It is the one score of a run in every table, note and comparison.
- seeds: every seed in the store unless --seeds names some; each cell says which seeds it has.
- deterministic evaluation: a run's final policy evaluated after training (scripts/evaluate.py's method: argmax or
  Gaussian mean, frozen normalisation statistics, result["evaluation"]); mean over its episodes, then mean and sample
  std over seeds. Runs made before the evaluation was recorded show —.
- learning curve: on a grid of `grid_points` steps from 0 to the budget, the mean return of the episodes that
  ended in the trailing window of `window_fraction` x budget, carried forward where no episode ended; the
  seed-mean curve averages seeds on that grid, its band is ± the sample std (ddof 1) over seeds. Steps to
  threshold: the first grid step where the seed-mean curve reaches the paper's threshold. Curves are built from
  episodes that have ended, so early on they see only the short episodes; where short means successful
  (MountainCarContinuous) the first points and the steps to threshold are optimistic.
- differences: Welch's 95% t interval of mean(a) - mean(b) over seeds (unequal variances, Welch-Satterthwaite degrees
  of freedom), with n of each group beside it. At 3-10 seeds a percentile bootstrap has few distinct resamples
  (10 at n = 3) and its intervals are too narrow; Welch's interval keeps close to its nominal coverage at small n
  for roughly normal scores and says so honestly by widening (its t quantile at 2 degrees of freedom is 4.3). The
  paper's own difference gets the same interval from its mean ± std at its 6 seeds.
- probability of improvement P(a > b) (rliable, Agarwal et al. 2021): the share of seed pairs (i, j) with
  a_i > b_j, ties counting 1/2; per environment, and aggregated as the mean over environments. Its 95% interval is
  rliable's stratified bootstrap (seeds resampled within each environment and arm, percentile interval), which at
  small n is optimistic; read it with the n beside it.
- IQM: per environment, the interquartile mean of the final-stage returns normalised to [0, 1] by the lowest and
  highest run there of the arms of one setting (capo, ppo, a2c; or capo+ref, ppo+ref; never ablation or sensitivity
  arms, so adding those cannot move it), over the environments where all of these arms have scores; then the mean of
  the per-environment IQMs, so that every environment weighs the same whatever its number of seeds. Its 95% CI is
  the stratified bootstrap (seeds resampled within each environment).
- bootstraps: every interval draws --bootstrap resamples from a generator seeded by the comparison's name, so one
  comparison prints one interval wherever it appears.
- a missing score (no episode ended in the final stage) is shown as – and left out of means, with n counting the rest.
- stale: a run whose record differs from what `scripts/benchmark.py` would run now (its `staleness`). A cell with
  current runs averages those only and names its stale seeds; a cell whose every run is stale is reported as it was
  made, its seeds named stale.
"""

import hashlib
import json
import math
import os
import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
PAPER_ENVS = (
    "CartPole-v1",
    "Acrobot-v1",
    "LunarLander-v3",
    "MountainCarContinuous-v0",
    "LunarLanderContinuous-v3",
    "BipedalWalker-v3",
)
# The paper's numbers (CAPO_SPEC.md, signs restored): Table 2 final-stage mean and std over its 6 seeds; Tables 3-4
# thresholds and steps.
PAPER_SEEDS = 6
PAPER_TABLE2 = {
    "CartPole-v1": {"capo": (394.58, 4.90), "ppo": (371.73, 13.79), "a2c": (45.93, 6.29)},
    "Acrobot-v1": {"capo": (-81.51, 1.35), "ppo": (-94.77, 3.55), "a2c": (-250.27, 192.86)},
    "LunarLander-v3": {"capo": (83.79, 19.99), "ppo": (130.04, 30.02), "a2c": (-23.79, 11.47)},
    "MountainCarContinuous-v0": {"capo": (81.87, 2.03), "ppo": (83.11, 1.90), "a2c": (18.24, 58.19)},
    "LunarLanderContinuous-v3": {"capo": (88.26, 14.45), "ppo": (78.56, 29.05), "a2c": (-87.49, 25.12)},
    "BipedalWalker-v3": {"capo": (289.55, 12.71), "ppo": (224.97, 37.18), "a2c": (35.07, 78.56)},
}
THRESHOLDS = {
    "CartPole-v1": 380,
    "Acrobot-v1": -100,
    "LunarLander-v3": 100,
    "MountainCarContinuous-v0": 80,
    "LunarLanderContinuous-v3": 50,
    "BipedalWalker-v3": 200,
}
PAPER_STEPS = {
    "CartPole-v1": {"capo": 63e3, "ppo": 72e3},
    "Acrobot-v1": {"capo": 58e3, "ppo": 99e3},
    "LunarLander-v3": {"capo": 451e3, "ppo": 121e3},
    "MountainCarContinuous-v0": {"capo": 27e3, "ppo": 21e3},
    "LunarLanderContinuous-v3": {"capo": 27e3, "ppo": 65e3},
    "BipedalWalker-v3": {"capo": 714e3, "ppo": 1524e3},
}
# RL Zoo's PPO, for comparison with the deterministic evaluation: DLR-RM/rl-baselines3-zoo benchmark.md (one trained
# agent each, deterministic policy, evaluated over ~150k steps), on the -v2 environments, each at its own budget.
RL_ZOO_PPO = {
    "LunarLander-v3": ("LunarLander-v2", 242.119, 31.823, "1M"),
    "LunarLanderContinuous-v3": ("LunarLanderContinuous-v2", 270.863, 32.072, "1M"),
    "BipedalWalker-v3": ("BipedalWalker-v3", 213.299, 129.490, "5M"),
}
# Beyond the paper (issue 25): MuJoCo locomotion under the reference PPO only, never in the paper's tables or its IQM.
BEYOND_ENVS = ("Hopper-v4", "Walker2d-v4", "HalfCheetah-v4", "InvertedPendulum-v4", "Humanoid-v4", "Pusher-v5")
BEYOND_ARMS = ("ppo+ref", "capo+ref")
# CleanRL's published ppo_continuous_action.py on MuJoCo v4 (docs/benchmark/ppo_continuous_action.md, included in
# docs/rl-algorithms/ppo.md; tag pr-424, 3 seeds, 1M steps). Open RL Benchmark (openrlbenchmark/rlops.py) scores a run
# by the plain mean of its last 100 logged charts/episodic_return values (training episodes), and prints mean ± np.std
# over seeds: the population std (ddof 0), turned into the sample std before Welch's interval.
CLEANRL_MUJOCO = {
    "Hopper-v4": (2382.86, 271.74),
    "Walker2d-v4": (2287.95, 571.78),
    "HalfCheetah-v4": (1442.64, 46.03),
    "InvertedPendulum-v4": (963.09, 22.20),
    "Humanoid-v4": (716.11, 49.08),
    "Pusher-v5": (-40.38, 7.15),
}
# CleanRL's Pusher figure is Pusher-v4's under mujoco 2.x; gymnasium refuses Pusher-v4 under mujoco 3, so ours is Pusher-v5
CLEANRL_OTHER_VERSION = {"Pusher-v5": "Pusher-v4, mujoco 2.x"}
CLEANRL_SEEDS, CLEANRL_LAST_EPISODES = 3, 100
README_START = "<!-- verdict: generated by scripts/report.py from the results store; do not edit by hand -->"
README_END = "<!-- /verdict -->"
# The two settings of the verdict: CAPO and PPO at the paper's literal settings, and both under the reference PPO.
SETTINGS = {"": "paper's settings", "+ref": "reference PPO"}
IN_SETTING = {"": "at the paper's settings", "+ref": "under the reference PPO"}
GRID_EXTRAS_ENV = "CartPole-v1"  # where the grid also reruns the sensitivity and ablation arms already in the store
FOLLOW_UPS = (  # issue 26 (why CAPO loses), seeds 1-10: LunarLander-v3's halves of CAPO under the reference PPO,
    # Acrobot-v1's ablations, PPO at CAPO's own two lambda on the paper's environments other than BipedalWalker-v3
    [("LunarLander-v3", f"{a}+ref") for a in ("capo-adv-only", "capo-clip-only", "capo-shuffled")]
    + [("Acrobot-v1", a) for a in ("capo-adv-only", "capo-clip-only", "capo-batch-mean", "capo-shuffled")]
    + [
        (e, a)
        for e in PAPER_ENVS
        if e != "BipedalWalker-v3"
        for a in ("ppo+lam85", "ppo+lam97", "ppo+lam85+ref", "ppo+lam97+ref")
    ]
)
# One colour per algorithm in every figure, one line style per setting (+switches) it runs under.
COLOURS = {
    "capo": "tab:blue",
    "ppo": "tab:orange",
    "a2c": "tab:green",
    "capo-batch-mean": "tab:purple",
    "capo-adv-only": "tab:brown",
    "capo-clip-only": "tab:pink",
    "capo-shuffled": "tab:olive",
    "cleanrl-ppo": "tab:gray",
}
LINESTYLES = {"": "-", "+ref": "--", "+term": ":", "+vclip": "-.", "+term+vclip": (0, (6, 2, 1, 2, 1, 2))}


@dataclass
class Args:
    results_dir: Path = ROOT / "benchmark" / "results"
    """the results store written by scripts/benchmark.py"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the presets, for the budgets section and the staleness check"""
    out: Path = ROOT / "benchmark" / "RESULTS.md"
    """the markdown report"""
    figures_dir: Path = ROOT / "benchmark" / "figures"
    """where the PNG figures go"""
    envs: tuple[str, ...] = PAPER_ENVS
    """environments expected in the report"""
    algos: tuple[str, ...] = ("capo", "ppo", "a2c", "ppo+ref", "capo+ref")
    """arms of Table 2, Tables 3-4, Figure 4 and the IQM, expected on every environment"""
    seeds: tuple[int, ...] | None = None
    """seeds to report and expect of every arm; default: every seed in the store, expected against issue 17's grid"""
    ablations: tuple[str, ...] = ("capo-adv-only", "capo-clip-only", "capo-batch-mean", "capo-shuffled")
    """ablation arms (scripts/ablations.sh), compared with capo in an Ablations section when any has results"""
    cells: tuple[str, ...] = ("", "+vclip", "+term", "+term+vclip", "+ref")
    """sensitivity cells (scripts/benchmark.py +switches): PPO and CAPO compared in each, where both have results"""
    reference: str = "cleanrl-ppo"
    """the arm holding CleanRL's own ppo.py runs (scripts/import_runs.py), compared with ppo+ref"""
    continuous_reference_dir: Path = ROOT / "benchmark" / "cleanrl_continuous"
    """a store of its own (its budget is not the grid's) with CleanRL's ppo_continuous_action.py beside ppo+ref"""
    continuous_reference: str = "cleanrl-ppo-continuous"
    """the arm in that store holding CleanRL's own ppo_continuous_action.py runs"""
    final_fraction: float = 0.3
    """the share of the budget at the end that the final-stage return averages"""
    grid_points: int = 200
    """points of the common step grid of the learning curves"""
    window_fraction: float = 0.02
    """trailing smoothing window of the curves, as a share of the budget"""
    bootstrap: int = 10000
    """resamples of every bootstrap interval"""
    beyond_envs: tuple[str, ...] = BEYOND_ENVS
    """environments beyond the paper (MuJoCo), reported in a part of their own under the reference PPO only"""
    readme: Path | None = None
    """a file whose block between README_START and README_END gets the short verdict table; default: the project's
    README.md when --out is the default report (benchmark/RESULTS.md), else none"""


# --- statistics (pure functions, tested by hand) ------------------------------------------------------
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


# --- loading --------------------------------------------------------------------------------------------
REQUIRED = {"returns": list, "meta": dict}
REQUIRED_META = {"args": dict, "wall_time_s": (int, float), "sps": (int, float), "git_commit": str}
REQUIRED_EVALUATION = {"episodes": int, "mean": (int, float), "std": (int, float), "returns": list, "env_seed": int}


def read_result(path: Path) -> dict:
    """A result file, or one sentence on what is wrong with it."""
    try:
        r = json.loads(path.read_text())
    except json.JSONDecodeError:
        sys.exit(f"error: {path} is not valid JSON; delete it and rerun that run.")
    for fields, where in ((REQUIRED, r), (REQUIRED_META, r.get("meta") if isinstance(r, dict) else None)):
        for field, kind in fields.items():
            if not isinstance(where, dict) or not isinstance(where.get(field), kind):
                sys.exit(
                    f"error: {path} has no valid {'meta.' if fields is REQUIRED_META else ''}{field}; it was not written by "
                    "scripts/benchmark.py or scripts/import_runs.py; delete it and rerun that run."
                )
    if not isinstance(r["meta"]["args"].get("total_timesteps"), int):
        sys.exit(f"error: {path} has no valid meta.args.total_timesteps; delete it and rerun that run.")
    if "evaluation" in r:
        e = r["evaluation"]
        if not (
            isinstance(e, dict)
            and all(isinstance(e.get(k), kind) for k, kind in REQUIRED_EVALUATION.items())
            and e["deterministic"] is True
            and e["episodes"] == len(e["returns"]) > 0
        ):
            sys.exit(
                f"error: {path} has an evaluation that is not a deterministic one of {{episodes, mean, std, returns, "
                "env_seed}; delete it and rerun that run."
            )
    return r


def scan_store(results_dir: Path, envs: tuple[str, ...]) -> dict[tuple[str, str], list[int]]:
    """(environment, arm) -> the seeds with a result file, for every arm folder in the store."""
    cells = {}
    for env_id in envs:
        for arm_dir in sorted(p for p in (results_dir / env_id).glob("*") if p.is_dir()):
            seeds = sorted(int(m[1]) for p in arm_dir.iterdir() if (m := re.fullmatch(r"seed(\d+)\.json", p.name)))
            if seeds:
                cells[env_id, arm_dir.name] = seeds
    return cells


def settings_key(r: dict) -> str:
    """What must be equal across the seeds of one cell: the script (or the imported source) and every argument but the
    seed. A run made by another version of the script is named stale instead (stale_runs)."""
    m = r["meta"]
    return json.dumps(
        [m.get("script"), (m.get("external") or {}).get("source"), {k: v for k, v in m["args"].items() if k != "seed"}],
        sort_keys=True,
    )


def check_cells(runs: dict) -> None:
    """Refuse to average seeds made under different settings in one cell."""
    cells = {}
    for (env_id, algo, seed), r in runs.items():
        cells.setdefault((env_id, algo), {}).setdefault(settings_key(r), []).append(seed)
    for (env_id, algo), groups in cells.items():
        if len(groups) > 1:
            seeds = "; ".join(", ".join(map(str, sorted(s))) for s in groups.values())
            sys.exit(
                f"error: {env_id} / {algo} mixes runs made with different settings or script versions (seeds {seeds}); "
                "rerun the stale ones (python scripts/benchmark.py ... --rerun-stale) before reporting."
            )


def current_first(runs: dict, stale: dict) -> dict:
    """A cell with current runs averages those only (its stale seeds are named, not averaged: a sweep half way
    through); a cell whose every run is stale is reported as it was made, its seeds named stale, unless its runs
    were made under different settings: then it is not averaged at all (its seeds are still listed as stale)."""
    current = {(e, a) for (e, a, seed) in runs if seed not in stale.get((e, a), {})}
    keys = {}
    for (e, a, _), r in runs.items():
        keys.setdefault((e, a), set()).add(settings_key(r))
    return {
        (e, a, seed): r
        for (e, a, seed), r in runs.items()
        if seed not in stale.get((e, a), {}) or ((e, a) not in current and len(keys[e, a]) == 1)
    }


def stale_runs(runs: dict, presets: Path, results_dir: Path) -> dict[tuple[str, str], dict[int, str]]:
    """(environment, arm) -> {seed: why} for the runs whose record differs from what scripts/benchmark.py would run
    now at the run's own budget (benchmark.staleness). Imported runs (meta.external) are not the runner's."""
    import benchmark

    out, grids = {}, {}
    for (env_id, algo, seed), r in sorted(runs.items()):
        m = r["meta"]
        if "external" in m:
            continue
        key = (env_id, algo, m["args"]["total_timesteps"])
        if key not in grids:
            try:
                grids[key] = {
                    run.seed: run
                    for run in benchmark.build_grid(
                        benchmark.Args(
                            algos=(algo,),
                            envs=(env_id,),
                            seeds=tuple(s for e, a, s in runs if (e, a) == (env_id, algo)),
                            presets=presets,
                            total_timesteps=key[2],
                        )
                    )
                }
            except SystemExit:  # the arm or environment is no longer in the presets: every such run is stale
                grids[key] = {}
        run = grids[key].get(seed)
        why = (
            benchmark.staleness(run, results_dir / env_id / algo / f"seed{seed}.json")
            if run
            else "no longer in the presets"
        )
        if why:
            out.setdefault((env_id, algo), {})[seed] = why
    return out


def grid_seeds(env_id: str, arm: str) -> tuple[int, ...]:
    """Issue 17's grid: seeds 1-10 of every arm, except on BipedalWalker-v3: 1-6, and 1-10 for capo and ppo."""
    return tuple(range(1, 7)) if env_id == "BipedalWalker-v3" and arm not in ("capo", "ppo") else tuple(range(1, 11))


# --- formatting -----------------------------------------------------------------------------------------
def seed_list(seeds) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    parts = []
    for s in sorted(seeds):
        if parts and s == parts[-1][1] + 1:
            parts[-1][1] = s
        else:
            parts.append([s, s])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in parts)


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


def interval(lo: float, hi: float) -> str:
    return f"[{lo:.2f}, {hi:.2f}]"


@dataclass(frozen=True)
class Difference:
    """mean(a) - mean(b) over two arms' finite scores, Welch's 95% interval, and the n of each arm."""

    diff: float
    lo: float
    hi: float
    n_a: int
    n_b: int

    def __str__(self) -> str:
        return f"{self.diff:.2f} {interval(self.lo, self.hi)} (n={self.n_a}, {self.n_b})"

    @property
    def direction(self) -> int:
        """1 where the interval lies above 0, -1 below, 0 where it contains 0 (the seeds cannot tell the arms apart)."""
        return 1 if self.lo > 0 else -1 if self.hi < 0 else 0


def chance_line(diffs: list[Difference]) -> str:
    """How many of these CAPO - PPO comparisons exclude 0, beside what chance alone gives: each interval excludes 0
    with probability about 5% where the arms do not differ (Welch's interval is approximate at 6-10 seeds), and the
    cells are separate runs, so with no difference anywhere the count is about Binomial(N, 0.05)."""
    n, up, down = len(diffs), sum(d.direction == 1 for d in diffs), sum(d.direction == -1 for d in diffs)
    k = up + down
    p = 1 - sum(math.comb(n, i) * 0.05**i * 0.95 ** (n - i) for i in range(k))
    odds = f", and {k} or more would with probability {p:.2f}" if k else ""
    return (
        f"Of {'these' if n != 1 else 'this'} {n} comparison{'s' * (n != 1)}, {k} exclude{'s' * (k == 1)} 0 ({up} with CAPO "
        f"higher, {down} lower). Each is a 5% test, so were CAPO and PPO alike everywhere about {0.05 * n:.2f} would "
        f"exclude 0 by chance{odds}."
    )


def every_cell(args, s: "Scored", beyond: "Scored") -> list[tuple[str, str, Difference]]:
    """Every CAPO - PPO comparison the store holds: the paper's grid in both settings, then MuJoCo (reference PPO)."""
    cells = [
        (e, SETTINGS[c], d)
        for e in args.envs
        if e in PAPER_TABLE2
        for c in SETTINGS
        if (d := s.difference(e, f"capo{c}", f"ppo{c}"))
    ]
    return cells + [
        (e, SETTINGS["+ref"], d) for e in args.beyond_envs if (d := beyond.difference(e, "capo+ref", "ppo+ref"))
    ]


def count_line(cells: list[tuple[str, str, Difference]]) -> str:
    """The count of every_cell in one sentence, for the README."""
    n, up, down = len(cells), sum(d.direction == 1 for *_, d in cells), sum(d.direction == -1 for *_, d in cells)
    return (
        f"Over every CAPO − PPO cell held ({n}: the paper's grid in both settings and MuJoCo): CAPO above PPO beyond "
        f"noise in {up}, within noise in {n - up - down}, below in {down}; chance alone would put about {0.05 * n:.1f} "
        f'outside noise, half each way (RESULTS.md, "Every CAPO − PPO cell, counted").'
    )


def count_section(cells: list[tuple[str, str, Difference]]) -> list[str]:
    """Every cell's CAPO - PPO, counted the way a reviewer weighing a change to PPO reads it."""
    lines = [
        "",
        "## Every CAPO − PPO cell, counted",
        "",
        "Each cell of the paper's grid in both settings and each MuJoCo cell (reference PPO): final-stage return, "
        "Welch's 95% interval. A change to PPO earns its place by matching or beating PPO nearly everywhere (CleanRL "
        "took RPO after it matched or beat PPO on 57 of 61 environments); a cell is counted *above* or *below* only "
        "where its interval excludes 0.",
        "",
    ]
    if not cells:
        return lines + ["No cell holds both arms yet."]
    n, up, down = len(cells), sum(d.direction == 1 for *_, d in cells), sum(d.direction == -1 for *_, d in cells)
    lines += ["| outcome | cells | which |", "|---|---|---|"]
    for name, direction in (("above PPO beyond noise", 1), ("within noise", 0), ("below PPO beyond noise", -1)):
        which = [f"{e} ({setting})" for e, setting, d in cells if d.direction == direction]
        lines.append(f"| {name} | {len(which)} | {', '.join(which) if direction else ''} |")
    lines += [
        "",
        chance_line([d for *_, d in cells]),
        "",
        f"Read as a reviewer would: CAPO matches or beats PPO (within noise or above) in {n - down} of {n} cells, is "
        f"above it beyond noise in {up}, below in {down}; with no difference anywhere about {0.025 * n:.1f} cells would "
        "land on each side by chance, and the cells' intervals are separate 5% tests, not corrected for their number.",
    ]
    return lines


def difference(a, b) -> Difference | None:
    """The Difference of two arms' scores over their finite values; None below 2 each."""
    a, b = finite(a), finite(b)
    return (
        Difference(float(a.mean() - b.mean()), *welch_ci(a, b), len(a), len(b)) if len(a) > 1 and len(b) > 1 else None
    )


def diff_cells(a, b) -> tuple[str, str, str]:
    """(difference, 'Welch CI (n=na, nb)', beyond noise?) of mean(a) - mean(b) over finite values; blanks below 2 each."""
    d = difference(a, b)
    if d is None:
        return "", "", ""
    return (
        f"{d.diff:.2f}",
        f"{interval(d.lo, d.hi)} (n={d.n_a}, {d.n_b})",
        {1: "yes, higher", -1: "yes, lower", 0: "no"}[d.direction],
    )


def outcome(d: Difference, whose: str = "the") -> str:
    """A CAPO - PPO difference in words."""
    return {
        1: "CAPO is higher beyond noise",
        -1: "CAPO is lower beyond noise",
        0: f"{whose} seeds cannot tell CAPO from PPO",
    }[d.direction]


def fmt_steps(x: float | None) -> str:
    return "–" if x is None else f"{x / 1e3:.0f}k"


def step_label(x: float, _pos=None) -> str:
    """A step axis tick: 0, 500, 100k, 1.5M."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:g}{suffix}"
    return f"{x:g}"


# --- the store, scored -------------------------------------------------------------------------------------
@dataclass
class Scored:
    runs: dict  # (env, arm, seed) -> result
    finals: dict  # (env, arm, seed) -> final-stage return
    grids: dict  # env -> the learning curves' step grid
    curves: dict  # (env, arm) -> (seed-mean curve, sample std over seeds, n seeds)
    cells: dict  # (env, arm) -> seeds reported

    def seeds(self, env_id: str, arm: str) -> list[int]:
        return self.cells.get((env_id, arm), [])

    def scores(self, env_id: str, arm: str) -> np.ndarray:
        return np.array([self.finals[env_id, arm, s] for s in self.seeds(env_id, arm)])

    def evaluations(self, env_id: str, arm: str) -> list[dict]:
        return [
            self.runs[env_id, arm, s]["evaluation"]
            for s in self.seeds(env_id, arm)
            if "evaluation" in self.runs[env_id, arm, s]
        ]

    def external(self, env_id: str, arm: str) -> bool:
        return any("external" in self.runs[env_id, arm, s]["meta"] for s in self.seeds(env_id, arm))

    def difference(self, env_id: str, a: str, b: str) -> Difference | None:
        return difference(self.scores(env_id, a), self.scores(env_id, b))

    def why_not_compared(self, env_id: str, a: str, b: str) -> str:
        """Why two arms have no Difference: 'not run' when one has no runs, else too few scores."""
        if not (self.seeds(env_id, a) and self.seeds(env_id, b)):
            return "not run"
        return f"too few seeds (n = {len(finite(self.scores(env_id, a)))}, {len(finite(self.scores(env_id, b)))})"


def score(args: Args, runs: dict) -> Scored:
    finals, seed_curves, grids, cells = {}, {}, {}, {}
    for (env_id, arm, seed), r in sorted(runs.items()):
        steps_returns = np.array(r["returns"], dtype=float).reshape(-1, 2)
        budget = r["meta"]["args"]["total_timesteps"]
        finals[env_id, arm, seed] = final_stage_return(
            steps_returns[:, 0], steps_returns[:, 1], budget, args.final_fraction
        )
        grid = grids.setdefault(env_id, np.linspace(0, budget, args.grid_points + 1)[1:])
        if grid[-1] != budget:
            sys.exit(
                f"error: {env_id} has runs with different budgets ({int(grid[-1])} and {budget} steps); report them separately."
            )
        seed_curves.setdefault((env_id, arm), []).append(
            curve(steps_returns[:, 0], steps_returns[:, 1], grid, args.window_fraction * budget)
        )
        cells.setdefault((env_id, arm), []).append(seed)
    curves = {cell: (*seed_mean_curve(cs), len(cs)) for cell, cs in seed_curves.items()}
    return Scored(runs, finals, grids, curves, cells)


def poi_name(a: str, b: str, envs: list[str]) -> str:
    """The name of a probability-of-improvement comparison, which seeds its bootstrap."""
    return f"P({a} > {b}) on {', '.join(envs)}"


def poi_text(s: Scored, a: str, b: str, envs: list[str], n: int) -> str:
    """'P [95% CI]' of P(a > b), mean over envs, from the comparison's own bootstrap; blank below 2 seeds each."""
    pairs = [(finite(s.scores(e, a)), finite(s.scores(e, b))) for e in envs]
    if any(len(x) < 2 for pair in pairs for x in pair):
        return ""
    point, lo, hi = aggregate_poi(pairs, n, comparison_rng(poi_name(a, b, envs)))
    return f"{point:.2f} {interval(lo, hi)}"


def paper_difference(env_id: str) -> Difference:
    """The paper's CAPO - PPO with Welch's interval from its Table 2 mean ± std (taken as the sample std) at its 6 seeds."""
    (ca, sa), (cb, sb) = PAPER_TABLE2[env_id]["capo"], PAPER_TABLE2[env_id]["ppo"]
    return Difference(ca - cb, *welch_from_stats(ca, sa, PAPER_SEEDS, cb, sb, PAPER_SEEDS), PAPER_SEEDS, PAPER_SEEDS)


CONTROL_MEANING = {  # where CAPO beats PPO: what CAPO - capo-batch-mean says, by the direction of its interval
    1: "CAPO beats its batch-mean control: the per-sample signal, not only its average, makes the difference here",
    -1: "the batch-mean control scores higher than CAPO: the average omega does as well",
    0: "the batch-mean control cannot be told from CAPO, so these seeds do not show that the per-sample signal, "
    "rather than its batch average, makes the difference",
}


def control_needed(s: Scored, env_id: str, c: str) -> bool:
    """Whether CAPO - PPO excludes 0 in setting c, so that its batch-mean control is part of the grid."""
    d = s.difference(env_id, f"capo{c}", f"ppo{c}")
    return d is not None and d.direction != 0


def expected_cells(args: Args, s: Scored, store: dict) -> dict[tuple[str, str], tuple[int, ...]]:
    """(environment, arm) -> the seeds the report expects. With --seeds: those seeds of every arm of the report and of
    every arm in the store. Without: issue 17's grid (grid_seeds) of the report's arms, of the arms already in the
    store on GRID_EXTRAS_ENV, of the batch-mean control wherever CAPO - PPO excludes 0, at capo's seeds there,
    and of issue 26's FOLLOW_UPS at seeds 1-10. Imported arms are expected of no seed."""
    imported = {cell for cell in store if s.external(*cell)}
    if args.seeds is not None:
        cells = [(e, a) for e in args.envs for a in args.algos] + list(store)
        return {cell: tuple(args.seeds) for cell in cells if cell not in imported}
    expected = {(e, a): grid_seeds(e, a) for e in args.envs for a in args.algos}
    expected |= {cell: grid_seeds(*cell) for cell in store if cell[0] == GRID_EXTRAS_ENV and cell not in imported}
    expected |= {
        (e, f"capo-batch-mean{c}"): grid_seeds(e, f"capo{c}")
        for e in args.envs
        for c in SETTINGS
        if control_needed(s, e, c)
    }
    expected |= {cell: tuple(range(1, 11)) for cell in FOLLOW_UPS if cell[0] in args.envs}
    return expected


# --- the report -------------------------------------------------------------------------------------------
def load(args: Args, envs: tuple[str, ...]) -> tuple[dict, Scored, dict]:
    """The store's cells of envs, their runs scored (the current ones first: current_first), and the stale runs."""
    store = scan_store(args.results_dir, envs)
    runs = {
        (e, a, seed): read_result(args.results_dir / e / a / f"seed{seed}.json")
        for (e, a), seeds in store.items()
        for seed in seeds
        if args.seeds is None or seed in args.seeds
    }
    stale = stale_runs(runs, args.presets, args.results_dir)
    runs = current_first(runs, stale)
    check_cells(runs)
    return store, score(args, runs), stale


def main(args: Args) -> None:
    store, s, stale = load(args, args.envs)
    runs = s.runs
    presets = tomllib.loads(args.presets.read_text()) if args.presets.exists() else {}
    expected = expected_cells(args, s, store)
    figures, figure_notes = plot(args, s)
    _, beyond, beyond_stale = load(args, args.beyond_envs)  # scored apart: never in the paper's tables or IQM
    if (fig := beyond_figure(args, beyond)) is not None:
        figures.append(fig)

    lines = [
        "# Results",
        "",
        "Generated by `python scripts/report.py` from the results store (`benchmark/results/`); do not edit by hand.",
        "",
        __doc__.split("Definitions (also written into the report):")[1].strip(),
        "",
    ]
    lines += ["## Budgets (scripts/presets.toml)", "", "| environment | steps | why |", "|---|---|---|"]
    lines += [
        f"| {e} | {presets[e]['total_timesteps']} | {presets[e].get('budget', '')} |" for e in args.envs if e in presets
    ]
    lines += python_line(runs)
    lines += verdict_section(args, s, stale)
    lines += table2_section(args, s, stale)
    lines += tables34_section(args, s)
    lines += iqm_section(args, s)
    lines += reference_section(args, s)
    lines += continuous_reference_section(args)
    lines += sensitivity_section(args, s)
    lines += ablation_section(args, s)
    lines += lambda_section(args, s)
    lines += completeness_section(args, s, expected, stale, presets)
    lines += wall_time_section(args, s, stale)
    lines += beyond_section(args, beyond, beyond_stale)
    lines += count_section(every_cell(args, s, beyond))
    lines += [
        "",
        "## Runs",
        "",
        "| environment | algorithm | seed | steps | wall time (s) | SPS | commit |",
        "|---|---|---|---|---|---|---|",
    ]
    for (env_id, algo, seed), r in sorted({**runs, **beyond.runs}.items()):
        m = r["meta"]
        lines.append(
            f"| {env_id} | {algo} | {seed} | {m['args']['total_timesteps']} | {m['wall_time_s']} | {m['sps']:.0f} | {m['git_commit'][:8]} |"
        )
    link = Path(os.path.relpath(args.figures_dir, args.out.parent)).as_posix()
    lines += [
        "",
        "## Figures",
        "",
        *figure_notes,
        *([""] if figure_notes else []),
        *(f"![{f.stem}]({link}/{f.name})" for f in figures),
    ]

    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(args.out)
    readme = args.readme or (ROOT / "README.md" if args.out.resolve() == Args.out.resolve() else None)
    if readme is not None:
        write_readme_verdict(
            readme,
            readme_verdict(args, s, stale)
            + beyond_readme_rows(args, beyond, beyond_stale)
            + ["", count_line(every_cell(args, s, beyond))],
        )
    missing = sum(len(set(seeds) - set(s.seeds(*cell))) for cell, seeds in expected.items())
    print(
        f"wrote {args.out} ({len(runs)} runs, {missing} missing, {sum(map(len, stale.values()))} stale) and {len(figures)} figures"
    )


def python_line(runs: dict) -> list[str]:
    """One line naming the Pythons the reported runs were made under (imported runs of other code record none)."""
    made = {}
    for r in runs.values():
        if r["meta"].get("python"):
            made[r["meta"]["python"]] = made.get(r["meta"]["python"], 0) + 1
    if len(made) > 1:
        return [
            "",
            "Runs were made under more than one Python: "
            + ", ".join(f"{v} ({n} runs)" for v, n in sorted(made.items()))
            + ". The code fingerprint is the same under each; a rerun matches in distribution, not bit for bit (README).",
        ]
    return (
        ["", f"Every run that records its Python was made under Python {next(iter(made))} ({sum(made.values())} runs)."]
        if made
        else []
    )


def verdict_section(args: Args, s: Scored, stale: dict | None = None) -> list[str]:
    """Per environment: the paper's CAPO - PPO beside ours in both settings, and a paragraph in plain words."""
    envs = [e for e in args.envs if e in PAPER_TABLE2]
    lines = [
        "",
        "## Verdict: CAPO − PPO per environment",
        "",
        "The paper's difference (its Table 2, with Welch's 95% interval from its mean ± std at 6 seeds each) beside "
        "ours at the paper's settings (arms `capo`, `ppo`) and under the reference PPO (`capo+ref`, `ppo+ref`: "
        "CleanRL's PPO, the same settings for both). Where CAPO − PPO excludes 0, the last column is CAPO − "
        "`capo-batch-mean` in the same setting: the control that gives every sample its batch's mean omega, "
        "so that a gain of CAPO's per-sample coherence signal shows as a difference there.",
        "",
        "| environment | setting | paper CAPO − PPO [95% CI] | CAPO − PPO | 95% CI | n (CAPO, PPO) | P(CAPO > PPO) [95% CI] | "
        "CAPO − batch-mean [95% CI] (n) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        paper = paper_difference(env_id)
        for c, setting in SETTINGS.items():
            d = s.difference(env_id, f"capo{c}", f"ppo{c}")
            if d is None:
                n = f"{len(s.seeds(env_id, f'capo{c}'))}, {len(s.seeds(env_id, f'ppo{c}'))}"
                lines.append(
                    f"| {env_id} | {setting} | {paper.diff:.2f} {interval(paper.lo, paper.hi)} | "
                    f"{s.why_not_compared(env_id, f'capo{c}', f'ppo{c}')} | | {n} | | |"
                )
                continue
            control = ""
            if control_needed(s, env_id, c):
                pair = (env_id, f"capo{c}", f"capo-batch-mean{c}")
                control = str(s.difference(*pair) or s.why_not_compared(*pair))
            old = stale_arms(s, stale or {}, env_id, (f"capo{c}", f"ppo{c}"))
            mark = f" (stale: {', '.join(old)})" if old else ""  # made by earlier scripts or settings: see Completeness
            lines.append(
                f"| {env_id} | {setting} | {paper.diff:.2f} {interval(paper.lo, paper.hi)} | {d.diff:.2f} | {interval(d.lo, d.hi)} | "
                f"{d.n_a}, {d.n_b}{mark} | {poi_text(s, f'capo{c}', f'ppo{c}', [env_id], args.bootstrap)} | {control} |"
            )
    for c, setting in SETTINGS.items():
        both = [e for e in envs if s.difference(e, f"capo{c}", f"ppo{c}")]
        if len(both) > 1:
            lines.append(
                f"| mean over {', '.join(both)} | {setting} | | | | | {poi_text(s, f'capo{c}', f'ppo{c}', both, args.bootstrap)} | |"
            )
    if diffs := [d for e in envs for c in SETTINGS if (d := s.difference(e, f"capo{c}", f"ppo{c}"))]:
        lines += ["", chance_line(diffs)]
    for env_id in envs:
        lines += ["", verdict_paragraph(s, env_id)]
    return lines


def stale_arms(s: Scored, stale: dict, env_id: str, arms: tuple[str, ...]) -> list[str]:
    """Those of the arms whose reported seeds are stale (made by earlier scripts or settings)."""
    return [a for a in arms if set(s.seeds(env_id, a)) & set(stale.get((env_id, a), {}))]


def short_outcome(s: Scored, env_id: str, c: str, d: Difference) -> tuple[str, str]:
    """CAPO - PPO in setting c in a few words, and (after the setting is named) where CAPO is higher what its
    batch-mean control says: ("CAPO higher", ", not told from its batch-mean control")."""
    word, control_words = {1: "CAPO higher", -1: "CAPO lower", 0: "no difference"}[d.direction], ""
    if d.direction == 1:
        control = s.difference(env_id, f"capo{c}", f"capo-batch-mean{c}")
        control_words = (
            " (batch-mean control not run yet)"
            if control is None
            else {
                1: ", and higher than its batch-mean control",
                -1: ", but lower than its batch-mean control",
                0: ", not told from its batch-mean control",
            }[control.direction]
        )
    return word, control_words


def readme_verdict(args: Args, s: Scored, stale: dict) -> list[str]:
    """The verdict in a short table for the README: per environment the paper's CAPO - PPO, ours in both settings, and
    the outcome in a few words."""
    lines = [
        "| environment | paper: CAPO − PPO | ours, paper's settings | ours, reference PPO | in short |",
        "|---|---|---|---|---|",
    ]
    for env_id in [e for e in args.envs if e in PAPER_TABLE2]:
        paper, cells, words = paper_difference(env_id), [], {}
        for c in SETTINGS:
            d = s.difference(env_id, f"capo{c}", f"ppo{c}")
            old = stale_arms(s, stale, env_id, (f"capo{c}", f"ppo{c}"))
            if d is None:
                cells.append(s.why_not_compared(env_id, f"capo{c}", f"ppo{c}"))
                continue
            cells.append(f"{d.diff:+.2f} {interval(d.lo, d.hi)} (n = {d.n_a}, {d.n_b}){' stale' if old else ''}")
            words[c] = short_outcome(s, env_id, c, d)
        if len(words) == 2 and len(set(words.values())) == 1:
            short = "{} in either setting{}".format(*words[""])
        else:
            short = "; ".join(f"{w} {IN_SETTING[c]}{tail}" for c, (w, tail) in words.items()) or "not measured yet"
        lines.append(f"| {env_id} | {paper.diff:+.2f} {interval(paper.lo, paper.hi)} | {' | '.join(cells)} | {short} |")
    return lines


def write_readme_verdict(path: Path, table: list[str]) -> None:
    """Replace the block between README_START and README_END in path with the table (atomically)."""
    text = path.read_text() if path.exists() else ""
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        sys.exit(
            f"error: --readme {path} has no block between {README_START!r} and {README_END!r} to write the verdict into; "
            "add those two lines, or name another file with --readme."
        )
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text[: start + len(README_START)] + "\n" + "\n".join(table) + "\n" + text[end:])
    tmp.replace(path)


def verdict_paragraph(s: Scored, env_id: str) -> str:
    """What the paper claims, what we measure in each setting, and where CAPO wins whether its batch-mean control can
    be told from it: in plain words, from the numbers."""
    (capo, _), (ppo, _) = PAPER_TABLE2[env_id]["capo"], PAPER_TABLE2[env_id]["ppo"]
    paper = paper_difference(env_id)
    text = [
        f"**{env_id}.** The paper reports CAPO {capo:.2f} against PPO {ppo:.2f}, CAPO − PPO {paper.diff:+.2f} "
        f"{interval(paper.lo, paper.hi)} at 6 seeds each: {outcome(paper, 'its')}."
    ]
    measured = []
    for c in SETTINGS:
        d = s.difference(env_id, f"capo{c}", f"ppo{c}")
        if d is None:
            measured.append(f"{IN_SETTING[c]} it is {s.why_not_compared(env_id, f'capo{c}', f'ppo{c}')}")
        else:
            agree = "as in the paper" if d.direction == paper.direction else "unlike the paper"
            measured.append(
                f"{IN_SETTING[c]} we measure {d.diff:+.2f} {interval(d.lo, d.hi)} (n = {d.n_a}, {d.n_b}): {outcome(d)}, {agree}"
            )
    sentence = "; ".join(measured)
    text.append(sentence[0].upper() + sentence[1:] + ".")
    for c in SETTINGS:
        d = s.difference(env_id, f"capo{c}", f"ppo{c}")
        if d is None or d.direction != 1:
            continue
        pair = (env_id, f"capo{c}", f"capo-batch-mean{c}")
        control = s.difference(*pair)
        if control is None:
            text.append(
                f"Where CAPO wins ({IN_SETTING[c]}), `capo-batch-mean{c}` is {s.why_not_compared(*pair)}, "
                "so the coherence signal is not yet told from its batch average."
            )
            continue
        text.append(
            f"Where CAPO wins ({IN_SETTING[c]}), CAPO − `capo-batch-mean{c}` is {control.diff:+.2f} "
            f"{interval(control.lo, control.hi)} (n = {control.n_a}, {control.n_b}): {CONTROL_MEANING[control.direction]}."
        )
    return " ".join(text)


def evaluation_text(evaluations: list[dict]) -> str:
    """'mean ± std (n=k × m episodes)' over seeds of each run's evaluation mean; — where no run has one."""
    if not evaluations:
        return "—"
    means = np.array([e["mean"] for e in evaluations])
    episodes = sorted({e["episodes"] for e in evaluations})
    eps = f"{episodes[0]}" if len(episodes) == 1 else f"{episodes[0]}-{episodes[-1]}"
    spread = f" ± {means.std(ddof=1):.2f}" if len(means) > 1 else ""
    return f"{means.mean():.2f}{spread} (n={len(means)} × {eps} episodes)"


def table2_section(args: Args, s: Scored, stale: dict) -> list[str]:
    lines = [
        "",
        "## Table 2: final-stage return",
        "",
        "Per seed in the order of the seeds column (stale seeds named there). Beside the paper's number, the "
        "deterministic evaluation of each run's final policy: the mean over its episodes, then mean ± std over the "
        "seeds that have one (— for runs made before it was recorded).",
        "",
        "| environment | algorithm | per seed | final-stage mean ± std | paper | deterministic evaluation | seeds |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id in args.envs:
        for algo in args.algos:
            vals, seeds, old = s.scores(env_id, algo), s.seeds(env_id, algo), stale.get((env_id, algo), {})
            paper = PAPER_TABLE2.get(env_id, {}).get(algo)
            lines.append(
                f"| {env_id} | {algo} | {', '.join(fmt(v) for v in vals) or 'not run'} | {mean_std(vals)} | "
                f"{f'{paper[0]:.2f} ± {paper[1]:.2f}' if paper else ''} | {evaluation_text(s.evaluations(env_id, algo))} | "
                f"{seed_list(seeds)}{f' (stale: {seed_list(old)})' if old else ''} |"
            )
    zoo = [
        f"{name} {m:.1f} ± {sd:.1f} at {budget} steps"
        for e, (name, m, sd, budget) in RL_ZOO_PPO.items()
        if e in args.envs
    ]
    if zoo:
        lines += [
            "",
            "For comparison with the evaluation column, RL Zoo's PPO (DLR-RM/rl-baselines3-zoo `benchmark.md`: one "
            "trained agent each, deterministic policy, about 150k evaluation steps, each at its own budget): "
            + "; ".join(zoo)
            + ".",
        ]
    return lines


def tables34_section(args: Args, s: Scored) -> list[str]:
    lines = [
        "",
        "## Tables 3–4: steps to the paper's threshold (seed-mean curve)",
        "",
        "– : the seed-mean curve never reaches the threshold within the budget.",
        "",
        "| environment | threshold | " + " | ".join(args.algos) + " | paper CAPO | paper PPO |",
        "|---" * (len(args.algos) + 4) + "|",
    ]
    for env_id in args.envs:
        cells = []
        for algo in args.algos:
            if (env_id, algo) not in s.curves:
                cells.append("not run")
            else:
                hit = (
                    steps_to_threshold(s.grids[env_id], s.curves[env_id, algo][0], THRESHOLDS[env_id])
                    if env_id in THRESHOLDS
                    else None
                )
                cells.append(fmt_steps(hit))
        paper = PAPER_STEPS.get(env_id, {})
        lines.append(
            f"| {env_id} | {THRESHOLDS.get(env_id, '')} | "
            + " | ".join(cells)
            + f" | {fmt_steps(paper.get('capo'))} | {fmt_steps(paper.get('ppo'))} |"
        )
    return lines


def iqm_section(args: Args, s: Scored) -> list[str]:
    """The IQM of each arm of the report, compared within its setting: the arms of one setting (capo, ppo, a2c; or
    capo+ref, ppo+ref) over the environments where all of them have scores, normalised by their runs there."""
    groups = {}
    for arm in args.algos:
        groups.setdefault(arm.partition("+")[2], []).append(arm)
    rows = []
    for arms in groups.values():
        envs = [e for e in args.envs if all(len(finite(s.scores(e, a))) for a in arms)]
        bounds = {}
        for env_id in envs:
            every = np.concatenate([finite(s.scores(env_id, a)) for a in arms])
            bounds[env_id] = every.min(), max(every.max() - every.min(), 1e-12)
        for arm in arms if envs else []:
            normalised = [(finite(s.scores(e, arm)) - bounds[e][0]) / bounds[e][1] for e in envs]
            name = f"IQM of {arm} among {', '.join(arms)} on {', '.join(envs)}"
            point, lo, hi = stratified_bootstrap_iqm(normalised, args.bootstrap, comparison_rng(name))
            rows.append(f"| {arm} | {point:.3f} | [{lo:.3f}, {hi:.3f}] | {', '.join(arms)} | {', '.join(envs)} |")
    if not rows:
        return []
    return [
        "",
        "## IQM across environments",
        "",
        "Interquartile mean of final-stage returns normalised per environment to [0, 1] by the lowest and highest run "
        "there of the arms it is compared with (one setting's arms, over the environments where all of them have "
        "scores): the IQM of each environment, then their mean, so that every environment weighs the same whatever "
        "its seeds; 95% stratified-bootstrap CI.",
        "",
        "| algorithm | IQM | 95% CI | compared with | environments |",
        "|---|---|---|---|---|",
        *rows,
    ]


def reference_section(args: Args, s: Scored) -> list[str]:
    return reference_rows(
        s,
        args.envs,
        (args.reference, "ppo+ref", "ppo"),
        [
            "",
            "## Reference PPO: ours beside CleanRL's own ppo.py",
            "",
            f"`{args.reference}` is CleanRL's `ppo.py` run unchanged in its own environment (gymnasium 0.29.1), imported "
            "from its TensorBoard events by `scripts/import_runs.py`; `ppo+ref` is `ppo_discrete.py` with the flags "
            "that make it CleanRL's algorithm (`--truncation terminal --clip-vloss --vf-coef 0.25 --norm-adv-scope "
            "minibatch`); `ppo` is ours at its defaults. Same seeds, same metric.",
        ],
    )


def continuous_reference_section(args: Args) -> list[str]:
    """CleanRL's ppo_continuous_action.py beside ppo_continuous.py +ref, from the store of its own."""
    d = args.continuous_reference_dir
    store = scan_store(d, args.envs) if d.is_dir() else {}
    runs = {
        (e, a, seed): read_result(d / e / a / f"seed{seed}.json") for (e, a), seeds in store.items() for seed in seeds
    }
    if not runs:
        return []
    stale = stale_runs(runs, args.presets, d)
    check_cells(runs)
    s = score(args, runs)
    budgets = sorted({r["meta"]["args"]["total_timesteps"] for r in runs.values()})
    old = [f"{e} {a} seeds {seed_list(seeds)}" for (e, a), seeds in stale.items()]
    return reference_rows(
        s,
        args.envs,
        (args.continuous_reference, "ppo+ref"),
        [
            "",
            "## Reference PPO for continuous actions: ours beside CleanRL's own ppo_continuous_action.py",
            "",
            f"`{args.continuous_reference}` is CleanRL's `ppo_continuous_action.py` run unchanged in its own environment "
            "(gymnasium 0.29.1), imported by `scripts/import_runs.py`; `ppo+ref` is `ppo_continuous.py` with the same "
            "four switches as the discrete reference plus the presets' `[env.ref]` (`--ent-coef 0.0 --norm-stats env`: "
            "no entropy bonus, normalisation statistics per sub-environment), so that it is CleanRL's algorithm. "
            f"Both at {', '.join(f'{b:,}' for b in budgets)} steps (below the grid's budget, so in a store of its own: "
            f"`{os.path.relpath(d, ROOT)}/`), same seeds, same metric (the final stage is the last 30% of that budget)."
            + (f" Stale: {'; '.join(old)}." if old else ""),
        ],
    )


def reference_rows(s: Scored, envs: tuple[str, ...], arms: tuple[str, ...], lines: list[str]) -> list[str]:
    """The reference table under the given heading lines: per environment the reference arm (arms[0]), then the others
    against it."""
    reference = arms[0]
    envs = [e for e in envs if s.seeds(e, reference)]
    if not envs:
        return []
    lines += [
        "",
        "| environment | arm | per seed | mean ± std | arm − CleanRL | 95% CI (n) | beyond noise? |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        ref = s.scores(env_id, reference)
        for arm in arms:
            vals = s.scores(env_id, arm)
            diff, ci, verdict = diff_cells(vals, ref) if arm != reference else ("", "", "")
            lines.append(
                f"| {env_id} | {arm} | {', '.join(fmt(v) for v in vals) or 'not run'} | {mean_std(vals)} | {diff} | {ci} | {verdict} |"
            )
    return lines


def sensitivity_envs(args: Args, s: Scored) -> list[str]:
    return [e for e in args.envs if any(s.seeds(e, f"capo{c}") and s.seeds(e, f"ppo{c}") for c in args.cells if c)]


def sensitivity_section(args: Args, s: Scored) -> list[str]:
    envs = sensitivity_envs(args, s)
    if not envs:
        return []
    lines = [
        "",
        "## Sensitivity: CAPO − PPO under the choices the paper does not pin",
        "",
        "Each cell changes what PPO and CAPO share (`scripts/benchmark.py` arms): `+vclip` CleanRL's value loss "
        "(clipped to V_old ± clip_coef, halved: `--clip-vloss --vf-coef 0.25`), `+term` time limits as terminations "
        "(`--truncation terminal`), `+ref` both plus per-minibatch advantage normalisation (CleanRL's ppo.py). "
        "`capo-batch-mean` rows give every sample its batch's mean omega: the same average horizon and clip "
        "without the per-sample signal.",
        "",
        "| environment | cell | PPO | CAPO | CAPO − PPO | 95% CI (n) | beyond noise? | P(CAPO > PPO) [95% CI] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        for c in args.cells:
            ppo, capo = s.scores(env_id, f"ppo{c}"), s.scores(env_id, f"capo{c}")
            if not (len(ppo) and len(capo)):
                continue
            diff, ci, verdict = diff_cells(capo, ppo)
            poi = poi_text(s, f"capo{c}", f"ppo{c}", [env_id], args.bootstrap)
            lines.append(
                f"| {env_id} | {c[1:] or 'defaults'} | {mean_std(ppo)} | {mean_std(capo)} | {diff} | {ci} | {verdict} | {poi} |"
            )
            control = s.scores(env_id, f"capo-batch-mean{c}")
            if len(control):
                diff, ci, verdict = diff_cells(capo, control)
                lines.append(
                    f"| {env_id} | {c[1:] or 'defaults'}: capo-batch-mean | | {mean_std(control)} | "
                    f"CAPO − batch-mean {diff} | {ci} | {verdict} | |"
                )
    return lines


ABLATION_MEANS = {  # what each ablation switches off, and what a difference to CAPO says about that part
    "capo-adv-only": ("the per-sample clip (fixed clip 0.2, the fused advantage kept)", "the per-sample clip"),
    "capo-clip-only": ("the fused advantage (GAE(0.95), the per-sample clip kept)", "the fused advantage"),
    "capo-batch-mean": ("the per-sample signal (every sample gets its batch's mean omega)", "the per-sample signal"),
    "capo-shuffled": (
        "which sample gets which omega (omega permuted across the batch)",
        "the assignment of omega to samples",
    ),
}


def ablation_sentence(s: Scored, env_id: str, arm: str, c: str) -> str:
    """What one ablation shows on one environment and setting, in words, from its differences to CAPO and PPO."""
    head = arm.removesuffix(c)
    off, part = ABLATION_MEANS[head]
    d, p = s.difference(env_id, arm, f"capo{c}"), s.difference(env_id, arm, f"ppo{c}")
    if d is None:
        return f"`{arm}` switches off {off}; it is {s.why_not_compared(env_id, arm, f'capo{c}')}."
    vs_ppo = "" if p is None else f"; against PPO {p.diff:+.2f} {interval(p.lo, p.hi)}"
    meaning = {
        1: f"without it CAPO does better, so {part} costs CAPO here",
        -1: f"without it CAPO does worse, so {part} helps CAPO here",
        0: f"the seeds cannot tell it from CAPO, so they do not show {part} mattering here",
    }[d.direction]
    if d.direction == 1 and p is not None and p.direction == 0:
        meaning += ", and switching it off brings CAPO level with PPO"
    return f"`{arm}` switches off {off}: {d.diff:+.2f} {interval(d.lo, d.hi)} against CAPO (n = {d.n_a}, {d.n_b}){vs_ppo}: {meaning}."


def ablation_section(args: Args, s: Scored) -> list[str]:
    blocks = [(e, c) for c in SETTINGS for e in args.envs if any(s.seeds(e, f"{a}{c}") for a in args.ablations)]
    if not blocks:
        return []
    lines = [
        "",
        "## Ablations",
        "",
        "CAPO with one part switched off (`scripts/ablations.sh`): `capo-adv-only` keeps the fused "
        "advantage with the fixed clip 0.2, `capo-clip-only` keeps the per-sample clip with GAE(0.95), `capo-batch-mean` "
        "gives every sample the batch-mean omega, `capo-shuffled` permutes omega across the batch; `+ref` arms do so "
        "under the reference PPO, against `capo+ref`. Difference to CAPO of the same setting with Welch's 95% interval "
        "over seeds; below each table a sentence per arm.",
        "",
    ]
    for env_id, c in blocks:
        capo = f"capo{c}"
        base = s.scores(env_id, capo)
        lines += [
            f"### {env_id}, {SETTINGS[c]}",
            "",
            "| environment | arm | per seed | mean ± std | arm − capo | 95% CI (n) | beyond noise? |",
            "|---|---|---|---|---|---|---|",
        ]
        others = [f"ppo{c}"] if c else [a for a in args.algos if a != "capo" and "+" not in a]
        for arm in [capo, *(f"{a}{c}" for a in args.ablations), *others]:
            vals = s.scores(env_id, arm)
            if not len(vals):
                lines.append(f"| {env_id} | {arm} | not run | | | | |")
                continue
            diff, ci, verdict = diff_cells(vals, base) if arm != capo else ("", "", "")
            lines.append(
                f"| {env_id} | {arm} | {', '.join(fmt(v) for v in vals)} | {mean_std(vals)} | {diff} | {ci} | {verdict} |"
            )
        lines += [""] + [
            x
            for a in args.ablations
            if s.seeds(env_id, f"{a}{c}")
            for x in (ablation_sentence(s, env_id, f"{a}{c}", c), "")
        ]
    return lines


# PPO's arms at CAPO's lambda_s, its own default, CAPO's lambda_l
LAMBDAS = (("+lam85", 0.85), ("", 0.95), ("+lam97", 0.97))


def lambda_section(args: Args, s: Scored) -> list[str]:
    """Issue 26: PPO at each of the two lambda CAPO mixes beside PPO's 0.95 and CAPO, per setting: does CAPO beat the
    best of the three?"""
    arm = lambda lam, c: f"ppo{lam}{c}"  # noqa: E731  ppo+lam85+ref: the lambda switch first, as the sweep names it
    has_lambda = lambda e, c: bool(s.seeds(e, arm("+lam85", c)) or s.seeds(e, arm("+lam97", c)))  # noqa: E731
    blocks = [c for c in SETTINGS if any(has_lambda(e, c) for e in args.envs)]
    if not blocks:
        return []
    envs = [e for e in args.envs if (e, "ppo+lam85") in FOLLOW_UPS or any(has_lambda(e, c) for c in SETTINGS)]
    left_out = [e for e in args.envs if e not in envs]
    lines = [
        "",
        "## PPO at CAPO's own λ",
        "",
        "CAPO mixes GAE(0.85) and GAE(0.97); `ppo+lam85` and `ppo+lam97` are PPO with either λ alone (all else PPO's), "
        "beside PPO's own 0.95 and CAPO, in each setting. CAPO − best PPO compares CAPO with whichever of the three "
        "λ scores highest on that environment: picking the best by its observed mean favours PPO a little (the "
        "winner of three noisy means is biased upward), so an interval that still lies above 0 is strong evidence "
        "for CAPO, and one that contains 0 is not evidence against it."
        + (f" {', '.join(left_out)}: no λ arms (outside issue 26's grid), left out." if left_out else ""),
        "",
    ]
    for c in blocks:
        lines += [
            f"### {SETTINGS[c]}",
            "",
            "| environment | PPO λ 0.85 | PPO λ 0.95 | PPO λ 0.97 | CAPO | best PPO | CAPO − best PPO [95% CI] (n) |",
            "|---|---|---|---|---|---|---|",
        ]
        sentences = []
        for env_id in envs:
            ppo = {lam: s.scores(env_id, arm(tag, c)) for tag, lam in LAMBDAS}
            capo = s.scores(env_id, f"capo{c}")
            ranked = sorted(((finite(v).mean(), lam) for lam, v in ppo.items() if len(finite(v))), reverse=True)
            if not ranked and not len(capo):
                continue
            best = ranked[0][1] if ranked else None
            d = difference(capo, ppo[best]) if best is not None else None
            lines.append(
                f"| {env_id} | " + " | ".join(mean_std(ppo[lam]) for _, lam in LAMBDAS) + f" | {mean_std(capo)} | "
                f"{'' if best is None else f'λ {best}'} | {'' if d is None else str(d)} |"
            )
            if d is not None and all(len(finite(v)) > 1 for v in ppo.values()):
                sentences.append(
                    f"**{env_id}** ({SETTINGS[c]}): PPO's best λ is {best} ({ranked[0][0]:.2f}; the others "
                    + ", ".join(f"λ {lam} {m:.2f}" for m, lam in ranked[1:])
                    + f"); CAPO − it is {d.diff:+.2f} "
                    f"{interval(d.lo, d.hi)} (n = {d.n_a}, {d.n_b}): "
                    + {
                        1: "CAPO beats the best single λ beyond noise.",
                        -1: "CAPO is below the best single λ beyond noise.",
                        0: "the seeds cannot tell CAPO from PPO at its best λ.",
                    }[d.direction]
                )
            elif d is not None:
                sentences.append(
                    f"**{env_id}** ({SETTINGS[c]}): not every λ has two seeds yet; CAPO − the best so far (λ {best}) "
                    f"is {d.diff:+.2f} {interval(d.lo, d.hi)} (n = {d.n_a}, {d.n_b})."
                )
        lines += [""] + [x for t in sentences for x in (t, "")]
    return lines


def completeness_section(args: Args, s: Scored, expected: dict, stale: dict, presets: dict) -> list[str]:
    """Per environment and arm: the seeds expected, present, stale and missing, so that no run is left out silently."""
    if args.seeds is not None:
        grid = f"Expected (--seeds): seeds {seed_list(args.seeds)} of {', '.join(args.algos)} and of every arm in the store."
    else:
        grid = (
            f"Expected: issue 17's grid. Seeds 1-10 of {', '.join(args.algos)} on every environment (on BipedalWalker-v3 "
            f"seeds 1-6, and 1-10 of capo and ppo); on {GRID_EXTRAS_ENV} also the sensitivity and ablation arms in the "
            "store; and wherever CAPO − PPO excludes 0 in a setting, `capo-batch-mean` of that setting at capo's seeds "
            "(the batch-mean control); and issue 26's follow-ups at seeds 1-10: on LunarLander-v3 `capo-adv-only+ref`, "
            "`capo-clip-only+ref`, `capo-shuffled+ref`; on Acrobot-v1 the four ablation arms; on the paper's environments "
            "other than BipedalWalker-v3 `ppo+lam85`, `ppo+lam97` and their `+ref` (FOLLOW_UPS). Imported arms are not the runner's, "
            "and other arms in the store are outside the grid."
        )
    order = {a: i for i, a in enumerate(args.algos)}
    cells = sorted(
        set(expected) | set(s.cells), key=lambda c: (args.envs.index(c[0]), order.get(c[1], len(order)), c[1])
    )
    lines = [
        "",
        "## Completeness against the grid",
        "",
        grid,
        "",
        "| environment | arm | expected | present | stale | missing | steps |",
        "|---|---|---|---|---|---|---|",
    ]
    missing = {}
    for env_id, arm in cells:
        want, have, old = expected.get((env_id, arm)), s.seeds(env_id, arm), stale.get((env_id, arm), {})
        if want:
            # a stale seed is listed as stale, not also as missing
            missing_seeds = sorted(set(want) - set(have) - set(old))
            if missing_seeds:
                missing[env_id, arm] = missing_seeds
        budget = {s.runs[env_id, arm, seed]["meta"]["args"]["total_timesteps"] for seed in have}
        preset = presets.get(env_id, {}).get("total_timesteps")
        steps = ", ".join(f"{b}" + (f" (presets: {preset})" if preset and b != preset else "") for b in sorted(budget))
        want_text = seed_list(want) if want else "imported" if s.external(env_id, arm) else "outside the grid"
        lines.append(
            f"| {env_id} | {arm} | {want_text} | {seed_list(have) or 'none'} | {seed_list(old) or 'none'} | "
            f"{seed_list(missing.get((env_id, arm), [])) or 'none'} | {steps} |"
        )
    lines += ["", "### Missing runs", ""]
    if missing:
        lines += ["| environment | arm | missing seeds |", "|---|---|---|"]
        lines += [f"| {e} | {a} | {seed_list(m)} |" for (e, a), m in missing.items()]
    else:
        lines.append("none")
    lines += [
        "",
        "### Stale runs",
        "",
        "Runs whose record (script version, settings) differs from what `scripts/benchmark.py` "
        "would run now; they are reported as they were made, and `--rerun-stale` replaces them.",
        "",
    ]
    if stale:
        lines += ["| environment | arm | seeds | why |", "|---|---|---|---|"]
        for (env_id, arm), whys in sorted(stale.items(), key=lambda kv: cells.index(kv[0])):
            reasons = {}
            for seed, why in whys.items():
                reasons.setdefault(why, []).append(seed)
            why = "; ".join(r if len(reasons) == 1 else f"{r} ({seed_list(seeds)})" for r, seeds in reasons.items())
            lines.append(f"| {env_id} | {arm} | {seed_list(whys)} | {why} |")
    else:
        lines.append("none")
    return lines


def wall_time_section(args: Args, s: Scored, stale: dict, heading: str = "## Wall time") -> list[str]:
    """Per environment, what its reported runs cost: the processes that made them (seeds packed per process,
    meta.process) and their summed wall time, each process on one core; stale runs' processes apart, beside them."""
    processes = {}
    for (env_id, arm, seed), r in s.runs.items():
        m = r["meta"]
        if "external" in m:
            continue
        proc = m.get("process") or {"seeds": [seed], "wall_time_s": m["wall_time_s"]}
        old = seed in stale.get((env_id, arm), {})
        processes[env_id, arm, tuple(proc["seeds"]), m["git_commit"], old] = (
            proc["wall_time_s"],
            proc.get("resumed_from_step"),
        )
    lines = [
        "",
        heading,
        "",
        "The reported runs' processes (one torch thread each; a sweep runs `--workers` of them "
        "at once) and their summed wall time. A process resumed from a checkpoint counts from its resume only. "
        "Stale runs' processes (made by earlier scripts or settings) are counted apart.",
        "",
        "| environment | processes | runs | summed wall time (core-hours) | of them resumed | stale runs: processes, core-hours |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in (*args.envs, *args.beyond_envs):  # those s has runs of
        mine = [(k, v) for k, v in processes.items() if k[0] == env_id and not k[4]]
        old = [v for k, v in processes.items() if k[0] == env_id and k[4]]
        if mine or old:
            lines.append(
                f"| {env_id} | {len(mine)} | {sum(len(k[2]) for k, _ in mine)} | {sum(v[0] for _, v in mine) / 3600:.2f} | "
                f"{sum(v[1] is not None for _, v in mine)} | {len(old)}, {sum(v[0] for v in old) / 3600:.2f} |"
            )
    return lines


# --- figures ----------------------------------------------------------------------------------------------
def style(arm: str) -> dict:
    """The arm's line: its algorithm's colour (COLOURS), its setting's line style (LINESTYLES)."""
    head, plus, switches = arm.partition("+")
    return {"color": COLOURS.get(head, "black"), "linestyle": LINESTYLES.get(plus + switches, (0, (1, 1)))}


def panels(plt, n: int, ncols: int, width: float = 4.5, height: float = 3.5):
    """A figure of n panels in rows of at most ncols; the unused axes of the last row removed."""
    rows, cols = math.ceil(n / ncols), min(n, ncols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    for ax in axes.flat[n:]:
        fig.delaxes(ax)
    return fig, list(axes.flat[:n])


def step_axis(ax) -> None:
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(5, steps=[1, 2, 2.5, 5, 10]))
    ax.xaxis.set_major_formatter(FuncFormatter(step_label))
    ax.set(xlabel="environment steps")


def draw_curves(ax, grid: np.ndarray, arms: list[tuple[str, tuple]], label=lambda arm: arm) -> None:
    """Seed-mean curves with ± sample-std bands, one line per arm, n in every legend entry, a readable step axis."""
    for arm, (mean, std, n) in arms:
        ax.plot(grid, mean, label=f"{label(arm)} (n={n})", **style(arm))
        ax.fill_between(grid, mean - std, mean + std, alpha=0.15, color=style(arm)["color"], linewidth=0)
    step_axis(ax)
    ax.legend(fontsize=7)


def figure4(args: Args, s: Scored, plt):
    """Learning curves of the report's arms, one panel per environment that has any; and the environments without."""
    envs = [e for e in args.envs if any((e, a) in s.curves for a in args.algos)]
    if not envs:
        return None, list(args.envs)
    fig, axes = panels(plt, len(envs), 3)
    for ax, env_id in zip(axes, envs):
        draw_curves(ax, s.grids[env_id], [(a, s.curves[env_id, a]) for a in args.algos if (env_id, a) in s.curves])
        ax.set(title=env_id, ylabel="episodic return")
    fig.tight_layout()
    return fig, [e for e in args.envs if e not in envs]


def mechanism_figure(args: Args, s: Scored, plt):
    """CAPO's mean omega (top) and mean eps_t (bottom) per iteration, seed-mean, per environment that logged them."""
    series = {}
    for (env_id, arm, _), r in sorted(s.runs.items()):
        if arm in args.algos and "mechanism" in r:
            series.setdefault(env_id, {}).setdefault(arm, []).append(np.array(r["mechanism"]["rows"], dtype=float))
    envs = [e for e in args.envs if e in series]
    if not envs:
        return None
    fig, axes = plt.subplots(2, len(envs), figsize=(4.5 * len(envs), 6.0), squeeze=False)
    columns = {"omega": 1, "eps_t": 3}  # read_events' columns: step, omega_mean, omega_std, eps_mean
    for col, env_id in enumerate(envs):
        for arm, rows in series[env_id].items():
            n = min(len(x) for x in rows)
            mean = np.mean([x[:n] for x in rows], 0)
            for ax, j in zip(axes[:, col], columns.values()):
                ax.plot(mean[:, 0], mean[:, j], label=f"{arm} (n={len(rows)})", **style(arm))
        for ax, name in zip(axes[:, col], columns):
            step_axis(ax)
            ax.set(title=f"{env_id}: mean {name}", ylim=(0, 1) if name == "omega" else (0, 0.3))
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def sensitivity_figure(args: Args, s: Scored, plt):
    """PPO, CAPO and its batch-mean control in each sensitivity cell that has runs, a row per environment."""
    rows = {
        e: [c for c in args.cells if (e, f"capo{c}") in s.curves or (e, f"ppo{c}") in s.curves]
        for e in sensitivity_envs(args, s)
    }
    rows = {e: cs for e, cs in rows.items() if cs}
    if not rows:
        return None
    ncols = max(map(len, rows.values()))
    fig, axes = plt.subplots(len(rows), ncols, figsize=(3.6 * ncols, 3.0 * len(rows)), squeeze=False)
    for ax_row, (env_id, cells) in zip(axes, rows.items()):
        for ax in ax_row[len(cells) :]:
            fig.delaxes(ax)
        for ax, c in zip(ax_row, cells):
            arms = [
                (a, s.curves[env_id, a])
                for a in (f"ppo{c}", f"capo{c}", f"capo-batch-mean{c}")
                if (env_id, a) in s.curves
            ]
            draw_curves(ax, s.grids[env_id], arms, label=lambda arm: arm.split("+")[0])
            ax.set(title=f"{env_id} {c[1:] or 'defaults'}")
    fig.tight_layout()
    return fig


def plot(args: Args, s: Scored) -> tuple[list[Path], list[str]]:
    """Figure 4, CAPO's mechanism and the sensitivity study as PNGs; and notes on what has no panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig4, skipped = figure4(args, s, plt)
    figures = {
        "figure4_returns.png": fig4,
        "capo_mechanism.png": mechanism_figure(args, s, plt),
        "sensitivity.png": sensitivity_figure(args, s, plt),
    }
    paths = []
    for name, fig in figures.items():
        if fig is not None:
            args.figures_dir.mkdir(parents=True, exist_ok=True)
            paths.append(args.figures_dir / name)
            fig.savefig(paths[-1], dpi=80)
            plt.close(fig)
    notes = (
        [f"Figure 4 has no panel for {', '.join(skipped)}: no runs of {', '.join(args.algos)} there."]
        if skipped
        else []
    )
    return paths, notes


# --- beyond the paper: MuJoCo locomotion -------------------------------------------------------------------
def last_episodes_mean(r: dict, last: int = CLEANRL_LAST_EPISODES) -> float:
    """Open RL Benchmark's score of a run: the mean of its last `last` episodic returns (all of them if fewer)."""
    returns = [v for _, v in r["returns"]]
    return float(np.mean(returns[-last:])) if returns else float("nan")


def beyond_anchor(s: Scored, env_id: str) -> tuple[np.ndarray, Difference | None]:
    """ppo+ref by CleanRL's table metric, and ours − CleanRL's published mean with Welch's interval (its population std
    made a sample std at n = 3)."""
    ours = finite([last_episodes_mean(s.runs[env_id, "ppo+ref", seed]) for seed in s.seeds(env_id, "ppo+ref")])
    if len(ours) < 2:
        return ours, None
    mean, pop_std = CLEANRL_MUJOCO[env_id]
    std = pop_std * math.sqrt(CLEANRL_SEEDS / (CLEANRL_SEEDS - 1))
    lo, hi = welch_from_stats(ours.mean(), ours.std(ddof=1), len(ours), mean, std, CLEANRL_SEEDS)
    return ours, Difference(float(ours.mean() - mean), lo, hi, len(ours), CLEANRL_SEEDS)


def beyond_paragraph(args: Args, s: Scored, env_id: str) -> str:
    d = s.difference(env_id, "capo+ref", "ppo+ref")
    if d is None:
        why = s.why_not_compared(env_id, "capo+ref", "ppo+ref")
        return f"**{env_id}.** {'Not run yet' if why == 'not run' else f'CAPO − PPO has {why} so far'}."
    text = [
        f"**{env_id}.** Under the reference PPO, CAPO scores {s.scores(env_id, 'capo+ref').mean():.2f} and PPO "
        f"{s.scores(env_id, 'ppo+ref').mean():.2f} in final-stage return: CAPO − PPO {d.diff:+.2f} {interval(d.lo, d.hi)} "
        f"(n = {d.n_a}, {d.n_b}), {outcome(d)}; P(CAPO > PPO) {poi_text(s, 'capo+ref', 'ppo+ref', [env_id], args.bootstrap)}."
    ]
    ev = {a: [e["mean"] for e in s.evaluations(env_id, a)] for a in BEYOND_ARMS}
    if all(len(v) > 1 for v in ev.values()):
        e = difference(ev["capo+ref"], ev["ppo+ref"])
        agree = (
            "cannot tell them apart either"
            if e.direction == d.direction == 0
            else "agree"
            if e.direction == d.direction
            else "say otherwise"
        )
        text.append(
            f"The deterministic evaluations {agree}: CAPO − PPO {e.diff:+.2f} {interval(e.lo, e.hi)} (n = {e.n_a}, {e.n_b})."
        )
    if d.direction != 0:
        control = s.difference(env_id, "capo+ref", "capo-batch-mean+ref")
        meaning = f": {CONTROL_MEANING[control.direction]}" if control and d.direction == 1 else ""
        text.append(
            f"CAPO − `capo-batch-mean+ref` is {control if control else s.why_not_compared(env_id, 'capo+ref', 'capo-batch-mean+ref')}{meaning}."
        )
    ours, anchor = beyond_anchor(s, env_id)
    if anchor is not None:
        text.append(
            f"Our PPO by CleanRL's metric is {ours.mean():.2f} against CleanRL's published {CLEANRL_MUJOCO[env_id][0]:.2f}"
            f"{f' (for {CLEANRL_OTHER_VERSION[env_id]}, another version)' if env_id in CLEANRL_OTHER_VERSION else ''}: "
            f"{anchor.diff:+.2f} {interval(anchor.lo, anchor.hi)}, "
            f"{'within noise' if anchor.direction == 0 else 'higher beyond noise' if anchor.direction == 1 else 'lower beyond noise'}."
        )
    return " ".join(text)


def beyond_section(args: Args, s: Scored, stale: dict) -> list[str]:
    """Issue 25's part: Table 2 rows, the verdict, a paragraph per environment, CleanRL's anchor, completeness and cost."""
    arms = [*BEYOND_ARMS, *(a for a in ("capo-batch-mean+ref",) if any(s.seeds(e, a) for e in args.beyond_envs))]
    lines = [
        "",
        "## Beyond the paper: MuJoCo locomotion",
        "",
        "The paper says CAPO's advantage is largest in high-dimensional locomotion; it reports no MuJoCo result. Here "
        f"{', '.join(args.beyond_envs)} (gymnasium's -v4, the versions of CleanRL's published table, but Pusher-v5: gymnasium refuses Pusher-v4 under "
        "mujoco 3, and CleanRL's Pusher-v4 figure, made under mujoco 2.x, is set beside it as another version; "
        '`pip install -e ".[mujoco]"`) '
        "at 1M steps under the reference PPO only (`ppo+ref`, `capo+ref`: CleanRL's `ppo_continuous_action.py` "
        "settings for both, `[env.ref]` of the presets), same seeds. These environments never enter the paper's "
        "tables, its IQM or the sections above.",
        "",
        "### Table 2 rows: final-stage return and deterministic evaluation",
        "",
        "| environment | arm | per seed | final-stage mean ± std | deterministic evaluation | seeds |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in args.beyond_envs:
        for arm in arms:
            vals, old = s.scores(env_id, arm), stale.get((env_id, arm), {})
            lines.append(
                f"| {env_id} | {arm} | {', '.join(fmt(v) for v in vals) or 'not run'} | {mean_std(vals)} | "
                f"{evaluation_text(s.evaluations(env_id, arm))} | {seed_list(s.seeds(env_id, arm))}"
                f"{f' (stale: {seed_list(old)})' if old else ''} |"
            )
    lines += [
        "",
        "### Verdict: CAPO − PPO under the reference PPO",
        "",
        "| environment | CAPO − PPO | 95% CI | n (CAPO, PPO) | P(CAPO > PPO) [95% CI] | CAPO − batch-mean [95% CI] (n) |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in args.beyond_envs:
        d = s.difference(env_id, "capo+ref", "ppo+ref")
        if d is None:
            lines.append(f"| {env_id} | {s.why_not_compared(env_id, 'capo+ref', 'ppo+ref')} | | | | |")
            continue
        control = (
            ""
            if d.direction == 0
            else str(
                s.difference(env_id, "capo+ref", "capo-batch-mean+ref")
                or s.why_not_compared(env_id, "capo+ref", "capo-batch-mean+ref")
            )
        )
        lines.append(
            f"| {env_id} | {d.diff:+.2f} | {interval(d.lo, d.hi)} | {d.n_a}, {d.n_b} | "
            f"{poi_text(s, 'capo+ref', 'ppo+ref', [env_id], args.bootstrap)} | {control} |"
        )
    if diffs := [d for e in args.beyond_envs if (d := s.difference(e, "capo+ref", "ppo+ref"))]:
        lines += ["", chance_line(diffs)]
    lines += [""] + [x for env_id in args.beyond_envs for x in (beyond_paragraph(args, s, env_id), "")]
    lines += [
        "### Anchor: our PPO beside CleanRL's published `ppo_continuous_action.py`",
        "",
        "CleanRL's MuJoCo v4 table (its docs, `docs/rl-algorithms/ppo.md`, from `docs/benchmark/ppo_continuous_action.md`: "
        "3 seeds, 1M steps) is made by Open RL Benchmark (`openrlbenchmark/rlops.py`), which scores a run by the plain "
        f"mean of its last {CLEANRL_LAST_EPISODES} logged `charts/episodic_return` values (training episodes, sampled "
        "actions; with one env the last 100 episodes) and prints mean ± the population std (ddof 0) over seeds. Ours "
        "below is `ppo+ref` scored the same way from the stored episodes and printed the same way, mean ± population "
        "std; Welch's interval uses both as sample stds (CleanRL's × √(3/2) at n = 3).",
        "",
        "| environment | CleanRL, mean ± population std (n = 3) | ours, same metric, mean ± population std | ours − CleanRL | "
        "95% CI (n) | beyond noise? |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in args.beyond_envs:
        ours, anchor = beyond_anchor(s, env_id)
        mean, std = CLEANRL_MUJOCO[env_id]
        verdict = "" if anchor is None else {1: "yes, higher", -1: "yes, lower", 0: "no"}[anchor.direction]
        # np.std: ddof 0, as CleanRL's
        ours_text = f"{ours.mean():.2f} ± {ours.std():.2f} (n={len(ours)})" if len(ours) else "not run"
        other = f" ({CLEANRL_OTHER_VERSION[env_id]}: another version)" if env_id in CLEANRL_OTHER_VERSION else ""
        lines.append(
            f"| {env_id} | {mean:.2f} ± {std:.2f}{other} | {ours_text} | "
            f"{'' if anchor is None else f'{anchor.diff:+.2f}'} | {'' if anchor is None else f'{interval(anchor.lo, anchor.hi)} (n={anchor.n_a}, 3)'} | {verdict} |"
        )
    expected = {(e, a): tuple(range(1, 11)) for e in args.beyond_envs for a in BEYOND_ARMS}
    expected |= {
        (e, "capo-batch-mean+ref"): tuple(range(1, 11)) for e in args.beyond_envs if control_needed(s, e, "+ref")
    }
    missing = [
        f"{e} {a} seeds {seed_list(m)}"
        for (e, a), want in expected.items()
        if (m := sorted(set(want) - set(s.seeds(e, a)) - set(stale.get((e, a), {}))))
    ]
    old = [f"{e} {a} seeds {seed_list(seeds)}" for (e, a), seeds in stale.items()]
    lines += [
        "",
        "### Completeness",
        "",
        f"Expected: seeds 1-10 of {', '.join(BEYOND_ARMS)} on each, and of `capo-batch-mean+ref` where CAPO − PPO "
        f"excludes 0. Missing: {'; '.join(missing) or 'none'}. Stale: {'; '.join(old) or 'none'}.",
    ]
    lines += wall_time_section(args, s, stale, "### Wall time")
    lines += [
        "",
        "![mujoco_returns]("
        + Path(os.path.relpath(args.figures_dir, args.out.parent)).as_posix()
        + "/mujoco_returns.png)"
        if any(s.curves)
        else "No learning curves yet: no runs.",
    ]
    return lines


def beyond_readme_rows(args: Args, s: Scored, stale: dict) -> list[str]:
    """The README verdict's rows for the environments beyond the paper, under a row that says so; none before any run."""
    if not s.cells:
        return []
    rows = ["| *beyond the paper: MuJoCo, reference PPO only* | | | | |"]
    for env_id in args.beyond_envs:
        d = s.difference(env_id, "capo+ref", "ppo+ref")
        old = " stale" if stale_arms(s, stale, env_id, BEYOND_ARMS) else ""
        if d is None:
            rows.append(
                f"| {env_id} | none (not in the paper) | – (the paper sets none) | {s.why_not_compared(env_id, 'capo+ref', 'ppo+ref')} | not measured yet |"
            )
            continue
        rows.append(
            f"| {env_id} | none (not in the paper) | – (the paper sets none) | {d.diff:+.2f} {interval(d.lo, d.hi)} (n = {d.n_a}, {d.n_b}){old} | "
            "{} under the reference PPO{} |".format(*short_outcome(s, env_id, "+ref", d))
        )
    return rows


def beyond_figure(args: Args, s: Scored) -> Path | None:
    """Learning curves of the MuJoCo arms, one panel per environment with runs: benchmark/figures/mujoco_returns.png."""
    envs = [e for e in args.beyond_envs if any((e, a) in s.curves for a in (*BEYOND_ARMS, "capo-batch-mean+ref"))]
    if not envs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = panels(plt, len(envs), 3)
    for ax, env_id in zip(axes, envs):
        draw_curves(
            ax,
            s.grids[env_id],
            [(a, s.curves[env_id, a]) for a in (*BEYOND_ARMS, "capo-batch-mean+ref") if (env_id, a) in s.curves],
        )
        ax.set(title=f"{env_id} (beyond the paper)", ylabel="episodic return")
    fig.tight_layout()
    args.figures_dir.mkdir(parents=True, exist_ok=True)
    path = args.figures_dir / "mujoco_returns.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


if __name__ == "__main__":
    main(tyro.cli(Args))
