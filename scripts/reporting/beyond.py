"""Beyond the paper: MuJoCo locomotion under the reference PPO, beside CleanRL's published numbers; its section, its
README rows and its figure."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from reporting.cells import (
    CONTROL_MEANING,
    Difference,
    Scored,
    chance_line,
    control_against_ppo,
    control_needed,
    difference,
    fmt,
    interim,
    interval,
    mean_std,
    outcome,
    poi,
    poi_side,
    poi_text,
    seed_list,
)
from reporting.figures import draw_curves, panels, save
from reporting.provenance import wall_time_section
from reporting.sections import ablation_section, evaluation_text
from reporting.settings import Args
from reporting.stats import finite, welch_from_stats
from reporting.store import BEYOND_ABLATIONS, BEYOND_ARMS, BEYOND_SEEDS, EXTENDED_AFTER_LOOK
from reporting.verdict import short_outcome, stale_arms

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


# Where CleanRL's table has no row (read at vwxyzjn/cleanrl fe8d8a03 and DLR-RM/rl-baselines3-zoo 22e3ff24): why none
NONE_PUBLISHED = {
    "Humanoid-v5": "neither CleanRL's PPO tables nor RL Zoo's benchmark.md has any -v5 MuJoCo row",
    "Ant-v4": "CleanRL's only Ant-v4 PPO figure, on its RPO page, is at 8M steps; RL Zoo's at 1M is Ant-v3, one agent",
}


def published(env_id: str) -> str:
    """CleanRL's published figure for env_id as mean ± population std, or that there is none for this version."""
    if env_id not in CLEANRL_MUJOCO:
        return "none published for this version"
    mean, std = CLEANRL_MUJOCO[env_id]
    return f"{mean:.2f} ± {std:.2f}"


def last_episodes_mean(r: dict, last: int = CLEANRL_LAST_EPISODES) -> float:
    """Open RL Benchmark's score of a run: the mean of its last `last` episodic returns (all of them if fewer)."""
    returns = [v for _, v in r["returns"]]
    return float(np.mean(returns[-last:])) if returns else float("nan")


