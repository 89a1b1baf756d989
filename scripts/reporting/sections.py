"""The report's sections on the paper's grid, one function each, in the order RESULTS.md prints them: Table 2,
Tables 3-4, the IQM, the CleanRL references, sensitivity, ablations, PPO at CAPO's lambda, completeness, wall time."""

from __future__ import annotations

import os

import numpy as np

from reporting.cells import (
    Scored,
    diff_cells,
    difference,
    fmt,
    fmt_steps,
    interval,
    mean_std,
    normalised_scores,
    poi_text,
    score,
    seed_list,
    sensitivity_envs,
    setting_groups,
)
from reporting.settings import Args
from reporting.stats import (
    comparison_rng,
    finite,
    steps_to_threshold,
    stratified_bootstrap_iqm,
    stratified_bootstrap_pooled_iqm,
)
from reporting.store import (
    FOLLOW_UPS,
    PAPER_STEPS,
    PAPER_TABLE2,
    RL_ZOO_PPO,
    SETTINGS,
    THRESHOLDS,
    check_cells,
    read_result,
    scan_store,
    stale_runs,
)
from sweep.settings import ROOT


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
    rows = []
    for arms in setting_groups(args.algos):
        envs, normalised = normalised_scores(s, args.envs, arms)
        k = min((len(g) for groups in normalised.values() for g in groups), default=0)  # rliable's: k runs each
        for arm in arms if envs else []:
            name = f"IQM of {arm} among {', '.join(arms)} on {', '.join(envs)}"
            point, lo, hi = stratified_bootstrap_iqm(normalised[arm], args.bootstrap, comparison_rng(name))
            first = [g[:k] for g in normalised[arm]]
            pooled = stratified_bootstrap_pooled_iqm(first, args.bootstrap, comparison_rng(f"pooled {name}, {k} runs"))
            rows.append(
                f"| {arm} | {point:.3f} | [{lo:.3f}, {hi:.3f}] | {pooled[0]:.3f} [{pooled[1]:.3f}, {pooled[2]:.3f}] "
                f"({k} seeds each) | {', '.join(arms)} | {', '.join(envs)} |"
            )
    if not rows:
        return []
    return [
        "",
        "## IQM across environments",
        "",
        "Interquartile mean of final-stage returns normalised per environment to [0, 1] by the lowest and highest run "
        "there of the arms it is compared with (one setting's arms, over the environments where all of them have "
        "scores): the IQM of each environment, then their mean, so that every environment weighs the same whatever "
        "its seeds; 95% stratified-bootstrap CI. Beside it rliable's aggregate IQM, the IQM of all environments' runs "
        "pooled, on the first seeds of each environment, as many as every one has (rliable takes a runs × environments "
        "matrix): trimming the pooled runs drops the worst quarter of all runs wherever they fall, so an arm with a few "
        "bad seeds on some environments ranks higher by it than by the mean of the environments' IQMs.",
        "",
        "| algorithm | IQM | 95% CI | rliable's aggregate IQM [95% CI] (seeds) | compared with | environments |",
        "|---|---|---|---|---|---|",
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


def ablation_section(args: Args, s: Scored, level: str, script: str) -> list[str]:
    """A table per environment and setting with ablation runs, a sentence per arm; `level` the heading's (the MuJoCo
    part's ablations sit one level down), `script` the one that queues them."""
    blocks = [(e, c) for c in SETTINGS for e in args.envs if any(s.seeds(e, f"{a}{c}") for a in args.ablations)]
    if not blocks:
        return []
    lines = [
        "",
        f"{level} Ablations",
        "",
        f"CAPO with one part switched off (queued by {script}; each run's record holds its command): "
        "`capo-adv-only` keeps the fused advantage with the fixed clip 0.2, `capo-clip-only` keeps the per-sample clip "
        "with GAE(0.95), `capo-batch-mean` gives every sample the batch-mean omega, `capo-shuffled` permutes omega "
        "across the batch; `+ref` arms do so "
        "under the reference PPO, against `capo+ref`. Difference to CAPO of the same setting with Welch's 95% interval "
        "over seeds; below each table a sentence per arm.",
        "",
    ]
    for env_id, c in blocks:
        capo = f"capo{c}"
        base = s.scores(env_id, capo)
        lines += [
            f"{level}# {env_id}, {SETTINGS[c]}",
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
