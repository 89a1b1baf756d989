"""Humanoid-v4, the one cell where CAPO beats PPO in both measures (issue 42): whether packing seeds into one process
is neutral (the packed store against the one-seed-per-process cells), what the gain is made of (episode length and
reward per step, omega and eps_t over training), and its figure."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from reporting.cells import Difference, Scored, difference, fmt, interval, load, seed_list
from reporting.figures import draw_curves, save
from reporting.provenance import process_wall
from reporting.store import BEYOND_ARMS
from sweep.settings import ROOT

GAIN_ENV = "Humanoid-v4"
GAIN_ARMS = ("ppo+ref", "capo+ref", "capo-batch-mean+ref")  # the figure's; the episode table adds the halves
SHAPE_ARMS = (*GAIN_ARMS, "capo-adv-only+ref", "capo-clip-only+ref")
POINTS = (0.1, 0.4, 0.7, 1.0)  # shares of the budget at which omega and eps_t are read


def paired(a: dict[int, float], b: dict[int, float]) -> Difference | None:
    """mean over the seeds both hold of a[s] - b[s], with the t interval of that mean; None below 2 shared seeds."""
    from scipy import stats

    d = np.array([a[s] - b[s] for s in sorted(a.keys() & b.keys()) if math.isfinite(a[s] - b[s])])
    if len(d) < 2:
        return None
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d))
    return Difference(float(d.mean()), float(d.mean() - half), float(d.mean() + half), len(d), len(d))


def by_seed(s: Scored, env_id: str, arm: str, seeds=None) -> dict[int, float]:
    return {k: s.finals[env_id, arm, k] for k in s.seeds(env_id, arm) if seeds is None or k in seeds}


def packing(r: dict) -> int:
    """How many seeds trained in the process that made this run (meta.process.seeds; 1 for an imported run)."""
    return len(r["meta"].get("process", {}).get("seeds", [0]))


def shown(path: Path) -> str:
    """A path as the report names it: from the project's root where it lies inside it."""
    return path.resolve().relative_to(ROOT).as_posix() if path.resolve().is_relative_to(ROOT) else str(path)


def said(d: Difference | None) -> str:
    if d is None:
        return "too few seeds"
    return f"{d.diff:+.2f} {interval(d.lo, d.hi)} (n = {d.n_a}{'' if d.n_a == d.n_b else f', {d.n_b}'})"


def packing_section(args, one: Scored) -> list[str]:
    """Each arm's packed runs (args.packed_dir) against the same cell run one seed per process (the main store), Welch
    over all of each and paired by seed; CAPO − PPO in each condition and the difference between the two conditions."""
    lines = ["", "### Packing: seeds trained together against one seed per process", ""]
    packed = (
        load(dataclasses.replace(args, results_dir=args.packed_dir), args.beyond_envs)[1]
        if args.packed_dir.is_dir()
        else None
    )
    envs = [e for e in args.beyond_envs if packed and all(packed.seeds(e, a) for a in BEYOND_ARMS)]
    if not envs:
        return lines + [f"Not run yet (the packed runs go to `{shown(args.packed_dir)}`)."]
    lines += [
        "Seed s of a process that trains K seeds together is meant to be an equally valid run of the same algorithm: "
        "its initial parameters, environments and update are its single run's (`tests/test_seeds.py` checks the "
        "update step by step for K = 1, 2, 5), only its random stream is shared with the process. Here the same "
        f"seeds are trained again packed, into a store of their own (`{shown(args.packed_dir)}`), "
        "and held against the cells run one seed per process: per arm over all seeds of each (Welch) and paired by "
        "seed (packed − one per process on the seeds both hold, t interval); then CAPO − PPO in each condition on the "
        "packed seeds, and how much packing moves it (paired by seed).",
        "",
        "| environment | arm | packed (seeds per process) | one per process | packed − one, Welch 95% | paired by seed | identical seeds |",
        "|---|---|---|---|---|---|---|",
    ]
    verdicts = []
    for env_id in envs:
        solo = {a: [k for k in one.seeds(env_id, a) if packing(one.runs[env_id, a, k]) == 1] for a in BEYOND_ARMS}
        moved, checks = [], []
        for arm in BEYOND_ARMS:
            p, o = by_seed(packed, env_id, arm), by_seed(one, env_id, arm, solo[arm])
            w, pd = difference(list(p.values()), list(o.values())), paired(p, o)
            same = sum(
                packed.runs[env_id, arm, k]["returns"] == one.runs[env_id, arm, k]["returns"]
                for k in p.keys() & o.keys()
            )
            ks = sorted({packing(packed.runs[env_id, arm, k]) for k in p})
            lines.append(
                f"| {env_id} | {arm} | {fmt(np.mean(list(p.values())))} (n = {len(p)}, seeds {seed_list(sorted(p))}, "
                f"K = {', '.join(map(str, ks))}) | {fmt(np.mean(list(o.values())))} (n = {len(o)}) | {said(w)} | "
                f"{said(pd)} | {same} of {len(p.keys() & o.keys())} |"
            )
            moved += [f"{arm} ({how})" for how, d in (("Welch", w), ("paired", pd)) if d is not None and d.direction]
            checks += [w, pd]
        seeds = set(packed.seeds(env_id, "capo+ref")) & set(packed.seeds(env_id, "ppo+ref"))
        cp = {c: by_seed(packed, env_id, c, seeds) for c in ("capo+ref", "ppo+ref")}
        co = {c: by_seed(one, env_id, c, seeds & set(solo[c])) for c in ("capo+ref", "ppo+ref")}
        gap_p = paired(cp["capo+ref"], cp["ppo+ref"])
        gap_o = paired(co["capo+ref"], co["ppo+ref"])
        both = seeds & set(solo["capo+ref"]) & set(solo["ppo+ref"])
        shift = paired(
            {k: cp["capo+ref"][k] - cp["ppo+ref"][k] for k in both},
            {k: co["capo+ref"][k] - co["ppo+ref"][k] for k in both},
        )
        judged = [d for d in (*checks, shift) if d is not None]
        if shift is None or len(judged) < len(checks) + 1:
            verdict = "there are too few seeds to judge packing (each comparison needs 2 or more on both sides)"
        elif not moved and not shift.direction:
            verdict = (
                f"no arm's packed runs differ from its one-per-process runs beyond noise, and packing moves CAPO − PPO "
                f"by {said(shift)}, within noise"
            )
        else:
            verdict = (
                f"packing differs beyond noise in {', '.join(moved + ['CAPO − PPO'] * bool(shift.direction))} "
                f"(CAPO − PPO moved by {said(shift)}); of these {len(judged)} separate 5% tests about "
                f"{0.05 * len(judged):.2f} would exclude 0 by chance"
            )
        verdicts.append(verdict)
        processes = {
            (a, tuple(r["meta"]["process"]["seeds"])): process_wall(r["meta"]["process"])
            for (e, a, _), r in packed.runs.items()
            if e == env_id and "wall_time_s" in r["meta"].get("process", {})
        }
        lines += [
            "",
            f"**{env_id}.** CAPO − PPO paired by seed on seeds {seed_list(sorted(seeds))}: packed {said(gap_p)}; one seed per "
            f"process {said(gap_o)}. On this evidence {verdict}. The intervals are wide at these n: a difference smaller than "
            f"their half-width would not show. The packed runs took {len(processes)} processes, "
            f"{sum(processes.values()) / 3600:.2f} core-hours (one torch thread each).",
        ]
    return lines


