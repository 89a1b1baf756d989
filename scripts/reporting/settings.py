"""The report's settings: scripts/report.py's flags, which the report's modules take as an argument."""

from dataclasses import dataclass
from pathlib import Path

from reporting.store import BEYOND_ENVS, PAPER_ENVS
from sweep.settings import ROOT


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
    packed_dir: Path = ROOT / "benchmark" / "packed"
    """a store of its own: MuJoCo cells trained again with several seeds per process, held against the main store's
    cells run one seed per process (issue 42's packing check)"""
    readme: Path | None = None
    """a file whose block between README_START and README_END gets the short verdict table; default: the project's
    README.md when --out is the default report (benchmark/RESULTS.md), else none"""