def beyond_anchor(s: Scored, env_id: str) -> tuple[np.ndarray, Difference | None]:
    """ppo+ref by CleanRL's table metric, and ours − CleanRL's published mean with Welch's interval (its population std
    made a sample std at n = 3)."""
    ours = finite([last_episodes_mean(s.runs[env_id, "ppo+ref", seed]) for seed in s.seeds(env_id, "ppo+ref")])
    if len(ours) < 2 or env_id not in CLEANRL_MUJOCO:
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
            ("agree" if e.direction else "cannot tell them apart either")
            if e.direction == d.direction
            else "cannot tell them apart"
            if e.direction == 0
            else f"put CAPO {'higher' if e.direction == 1 else 'lower'} beyond noise"
            if d.direction == 0
            else "point the other way, beyond noise"
        )
        text.append(
            f"The deterministic evaluations {agree}: CAPO − PPO {e.diff:+.2f} {interval(e.lo, e.hi)} (n = {e.n_a}, {e.n_b})."
        )
    first = {a: [s.finals[env_id, a, k] for k in s.seeds(env_id, a) if k <= 10] for a in BEYOND_ARMS}
    early = difference(first["capo+ref"], first["ppo+ref"]) if env_id in BEYOND_SEEDS and d.n_a > 10 else None
    look = EXTENDED_AFTER_LOOK.get(env_id)
    if early is not None:
        text.append(
            f"At seeds 1-10 alone CAPO − PPO was {early.diff:+.2f} {interval(early.lo, early.hi)} (n = {early.n_a}, "
            f"{early.n_b}): {held(early, d)}{f' (seeds 11-20 were {look}{in_so_far(env_id, d)})' if look else ''}."
        )
    elif look and d.n_a <= 10:
        text.append(f"Seeds 11-20 are to come ({look}).")
    elif interim(env_id, d):
        text.append(
            f"This is an interim reading: {min(d.n_a, d.n_b)} of the {BEYOND_SEEDS.get(env_id, 10)} planned seeds per arm are in."
        )
    if d.direction != 0 or env_id in BEYOND_ABLATIONS:
        control = s.difference(env_id, "capo+ref", "capo-batch-mean+ref")
        rank = poi(s, "capo+ref", "capo-batch-mean+ref", [env_id], args.bootstrap) if control else None
        meaning = f": {CONTROL_MEANING[control.direction]}" if control and d.direction == 1 else ""
        if control and d.direction == 1 and control.direction == 0:
            meaning += control_against_ppo(s, env_id, "+ref")
        if control and d.direction == 0:
            edge = poi(s, "capo+ref", "ppo+ref", [env_id], args.bootstrap)
            against = {poi_side(edge): "on the same side", 0: "holds 0.5", -poi_side(edge): "lies on the other side"}
            meaning = (
                ": with CAPO told from PPO by neither measure there is no difference for the per-sample omega to carry"
                if poi_side(edge) == 0
                else f": only the rank measure separates CAPO from PPO (P(CAPO > PPO) {'above' if poi_side(edge) == 1 else 'below'} "
                f"0.5 beyond noise, the means within noise); P(CAPO > its batch-mean control) {against[poi_side(rank)]}, so the "
                f"per-sample omega {'is' if poi_side(rank) == poi_side(edge) else 'is not'} shown to make that difference rather "
                "than its batch average"
            )
        text.append(
            f"CAPO − `capo-batch-mean+ref` is {control if control else s.why_not_compared(env_id, 'capo+ref', 'capo-batch-mean+ref')}"
            f"{interim(env_id, control) if control else ''}"
            f"{f', P(CAPO > it) {rank[0]:.2f} {interval(rank[1], rank[2])}' if rank else ''}{meaning}."
        )
    if env_id in BEYOND_ABLATIONS:
        text.append(halves_text(args, s, env_id, d))
    ours, anchor = beyond_anchor(s, env_id)
    if env_id not in CLEANRL_MUJOCO:
        text.append(
            f"No published PPO figure matches {env_id} at 1M steps ({NONE_PUBLISHED.get(env_id, 'none known')}), so ours stands alone."
        )
    elif anchor is not None:
        text.append(
            f"Our PPO by CleanRL's metric is {ours.mean():.2f} against CleanRL's published {CLEANRL_MUJOCO[env_id][0]:.2f}"
            f"{f' (for {CLEANRL_OTHER_VERSION[env_id]}, another version)' if env_id in CLEANRL_OTHER_VERSION else ''}: "
            f"{anchor.diff:+.2f} {interval(anchor.lo, anchor.hi)}, "
            f"{'within noise' if anchor.direction == 0 else 'higher beyond noise' if anchor.direction == 1 else 'lower beyond noise'}."
        )
    return " ".join(text)


HALF_SEEDS = 10  # each half of CAPO, and omega shuffled, run at seeds 1-10 where BEYOND_ABLATIONS asks for them
HALVES = (
    ("capo-adv-only+ref", "the fused advantage alone (clip 0.2)"),
    ("capo-clip-only+ref", "the per-sample clip alone (GAE(0.95))"),
)


def showing(args: Args, s: Scored, env_id: str, d: Difference) -> list[str]:
    """The halves that show on their own what CAPO shows against PPO beyond noise (the difference of means where
    Welch's interval excludes 0, else P(CAPO > PPO) where its interval excludes 0.5); both halves must be run."""
    rank = poi(s, "capo+ref", "ppo+ref", [env_id], args.bootstrap)
    return [
        arm
        for arm, _ in HALVES
        if (d.direction and s.difference(env_id, arm, "ppo+ref").direction == d.direction)
        or (
            not d.direction
            and poi_side(rank)
            and poi_side(poi(s, arm, "ppo+ref", [env_id], args.bootstrap)) == poi_side(rank)
        )
    ]


