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
  the stratified bootstrap (seeds resampled within each environment). Per environment it is rliable's IQM; across
  environments rliable's `aggregate_iqm` trims the pooled runs of all of them instead, which needs the same number of
  runs everywhere (the grid has 6 seeds of a2c on BipedalWalker-v3, 10 elsewhere) and lets the middle 50% come from
  some environments more than others.
- performance profile (rliable's score distribution): for each tau in [0, 1], the share of an arm's runs whose
  normalised final-stage return (as for the IQM) is above tau, averaged over environments, with the stratified
  bootstrap's 95% band. tests/test_rliable.py holds P(a > b), the IQM and the profile, points and intervals, against
  rliable 1.2.0 on the store's own numbers.
- bootstraps: every interval draws --bootstrap resamples from a generator seeded by the comparison's name, so one
  comparison prints one interval wherever it appears.
- a missing score (no episode ended in the final stage) is shown as – and left out of means, with n counting the rest.
- stale: a run whose record differs from what `scripts/benchmark.py` would run now (its `staleness`). A cell with
  current runs averages those only and names its stale seeds; a cell whose every run is stale is reported as it was
  made, its seeds named stale.
"""

import os
import tomllib
from pathlib import Path

import tyro

from reporting.beyond import beyond_figure, beyond_readme_rows, beyond_section
from reporting.cells import count_line, count_section, every_cell, expected_cells, load
from reporting.figures import PROFILE_NOTE, plot, profile_figure
from reporting.humanoid import gain_figure, gain_section, packing_section
from reporting.provenance import completeness_section, machine_line, python_line, wall_time_section
from reporting.sections import (
    ablation_section,
    continuous_reference_section,
    iqm_section,
    lambda_section,
    reference_section,
    sensitivity_section,
    table2_section,
    tables34_section,
)
from reporting.settings import Args
from reporting.verdict import readme_verdict, verdict_section, write_readme_verdict
from sweep.settings import ROOT


def main(args: Args) -> None:
    store, s, stale = load(args, args.envs)
    runs = s.runs
    presets = tomllib.loads(args.presets.read_text()) if args.presets.exists() else {}
    expected = expected_cells(args, s, store)
    figures, figure_notes = plot(args, s)
    _, beyond, beyond_stale = load(args, args.beyond_envs)  # scored apart: never in the paper's tables or IQM
    if (fig := beyond_figure(args, beyond)) is not None:
        figures.append(fig)
    if (fig := gain_figure(args, beyond)) is not None:
        figures.append(fig)
    if (fig := profile_figure(args, s, beyond)) is not None:
        figures.append(fig)
        figure_notes += [""] * bool(figure_notes) + [PROFILE_NOTE]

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
    lines += python_line(runs) + machine_line(runs)
    lines += verdict_section(args, s, stale)
    lines += table2_section(args, s, stale)
    lines += tables34_section(args, s)
    lines += iqm_section(args, s)
    lines += reference_section(args, s)
    lines += continuous_reference_section(args)
    lines += sensitivity_section(args, s)
    lines += ablation_section(
        args, s, "##", "`scripts/ablations.sh` at 3 seeds, `scripts/reproduce_paper.sh` and `scripts/beyond_paper.sh`"
    )
    lines += lambda_section(args, s)
    lines += completeness_section(args, s, expected, stale, presets)
    lines += wall_time_section(args, s, stale)
    lines += beyond_section(args, beyond, beyond_stale)
    lines += packing_section(args, beyond)
    lines += gain_section(args, beyond)
    lines += count_section(every_cell(args, s, beyond), args.beyond_envs)
    lines += [
        "",
        "## Runs",
        "",
        "A run resumed from a checkpoint gives the wall time and SPS of its resumed part, from the step shown.",
        "",
        "| environment | algorithm | seed | steps | wall time (s) | SPS | commit |",
        "|---|---|---|---|---|---|---|",
    ]
    for (env_id, algo, seed), r in sorted({**runs, **beyond.runs}.items()):
        m = r["meta"]
        resumed = (m.get("process") or {}).get("resumed_from_step")
        wall = f"{m['wall_time_s']}" + (f" (from step {resumed})" if resumed is not None else "")
        lines.append(
            f"| {env_id} | {algo} | {seed} | {m['args']['total_timesteps']} | {wall} | {m['sps']:.0f} | {m['git_commit'][:8]} |"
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
        f"wrote {args.out} (the paper's grid: {len(runs)} runs, {missing} missing, {sum(map(len, stale.values()))} stale;"
        f" beyond it: {len(beyond.runs)} runs, {sum(map(len, beyond_stale.values()))} stale) and {len(figures)} figures"
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