def episode_shape(r: dict, final_fraction: float) -> tuple[float, float]:
    """A one-env run's final-stage mean episode length and reward per step: with one env, consecutive episode ends
    are an episode apart, so an episode's length is its end step minus the previous end step. A run resumed from a
    checkpoint at step S (meta.process.resumed_from_step) restarted its env from a reset at S and dropped the episode
    it was in: the first episode ending after S began at S."""
    steps, returns = np.array(r["returns"], dtype=float).reshape(-1, 2).T
    starts = np.concatenate([[0.0], steps[:-1]])
    resumed = r["meta"].get("process", {}).get("resumed_from_step")
    if resumed is not None:
        starts = np.where((starts <= resumed) & (steps > resumed), float(resumed), starts)
    lengths = steps - starts
    last = steps > (1 - final_fraction) * r["meta"]["args"]["total_timesteps"]
    return float(lengths[last].mean()), float((returns[last] / lengths[last]).mean())


def mechanism_at(r: dict, share: float) -> tuple[float, float, float]:
    """(mean omega, its std within the batch, mean eps_t) of the iteration nearest `share` of the budget (read_events'
    columns: step, omega_mean, omega_std, eps_mean)."""
    rows = np.array(r["mechanism"]["rows"], dtype=float)
    i = int(np.argmin(np.abs(rows[:, 0] - share * r["meta"]["args"]["total_timesteps"])))
    return float(rows[i, 1]), float(rows[i, 2]), float(rows[i, 3])