def halves_text(args: Args, s: Scored, env_id: str, d: Difference) -> str:
    """Which half of CAPO shows, on its own, what CAPO shows against PPO beyond noise (showing), each half against
    PPO by both measures; and omega shuffled across the batch where it is asked for."""
    missing = [a for a, _ in HALVES if s.difference(env_id, a, "ppo+ref") is None]
    if missing:
        why = [f"`{a}` {s.why_not_compared(env_id, a, 'ppo+ref')}" for a in missing]
        return f"Which half: not known yet ({'; '.join(why)})."
    rank = poi(s, "capo+ref", "ppo+ref", [env_id], args.bootstrap)
    effect = "CAPO − PPO" if d.direction else "P(CAPO > PPO)" if poi_side(rank) else None
    parts, shows = [], showing(args, s, env_id, d)
    for arm, what in HALVES:
        h, p = s.difference(env_id, arm, "ppo+ref"), poi(s, arm, "ppo+ref", [env_id], args.bootstrap)
        parts.append(
            f"{what}, `{arm}` − PPO {h.diff:+.2f} {interval(h.lo, h.hi)} (n = {h.n_a}, {h.n_b}), "
            f"P(> PPO) {p[0]:.2f} {interval(p[1], p[2])}"
        )
    apart = "the halves are not compared with each other, and each has its own seeds against PPO's"
    if effect is None:
        alone = [f"`{arm}`" for arm, _ in HALVES if s.difference(env_id, arm, "ppo+ref").direction]
        verdict = (
            "CAPO itself cannot be told from PPO, so there is no difference of CAPO's for either half to carry"
            + (f", though {' and '.join(alone)} differs from PPO beyond noise on its own" if alone else "")
        )
    elif len(shows) == 1:
        verdict = f"only `{shows[0]}` shows what CAPO shows ({effect} beyond noise) on its own ({apart})"
    elif shows:
        verdict = f"each half shows what CAPO shows ({effect} beyond noise) on its own"
    else:
        verdict = f"neither half shows what CAPO shows ({effect} beyond noise) on its own (at fewer seeds, possibly for want of power)"
    text = f"Which half: {'; '.join(parts)}: {verdict}."
    if (least := min(s.difference(env_id, a, "ppo+ref").n_a for a, _ in HALVES)) < HALF_SEEDS:
        text += f" This is an interim reading: {least} of the {HALF_SEEDS} planned seeds per half are in."
    if "capo-shuffled+ref" not in BEYOND_ABLATIONS.get(env_id, ()):
        return text
    shuffled = s.difference(env_id, "capo-shuffled+ref", "capo+ref")
    if shuffled is None:
        return f"{text} `capo-shuffled+ref` (omega permuted across the batch): {s.why_not_compared(env_id, 'capo-shuffled+ref', 'capo+ref')}."
    told = {0: "cannot be told from CAPO", 1: "scores higher than CAPO", -1: "scores lower than CAPO"}
    return (
        f"{text} `capo-shuffled+ref` (omega permuted across the batch) − CAPO is {shuffled.diff:+.2f} "
        f"{interval(shuffled.lo, shuffled.hi)} (n = {shuffled.n_a}, {shuffled.n_b}): it {told[shuffled.direction]}."
    )


def in_so_far(env_id: str, d: Difference) -> str:
    """'; 11 of 20 in so far' while a cell's planned seeds are not all in, else nothing."""
    target = BEYOND_SEEDS.get(env_id, 10)
    return f"; {min(d.n_a, d.n_b)} of {target} in so far" if min(d.n_a, d.n_b) < target else ""


