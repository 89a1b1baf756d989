"""The ω study's settings: scripts/omega_mc.py's flags and defaults, which the study's modules take as an argument."""

from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCarContinuous-v0")
# MuJoCo: 30% of the sweep's 1M, to keep the study near 3 core-hours
BUDGETS = {
    "CartPole-v1": 200_000,
    "Acrobot-v1": 200_000,
    "MountainCarContinuous-v0": 100_000,
    "Hopper-v4": 300_000,
    "HalfCheetah-v4": 300_000,
    "InvertedPendulum-v4": 1_000_000,
    "Humanoid-v4": 1_000_000,
}
# Where CAPO beats PPO (benchmark/RESULTS.md's MuJoCo part), studied as it won there: the arm (scripts/sweep/plan.py's
# names: capo+ref is the reference PPO's settings and the presets' [env.ref]) at the sweep's budget, the environments
# above at the presets' CAPO flags
ARMS = {"InvertedPendulum-v4": "capo+ref", "Humanoid-v4": "capo+ref"}
# Humanoid-v4's gain over PPO opens after about 40% of its 1M steps: studied at the points of --points from here on
FIRST_POINT = {"Humanoid-v4": 0.5}
POINTS = (0.1, 0.3, 0.6, 1.0)
# Samples per point and Monte Carlo rollouts per sample by default; on MuJoCo (Sim.mujoco) fewer, since its steps are
# 10-50x classic control's and its rollouts run the full horizon h = 299 while the policy stays up. At 128 x 32
# Hopper-v4 and HalfCheetah-v4 cost 113 core-minutes in OMEGA.md (2026-12-18, a resumed seed's training uncounted); their
# standard errors are sqrt(48/32) = 1.22x the classic ones and their deciles hold half the samples.
COUNTS, MUJOCO_COUNTS = (256, 48), (128, 32)


@dataclass
class Args:
    envs: tuple[str, ...] = ENVS
    """environments whose state can be copied exactly: classic control, and MuJoCo's (Hopper-v4, HalfCheetah-v4, ...)"""
    seeds: tuple[int, ...] = (1, 2, 3)
    """one CAPO training run per seed and environment"""
    budget: int | None = None
    """training steps of every environment; default 200k for CartPole-v1 and Acrobot-v1, 100k for MountainCarContinuous-v0,
    300k for Hopper-v4 and HalfCheetah-v4"""
    points: tuple[float, ...] = POINTS
    """the points of each training run (fractions of its budget) at which the estimators are tested (Humanoid-v4: those
    from FIRST_POINT on)"""
    samples: int | None = None
    """samples of each batch whose true advantage is estimated; default 256 (128 on MuJoCo: MUJOCO_COUNTS)"""
    rollouts: int | None = None
    """Monte Carlo rollouts for Q(s, a) and as many for V(s), per sample (the issue asks for at least 16); default 48
    (32 on MuJoCo: MUJOCO_COUNTS)"""
    continuations: int = 0
    """M: continuations of the batch from each sample (the batch's action, then the policy to the episode's or the
    batch's end), for each estimator's conditional mean and variance given the sample (issue 34: bias and variance
    apart); 0: none, as the first study"""
    cut: float = 0.05
    """the Monte Carlo horizon h is the smallest with gamma^h <= cut (then the critic bootstraps)"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the training flags of each environment: its [all], [ppo_capo] and [capo] tables (not its budget)"""
    work_dir: Path = ROOT / "runs" / "omega"
    """the training runs (train/: TensorBoard events and the checkpoints kept at each point), not committed"""
    store: Path = ROOT / "benchmark" / "omega"
    """each point's per-sample results, one JSON file per environment x seed x point, written as the point is done:
    committed as they come, so that a study longer than a session resumes on any machine and --report-only needs
    nothing else"""
    estimate_files: tuple[Path, ...] = (
        ROOT / "benchmark" / "omega_cost_estimate.md",
        ROOT / "benchmark" / "omega_cost_estimate_wins.md",
    )
    """--estimate's outputs, kept (the five first environments', then InvertedPendulum-v4's and Humanoid-v4's): the
    report sets their projection at this study's M beside the measured cost (those that exist)"""
    report: Path = ROOT / "benchmark" / "OMEGA.md"
    figure: Path = ROOT / "benchmark" / "figures" / "omega_error.png"
    report_only: bool = False
    """write the report from the stored per-sample results, computing nothing"""
    estimate: int = 0
    """K > 0: the study's cost before it runs, and nothing else: per environment, train the first seed (kept, so the
    study reuses it), time every point at K samples with the study's rollouts and --continuations, print the core-minutes
    the study would take at its counts and seeds, and stop; the report and the stored results stay as they were"""