def gain_section(args, s: Scored) -> list[str]:
    """What the Humanoid-v4 gain is made of, from what the store records: episodes' length and reward per step in the
    final stage per arm, and omega and eps_t over training on every MuJoCo body."""
    lines = ["", f"### What the {GAIN_ENV} gain is made of", ""]
    one_env = {
        (e, a): [k for k in s.seeds(e, a) if s.runs[e, a, k]["meta"]["args"].get("num_envs") == 1]
        for e in args.beyond_envs
        for a in SHAPE_ARMS
    }
    if not any(one_env.values()):
        return lines + ["No one-env MuJoCo run yet."]
    lines += [
        f"Final-stage episodes (those ending in the last {args.final_fraction:.0%} of the budget, the final-stage return's): mean length and "
        "mean reward per step (return / length), seed-mean ± sample std over seeds. A higher return from longer "
        "episodes at the same reward per step means the policy falls less often, not that it moves better.",
        "",
        "| environment | arm | episode length | reward per step | seeds |",
        "|---|---|---|---|---|",
    ]
    shapes = {
        cell: np.array([episode_shape(s.runs[(*cell, k)], args.final_fraction) for k in seeds])
        for cell, seeds in one_env.items()
        if seeds
    }
    for (env_id, arm), shape in shapes.items():
        sd = shape.std(0, ddof=1) if len(shape) > 1 else np.full(2, np.nan)
        lines.append(
            f"| {env_id} | {arm} | {shape[:, 0].mean():.1f} ± {sd[0]:.1f} | {shape[:, 1].mean():.3f} ± {sd[1]:.3f} | "
            f"{seed_list(one_env[env_id, arm])} |"
        )
    if all(len(shapes.get((GAIN_ENV, a), ())) > 1 for a in ("capo+ref", "ppo+ref")):
        c, p = shapes[GAIN_ENV, "capo+ref"], shapes[GAIN_ENV, "ppo+ref"]
        length, per_step = difference(c[:, 0], p[:, 0]), difference(c[:, 1], p[:, 1])
        win = s.difference(GAIN_ENV, "capo+ref", "ppo+ref")
        words = {1: "longer", -1: "shorter", 0: "not told apart in length"}, {1: "more", -1: "less", 0: "the same"}
        reading = (
            f"CAPO's episodes are {words[0][length.direction]}, with {words[1][per_step.direction]} reward per step "
            + ("as far as the seeds can tell" if per_step.direction == 0 else "beyond noise")
            + (
                ": where CAPO wins, it falls less often"
                if win is not None and win.direction == 1 and length.direction == 1 and per_step.direction == 0
                else ""
            )
        )
        lines += [
            "",
            f"On {GAIN_ENV}, CAPO − PPO in final-stage episode length {said(length)}, in reward per step {said(per_step)}: "
            f"{reading}.",
        ]
    header = " | ".join(f"ω at {p:.0%}" for p in POINTS) + " | " + " | ".join(f"ε at {p:.0%}" for p in POINTS)
    lines += [
        "",
        "CAPO's ω and ε_t at shares of the budget, on every MuJoCo body: the batch's mean ω (and, in brackets, its std "
        "over the batch's samples) and mean ε_t, as logged (`capo/omega_mean`, `capo/omega_std`, `capo/eps_mean`), "
        "seed-mean over `capo+ref`'s seeds. Does CAPO's mechanism look different where it wins?",
        "",
        f"| environment | {header} | seeds |",
        "|---|" + "---|" * (2 * len(POINTS) + 1),
    ]
    means = {}
    for env_id in args.beyond_envs:
        seeds = [k for k in s.seeds(env_id, "capo+ref") if "mechanism" in s.runs[env_id, "capo+ref", k]]
        if not seeds:
            continue
        at = means[env_id] = np.array(
            [[mechanism_at(s.runs[env_id, "capo+ref", k], p) for p in POINTS] for k in seeds]
        ).mean(0)
        lines.append(
            f"| {env_id} | "
            + " | ".join(f"{m:.3f} ({sd:.3f})" for m, sd in at[:, :2])
            + " | "
            + " | ".join(f"{x:.3f}" for x in at[:, 2])
            + f" | {seed_list(seeds)} |"
        )
    wins = {e for e in means if (d := s.difference(e, "capo+ref", "ppo+ref")) is not None and d.direction == 1}
    rest = [means[e][:, 0] for e in means if e not in wins]
    if GAIN_ENV in wins and rest:
        lo, hi = min(x.min() for x in rest), max(x.max() for x in rest)
        own = means[GAIN_ENV][:, 0]
        inside = lo <= own.min() and own.max() <= hi
        lines += [
            "",
            f"On {GAIN_ENV} the batch-mean ω runs {own.min():.3f}–{own.max():.3f} over these points, "
            f"{'inside' if inside else 'outside'} the {lo:.3f}–{hi:.3f} of the bodies where CAPO does not beat PPO beyond "
            f"noise ({', '.join(e for e in means if e not in wins)}): "
            + (
                "CAPO's average horizon and clip there are within what the other bodies get, so they alone do not set it apart."
                if inside
                else "its average horizon and clip differ from theirs."
            ),
        ]
    if (GAIN_ENV, "capo+ref") in s.curves:
        lines += [
            "",
            f"![{GAIN_ENV.lower()}_returns]("
            + Path(os.path.relpath(args.figures_dir, args.out.parent)).as_posix()
            + f"/{GAIN_ENV.lower()}_returns.png)",
        ]
    return lines


def gain_figure(args, s: Scored) -> Path | None:
    """Humanoid-v4's learning curves of PPO, CAPO and its batch-mean control, seed-mean with ± std bands."""
    arms = [(a, s.curves[GAIN_ENV, a]) for a in GAIN_ARMS if (GAIN_ENV, a) in s.curves]
    if not arms:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    draw_curves(ax, s.grids[GAIN_ENV], arms)
    ax.set(title=f"{GAIN_ENV}: reference PPO, CAPO and its batch-mean control", ylabel="episodic return")
    fig.tight_layout()
    return save(args, fig, f"{GAIN_ENV.lower()}_returns.png")
