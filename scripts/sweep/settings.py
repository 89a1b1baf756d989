"""The sweep runner's settings: scripts/benchmark.py's flags, which the sweep's modules take as an argument."""

import os
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAPER_ENVS = (
    "CartPole-v1",
    "Acrobot-v1",
    "LunarLander-v3",
    "MountainCarContinuous-v0",
    "LunarLanderContinuous-v3",
    "BipedalWalker-v3",
)
# beyond the paper (the mujoco extra): never in its tables or IQM
MUJOCO_ENVS = (
    "Hopper-v4",
    "Walker2d-v4",
    "HalfCheetah-v4",
    "InvertedPendulum-v4",
    "Humanoid-v4",
    "Pusher-v5",
    "Humanoid-v5",
    "Ant-v4",
)
ALGOS = ("capo", "ppo", "a2c")


@dataclass
class Args:
    algos: tuple[str, ...] = ALGOS
    """algorithms to run: capo, ppo, a2c, or an ablation arm (capo-adv-only, capo-clip-only, capo-batch-mean, capo-shuffled)"""
    envs: tuple[str, ...] = PAPER_ENVS
    """environments (keys of the presets file)"""
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """seeds of each (algorithm, environment)"""
    workers: int = os.cpu_count() or 1
    """processes at once, each with one torch thread"""
    seeds_per_process: int = 6
    """seeds of one (environment, arm) trained together in one process (--num-seeds); 1: a process per run"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the per-environment settings"""
    results_dir: Path | None = None
    """where finished runs are recorded; default benchmark/results (committed), or runs/trial-results under --total-timesteps"""
    run_dir: Path | None = None
    """TensorBoard events, checkpoints and a log per process (not committed); default runs/benchmark, or runs/trial-runs under --total-timesteps"""
    total_timesteps: int | None = None
    """override every preset's budget (for quick trials); None keeps the presets'"""
    checkpoint_every: int | None = None
    """steps between checkpoints of each process; default: the presets' checkpoint_every of the environment; 0: none"""
    rerun_stale: bool = False
    """rerun finished runs whose record differs from what would run now (other settings or script version)"""
    dry_run: bool = False
    """print the commands of the runs still to do, run nothing"""
    slurm: Path | None = None
    """write a SLURM array-job script (one task per process: a group of seeds) to this path instead of running"""
    only_index: int | None = None
    """run only the group of seeds with this index (what a SLURM array task does)"""
