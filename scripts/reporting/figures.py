"""The report's figures: Figure 4 beside the paper's, CAPO's mechanism, the sensitivity cells (matplotlib, Agg)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from reporting.cells import Scored, normalised_scores, sensitivity_envs, setting_groups
from reporting.settings import Args
from reporting.stats import comparison_rng, stratified_bootstrap_profile
from reporting.store import BEYOND_ARMS, SETTINGS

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


def step_label(x: float, _pos=None) -> str:
    """A step axis tick: 0, 500, 100k, 1.5M."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:g}{suffix}"
    return f"{x:g}"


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


def save(args: Args, fig, name: str) -> Path:
    """One figure as a PNG in --figures-dir, closed once written."""
    import matplotlib.pyplot as plt

    args.figures_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figures_dir / name, dpi=80)
    plt.close(fig)
    return args.figures_dir / name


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
    paths = [save(args, fig, name) for name, fig in figures.items() if fig is not None]
    notes = (
        [f"Figure 4 has no panel for {', '.join(skipped)}: no runs of {', '.join(args.algos)} there."]
        if skipped
        else []
    )
    return paths, notes


PROFILE_TAUS = np.linspace(0, 1, 101)
PROFILE_NOTE = (
    "performance_profiles: rliable's score distributions. Each panel compares the arms of one setting; on the x axis "
    "a normalised final-stage return tau (per environment, as for the IQM), on the y axis the share of runs above it "
    "(the mean over environments), with a 95% stratified-bootstrap band. A curve above another at every tau "
    "dominates it; the area under a curve is the arm's mean normalised score."
)


def profile_figure(args: Args, s: Scored, beyond: Scored) -> Path | None:
    """Performance profiles of each setting's arms on the paper's grid and of the MuJoCo arms beyond it."""
    panels_ = [  # the setting is what follows the algorithm's name: "" or "+ref"
        (s, args.envs, arms, f"paper's grid, {SETTINGS[arms[0].removeprefix(arms[0].split('+')[0])]}")
        for arms in setting_groups(args.algos)
    ]
    panels_.append((beyond, args.beyond_envs, list(BEYOND_ARMS), "MuJoCo, reference PPO"))
    drawn = [(sc, *normalised_scores(sc, envs, arms), arms, where) for sc, envs, arms, where in panels_]
    drawn = [d for d in drawn if d[1]]
    if not drawn:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = panels(plt, len(drawn), 3)
    for ax, (_, envs, normalised, arms, where) in zip(axes, drawn):
        for arm in arms:
            name = f"profile of {arm} among {', '.join(arms)} on {', '.join(envs)}"
            point, lo, hi = stratified_bootstrap_profile(
                normalised[arm], PROFILE_TAUS, args.bootstrap, comparison_rng(name)
            )
            ax.plot(PROFILE_TAUS, point, label=arm, **style(arm))
            ax.fill_between(PROFILE_TAUS, lo, hi, alpha=0.15, color=style(arm)["color"], linewidth=0)
        ax.set(
            title=f"{where}, {len(envs)} environments",
            xlabel="normalised final-stage return tau",
            ylabel="share of runs above tau",
            xlim=(0, 1),
            ylim=(0, 1.02),
        )
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save(args, fig, "performance_profiles.png")
