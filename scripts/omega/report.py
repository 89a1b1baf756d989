"""The report of scripts/omega_mc.py's study: its page (write_report: benchmark/OMEGA.md, one section after another,
the sections in sections.py, words.py and bias.py) and its figure (plot: benchmark/figures/omega_error.png)."""

from pathlib import Path

import numpy as np

from omega import aligned
from omega import bias as omega_bias
from omega.measures import deciles, point_measures
from omega.sections import (
    centred_mse_section,
    correlation_section,
    decile_section,
    groups_section,
    intro,
    mse_section,
    settings_section,
)
from omega.settings import ARMS, Args
from omega.words import caveats, plain_words


def write_report(args: "Args", results: dict, settings: dict, command: str, cost: dict) -> str:
    """The page, top-down: how the study works, its settings; where the points were continued, omega_bias's answer
    (what omega tracks) and its bias and variance tables; then the batch's own estimates: r(omega, D), the estimators'
    MSE (raw and centred), the omega deciles, locomotion against classic control (where both are run), the plain
    words from those numbers and their caveats."""
    envs = [e for e in args.envs if e in results]
    points = list(args.points)
    per = {e: {p: [point_measures(r) for r in results[e].get(p, [])] for p in points} for e in envs}
    groups = {
        "classic control": [e for e in envs if not settings[e]["mujoco"]],
        "locomotion (MuJoCo)": [e for e in envs if settings[e]["mujoco"]],
    }
    answer_lines, answer = correlation_section(args, results, per, envs, points)
    mse_lines, fused = mse_section(per, envs, points)
    bias_answer, bias_tables = omega_bias.parts(results, envs, points, groups, cost)
    L = [
        *intro(command, args.continuations),
        *settings_section(args, results, settings, envs, points, cost),
        *aligned.section(results, envs, points, tuple(ARMS)),
        *bias_answer,
        *bias_tables,
        *(
            ["", "The sections below measure the batch's own estimates (no continuations), as the first study did.", ""]
            if bias_answer
            else []
        ),
        *answer_lines,
        *mse_lines,
        *centred_mse_section(per, envs, points),
        *decile_section(results, envs, points),
        *(groups_section(args, results, per, points, groups) if all(groups.values()) else []),
        *plain_words(args, results, per, envs, points, answer, fused),
        *caveats(args),
    ]
    return "\n".join(L)


def plot(results: dict, envs, points, path: Path) -> None:
    """One column per environment, training points as lines, x the omega decile; three scale-free rows: the share of
    samples where A_l is closer to A* than A_s (the paper: rising with omega, above 1/2 at high omega), the MSE of
    A_l over that of A_s, and the MSE of the fused A over that of GAE(0.95)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(envs), figsize=(4.6 * len(envs), 10.5), squeeze=False)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(points)))
    x = np.arange(1, 11)  # toy sizes with fewer than 10 samples are drawn on the first deciles
    seeds = set()
    for col, env_id in enumerate(envs):
        share, ratio, fused = axes[:, col]
        for colour, p in zip(colours, points):
            runs = results[env_id].get(p)
            if not runs:
                continue
            seeds.add(len(runs))
            rows = deciles(runs)
            steps = int(np.mean([r["global_step"] for r in runs]))
            share.plot(
                x[: len(rows)],
                [r["l closer"] for r in rows],
                "o-",
                color=colour,
                label=f"{p:.0%} ({steps / 1000:.0f}k steps)",
            )
            ratio.plot(x[: len(rows)], [r["mse A_l"] / r["mse A_s"] for r in rows], "o-", color=colour)
            fused.plot(x[: len(rows)], [r["mse A"] / r["mse GAE(0.95)"] for r in rows], "o-", color=colour)
        share.axhline(0.5, color="grey", lw=0.8)
        share.set_ylim(0, 1)
        share.set_title(env_id)
        share.set_ylabel("share of samples with |A_l − A*| < |A_s − A*|")
        ratio.set_ylabel("MSE(A_l) / MSE(A_s)   (< 1: A_l better)")
        fused.set_ylabel("MSE(fused A) / MSE(GAE 0.95)   (< 1: A better)")
        for ax in (ratio, fused):
            ax.axhline(1.0, color="grey", lw=0.8)
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        for ax in axes[:, col]:
            ax.set_xticks(x)
            ax.set_xlabel("ω decile (1: lowest ω)")
            ax.grid(alpha=0.3)
        share.legend(title="training point", fontsize=8)
    n = "/".join(str(k) for k in sorted(seeds))
    fig.suptitle(
        f"CAPO's estimators against Monte Carlo advantages A*, by ω decile (the samples of {n} seed{'' if n == '1' else 's'} pooled)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