def held(early: Difference, d: Difference) -> str:
    """What more seeds did to a difference first measured at fewer: held, gone, reversed, or newly beyond noise."""
    if early.direction == 0:
        return "within noise, as it is now" if d.direction == 0 else f"within noise; at n = {d.n_a} it is beyond noise"
    if d.direction == early.direction:
        return f"beyond noise; at n = {d.n_a} it holds"
    return f"beyond noise; at n = {d.n_a} it {'does not stand' if d.direction == 0 else 'is reversed beyond noise'}"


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
        "Humanoid-v5 and Ant-v4 ask how far Humanoid-v4's result reaches, to the maintained version of the same task "
        'and to another high-dimensional body; `pip install -e ".[mujoco]"`) '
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
    mujoco = dataclasses.replace(args, envs=args.beyond_envs)
    lines += ablation_section(mujoco, s, "###", "`scripts/beyond_paper.sh`")[1:]  # after a blank line already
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
        verdict = "" if anchor is None else {1: "yes, higher", -1: "yes, lower", 0: "no"}[anchor.direction]
        # np.std: ddof 0, as CleanRL's
        ours_text = f"{ours.mean():.2f} ± {ours.std():.2f} (n={len(ours)})" if len(ours) else "not run"
        other = f" ({CLEANRL_OTHER_VERSION[env_id]}: another version)" if env_id in CLEANRL_OTHER_VERSION else ""
        lines.append(
            f"| {env_id} | {published(env_id)}{other} | {ours_text} | "
            f"{'' if anchor is None else f'{anchor.diff:+.2f}'} | {'' if anchor is None else f'{interval(anchor.lo, anchor.hi)} (n={anchor.n_a}, 3)'} | {verdict} |"
        )
    n = {e: BEYOND_SEEDS.get(e, 10) for e in args.beyond_envs}
    expected = {(e, a): tuple(range(1, n[e] + 1)) for e in args.beyond_envs for a in BEYOND_ARMS}
    expected |= {
        (e, "capo-batch-mean+ref"): tuple(range(1, n[e] + 1))
        for e in args.beyond_envs
        if control_needed(s, e, "+ref") or e in BEYOND_SEEDS
    }
    expected |= {(e, a): tuple(range(1, HALF_SEEDS + 1)) for e in args.beyond_envs for a in BEYOND_ABLATIONS.get(e, ())}
    missing = [
        f"{e} {a} seeds {seed_list(m)}"
        for (e, a), want in expected.items()
        if (m := sorted(set(want) - set(s.seeds(e, a)) - set(stale.get((e, a), {}))))
    ]
    old = [f"{e} {a} seeds {seed_list(seeds)}" for (e, a), seeds in stale.items()]
    more = "".join(
        f"; on {e} seeds 1-{n[e]} of those and of `capo-batch-mean+ref`, 1-10 of {', '.join(f'`{a}`' for a in arms)}"
        for e, arms in BEYOND_ABLATIONS.items()
        if e in args.beyond_envs
    )
    lines += [
        "",
        "### Completeness",
        "",
        f"Expected: seeds 1-10 of {', '.join(BEYOND_ARMS)} on each, and of `capo-batch-mean+ref` where CAPO − PPO "
        f"excludes 0{more}. Missing: {'; '.join(missing) or 'none'}. Stale: {'; '.join(old) or 'none'}.",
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
    rows = [
        "| *beyond the paper: MuJoCo, reference PPO only* | *not in the paper; instead CleanRL's published PPO "
        "(mean ± population std, 3 seeds)* | *our `ppo+ref` by CleanRL's metric* | | |"
    ]
    for env_id in args.beyond_envs:
        d = s.difference(env_id, "capo+ref", "ppo+ref")
        old = " stale" if stale_arms(s, stale, env_id, BEYOND_ARMS) else ""
        other = f" ({CLEANRL_OTHER_VERSION[env_id]})" if env_id in CLEANRL_OTHER_VERSION else ""
        ours, anchor = beyond_anchor(s, env_id)
        ours_text = f"{ours.mean():.2f} ± {ours.std():.2f} (n = {len(ours)})" if len(ours) else "not run"
        if anchor is not None:
            ours_text += {1: ", above it", -1: ", below it", 0: ", within noise of it"}[anchor.direction]
        head = f"| {env_id} | {published(env_id)}{other} | {ours_text} |"
        if d is None:
            rows.append(f"{head} {s.why_not_compared(env_id, 'capo+ref', 'ppo+ref')} | not measured yet |")
            continue
        rows.append(
            f"{head} {d.diff:+.2f} {interval(d.lo, d.hi)} (n = {d.n_a}, {d.n_b}){old}{interim(env_id, d)} | "
            "{} under the reference PPO{}{} |".format(
                *short_outcome(s, env_id, "+ref", d), halves_short(args, s, env_id, d)
            )
        )
    return rows


def halves_short(args: Args, s: Scored, env_id: str, d: Difference) -> str:
    """For the README row of a body whose halves are asked for, where CAPO differs from PPO: which half shows it alone."""
    halves = [s.difference(env_id, a, "ppo+ref") for a, _ in HALVES]
    if env_id not in BEYOND_ABLATIONS or not d.direction or None in halves:
        return ""
    shows, least = showing(args, s, env_id, d), min(h.n_a for h in halves)
    said = (
        "each half shows it alone"
        if len(shows) == len(HALVES)
        else f"of its halves only `{shows[0]}` shows it alone"
        if shows
        else "neither half shows it alone"
    )
    return f"; {said}{f' (interim: {least} of {HALF_SEEDS} planned seeds)' if least < HALF_SEEDS else ''}"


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
    return save(args, fig, "mujoco_returns.png")
