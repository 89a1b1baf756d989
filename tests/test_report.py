"""scripts/report.py: its tables and sections on fixture results, the files it refuses, stale runs, its statistics by
hand (equal-weight IQM, sample-std bands, one seeded bootstrap per comparison, the final stage cut at the recorded
budget), the verdict, the evaluation column, completeness against issue 17's grid, and the figures."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import report  # noqa: E402
from conftest import TINY, run_benchmark  # noqa: E402

from reporting import beyond as report_beyond  # noqa: E402
from reporting import cells as report_cells  # noqa: E402
from reporting import figures as report_figures  # noqa: E402
from reporting import sections as report_sections  # noqa: E402
from reporting import stats as report_stats  # noqa: E402
from reporting import store as report_store  # noqa: E402
from reporting import verdict as report_verdict  # noqa: E402
from sweep import store as sweep_store  # noqa: E402


def write_run(results_dir, env_id, arm, seed, returns, total=1000, evaluation=None, run_args=None, **meta):
    path = results_dir / env_id / arm / f"seed{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "returns": returns,
        "meta": {
            "args": {"total_timesteps": total, **(run_args or {})},
            "wall_time_s": 1.0,
            "sps": 1000,
            "git_commit": "abcdef1234",
            **meta,
        },
    }
    if evaluation is not None:
        result["evaluation"] = evaluation
    path.write_text(json.dumps(result))


def write_scores(results_dir, env_id, arm, scores, first_seed=1, **kw):
    """One run per score, whose only episode ends in the final stage with that return."""
    for seed, v in enumerate(scores, first_seed):
        write_run(results_dir, env_id, arm, seed, [[900, float(v)]], **kw)


def run_report(tmp_path, **kw) -> str:
    base = dict(
        results_dir=tmp_path / "results",
        out=tmp_path / "out" / "R.md",
        figures_dir=tmp_path / "out" / "fig",
        continuous_reference_dir=tmp_path / "cleanrl_continuous",
        envs=("CartPole-v1",),
        algos=("capo", "ppo"),
        bootstrap=200,
    )
    report.main(report.Args(**{**base, **kw}))
    return (tmp_path / "out" / "R.md").read_text()


def section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start:] if end < 0 else text[start:end]


# --- statistics -------------------------------------------------------------------------------------------
def test_final_stage_is_cut_at_the_recorded_budget_not_the_steps_trained(tmp_path):
    # budget 1000 in batches of 300: 900 steps trained. 0.7 x budget = 700: only the episode at 750 (return 20) counts;
    # 0.7 x trained steps = 630 would also count the one at 650 (return 10) and give 15.
    for seed in (1, 2):
        write_run(
            tmp_path / "results",
            "CartPole-v1",
            "capo",
            seed,
            [[650, 10.0], [750, 20.0]],
            run_args={"num_envs": 1, "num_steps": 300},
        )
    text = run_report(tmp_path, algos=("capo",))
    assert "| CartPole-v1 | capo | 20.00, 20.00 | 20.00 ± 0.00 (n=2) |" in text
    # the definition, written down
    assert "0.7 x the run's budget, the total_timesteps it\n  records in meta.args" in text


def test_iqm_weighs_every_environment_the_same():
    # 8 seeds at 0 in one environment, 4 at 1 in another: per environment 0 and 1, mean 0.5. Pooling the 12 scores
    # (the old way) gives the middle six of [0 x 8, 1 x 4] = 1/6.
    point, lo, hi = report_stats.stratified_bootstrap_iqm([np.zeros(8), np.ones(4)], 500, np.random.default_rng(0))
    assert (point, lo, hi) == (0.5, 0.5, 0.5)
    assert report_stats.iqm(np.array([1, 2, 3, 4, 5, 6, 7, 100])) == 4.5


def test_iqm_table_on_environments_with_different_seed_counts(tmp_path):
    # CartPole: capo 10 and ppo 0 at 8 seeds -> normalised 1 and 0; Acrobot: capo 0 and ppo 1 at 4 seeds -> 0 and 1.
    # Per environment then averaged: 0.5 each. Pooled: capo [1 x 8, 0 x 4] -> 5/6, ppo [0 x 8, 1 x 4] -> 1/6; rliable's
    # pooled IQM takes the first 4 seeds of each (a runs x environments matrix): [1 x 4, 0 x 4] -> 0.5 each.
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [10] * 8)
    write_scores(res, "CartPole-v1", "ppo", [0] * 8)
    write_scores(res, "Acrobot-v1", "capo", [0] * 4)
    write_scores(res, "Acrobot-v1", "ppo", [1] * 4)
    text = run_report(tmp_path, envs=("CartPole-v1", "Acrobot-v1"))
    pooled = "0.500 [0.500, 0.500] (4 seeds each)"
    assert f"| capo | 0.500 | [0.500, 0.500] | {pooled} | capo, ppo | CartPole-v1, Acrobot-v1 |" in text
    assert f"| ppo | 0.500 | [0.500, 0.500] | {pooled} | capo, ppo | CartPole-v1, Acrobot-v1 |" in text


def test_seed_mean_curve_band_is_the_sample_std():
    mean, std = report_stats.seed_mean_curve([np.array([1.0, 2.0]), np.array([3.0, 6.0])])
    assert mean.tolist() == [2.0, 4.0]
    assert std == pytest.approx([math.sqrt(2), math.sqrt(8)])  # ddof 1; the population std would be [1, 2]
    assert np.isnan(report_stats.seed_mean_curve([np.array([1.0, 2.0])])[1]).all()  # one seed: no band


def test_welch_from_the_papers_mean_and_std():
    # the paper's CartPole-v1: 394.58 ± 4.90 and 371.73 ± 13.79 at 6 seeds; se^2 = (4.90^2 + 13.79^2) / 6 = 35.6957,
    # df = 6.2428, t(0.975, 6.2428) = 2.42356: 22.85 ± 14.480
    lo, hi = report_stats.welch_from_stats(394.58, 4.90, 6, 371.73, 13.79, 6)
    assert (lo, hi) == pytest.approx((8.3674, 37.3326), abs=1e-3)
    assert report_stats.welch_from_stats(2.0, 1.0, 3, 0.0, 0.0, 3) == report_stats.welch_ci(
        np.array([1.0, 2, 3]), np.zeros(3)
    )


def test_every_bootstrap_draws_the_resamples_the_flag_asks(tmp_path, monkeypatch):
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 22, 24])
    write_scores(res, "CartPole-v1", "ppo", [21, 12, 14])
    write_scores(res, "CartPole-v1", "capo+ref", [20, 22, 25])
    write_scores(res, "CartPole-v1", "ppo+ref", [19, 22, 24])
    asked = []
    for module, name in ((report_cells, "aggregate_poi"), (report_sections, "stratified_bootstrap_iqm")):  # where used
        real = getattr(module, name)
        monkeypatch.setattr(module, name, lambda x, n, rng, real=real: asked.append(n) or real(x, n, rng))
    run_report(tmp_path, bootstrap=3000)
    assert len(asked) > 4 and set(asked) == {3000}  # no hidden cap at 2,000


def test_one_comparison_prints_one_interval_in_every_table(tmp_path):
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 22, 24, 11])
    write_scores(res, "CartPole-v1", "ppo", [21, 12, 14, 23])
    write_scores(res, "CartPole-v1", "capo+ref", [20, 22, 25])
    write_scores(res, "CartPole-v1", "ppo+ref", [19, 22, 24])
    text = run_report(tmp_path)
    verdict = section(text, "## Verdict")
    sensitivity = section(text, "## Sensitivity")
    for setting, cell in (("paper's settings", "defaults"), ("reference PPO", "ref")):
        row = next(line for line in verdict.splitlines() if line.startswith(f"| CartPole-v1 | {setting} |"))
        poi = row.split(" | ")[6]
        assert poi.count("[") == 1 and not poi.endswith("[1.00, 1.00]")  # a real interval, not a degenerate one
        assert next(line for line in sensitivity.splitlines() if line.startswith(f"| CartPole-v1 | {cell} |")).endswith(
            f"| {poi} |"
        )
    # the generator is the comparison's own: the same name draws the same, another name other resamples
    a, b = (
        report_stats.comparison_rng("P(capo > ppo) on CartPole-v1"),
        report_stats.comparison_rng("P(capo > ppo) on CartPole-v1"),
    )
    assert a.integers(0, 10**9, 5).tolist() == b.integers(0, 10**9, 5).tolist()
    assert report_stats.comparison_rng("P(capo > ppo) on Acrobot-v1").integers(0, 10**9) != report_stats.comparison_rng(
        "x"
    ).integers(0, 10**9)


def test_without_seeds_every_seed_in_the_store_is_reported(tmp_path):
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [10, 20])
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [60], first_seed=7)
    text = run_report(tmp_path, algos=("capo",))
    assert (
        "| CartPole-v1 | capo | 10.00, 20.00, 60.00 | 30.00 ± 26.46 (n=3) | 394.58 ± 4.90 | — | 1-2, 7 (stale: 1-2, 7) |"
        in text
    )
    text = run_report(tmp_path, algos=("capo",), seeds=(1, 2))
    assert "| CartPole-v1 | capo | 10.00, 20.00 | 15.00 ± 7.07 (n=2) |" in text


# --- the verdict ------------------------------------------------------------------------------------------
def test_verdict_table_and_paragraph_by_hand(tmp_path, monkeypatch):

    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 22, 24])
    write_scores(res, "CartPole-v1", "ppo", [10, 12, 14])
    write_scores(res, "CartPole-v1", "capo-batch-mean", [18, 20, 22])
    # current runs; a stale one is marked in its row
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    text = run_report(tmp_path, envs=("CartPole-v1", "LunarLander-v3"))
    verdict = section(text, "## Verdict")
    # CAPO - PPO = 10, se^2 = 4/3 + 4/3, df = 4, t = 2.776445: [5.47, 14.53]; CAPO - batch-mean = 2 [-2.53, 6.53];
    # the paper's 22.85 [8.37, 37.33] (test_welch_from_the_papers_mean_and_std)
    assert (
        "| CartPole-v1 | paper's settings | 22.85 [8.37, 37.33] | 10.00 | [5.47, 14.53] | 3, 3 | 1.00 [1.00, 1.00] | "
        "+2.00 [-2.53, 6.53] (n=3, 3) |"
    ) in verdict
    assert "| CartPole-v1 | reference PPO | 22.85 [8.37, 37.33] | not run | | 0, 0 | | |" in verdict
    assert (
        "| LunarLander-v3 | paper's settings | -46.25 [" in verdict and "| LunarLander-v3 | reference PPO |" in verdict
    )
    assert (
        "At the paper's settings we measure +10.00 [5.47, 14.53] (n = 3, 3): CAPO is higher beyond noise, as in the "
        "paper; under the reference PPO it is not run."
    ) in verdict
    assert (
        "CAPO − `capo-batch-mean` is +2.00 [-2.53, 6.53] (n = 3, 3): the batch-mean control cannot be told from CAPO"
        in verdict
    )
    assert "**LunarLander-v3.** The paper reports CAPO 83.79 against PPO 130.04, CAPO − PPO -46.25 [" in verdict
    assert "Of this 1 comparison, 1 excludes 0 (1 with CAPO higher, 0 lower)." in verdict  # the one cell measured
    (res / "CartPole-v1" / "capo-batch-mean").rename(tmp_path / "elsewhere")
    verdict = section(run_report(tmp_path), "## Verdict")
    assert "| 1.00 [1.00, 1.00] | not run |" in verdict
    assert "`capo-batch-mean` is not run, so the coherence signal is not yet told from its batch average." in verdict


def test_tables_3_4_and_figure_4_cover_all_six_environments(tmp_path):
    for seed, v in ((1, 390.0), (2, 400.0)):
        write_run(tmp_path / "results", "CartPole-v1", "capo", seed, [[100, 0.0], [800, v], [1000, v]])
    text = run_report(tmp_path, envs=report_store.PAPER_ENVS, grid_points=10, window_fraction=0.1)
    tables = section(text, "## Tables 3–4")
    assert "| CartPole-v1 | 380 | 1k | not run | 63k | 72k |" in tables
    assert "| BipedalWalker-v3 | 200 | not run | not run | 714k | 1524k |" in tables
    assert len([line for line in tables.splitlines() if line.startswith("| ") and "threshold" not in line]) == 6
    assert "| BipedalWalker-v3 | capo | not run | – | 289.55 ± 12.71 | — |  |" in text  # Table 2 keeps the row
    figures = section(text, "## Figures")
    assert (
        "Figure 4 has no panel for Acrobot-v1, LunarLander-v3, MountainCarContinuous-v0, LunarLanderContinuous-v3, "
        "BipedalWalker-v3: no runs of capo, ppo there."
    ) in figures
    assert "![figure4_returns](fig/figure4_returns.png)" in figures  # linked relative to the report, wherever --out is


# --- the evaluation column --------------------------------------------------------------------------------
def evaluation(mean, episodes=10):
    return {
        "episodes": episodes,
        "mean": mean,
        "std": 1.0,
        "returns": [mean] * episodes,
        "deterministic": True,
        "env_seed": 7,
    }


def test_table_2_shows_the_stored_evaluation_beside_the_final_stage_return(tmp_path):
    res = tmp_path / "results"
    write_run(res, "CartPole-v1", "capo", 1, [[900, 100.0]], evaluation=evaluation(200.0))
    write_run(res, "CartPole-v1", "capo", 2, [[900, 110.0]], evaluation=evaluation(210.0))
    write_run(res, "CartPole-v1", "capo", 3, [[900, 120.0]])  # made before evaluations were recorded
    write_scores(res, "CartPole-v1", "ppo", [50, 60])
    text = run_report(tmp_path)
    # evaluation: mean(200, 210) = 205, sample std 7.07, over the 2 seeds that have one
    assert (
        "| CartPole-v1 | capo | 100.00, 110.00, 120.00 | 110.00 ± 10.00 (n=3) | 394.58 ± 4.90 | 205.00 ± 7.07 (n=2 × 10 episodes) |"
        in text
    )
    assert "| CartPole-v1 | ppo | 50.00, 60.00 | 55.00 ± 7.07 (n=2) | 371.73 ± 13.79 | — |" in text
    text = run_report(tmp_path, envs=("CartPole-v1", "BipedalWalker-v3"))
    assert "BipedalWalker-v3 213.3 ± 129.5 at 5M steps" in text  # RL Zoo's PPO, cited beside it


def test_a_malformed_evaluation_is_refused_with_one_sentence(tmp_path):
    bad = {**evaluation(200.0), "deterministic": False}
    write_run(tmp_path / "results", "CartPole-v1", "capo", 1, [[900, 100.0]], evaluation=bad)
    with pytest.raises(SystemExit, match=r"seed1.json has an evaluation that is not a deterministic one of"):
        run_report(tmp_path)


def test_continuous_reference_check_is_reported_from_its_own_store(tmp_path):
    # its own store, its own budget (2000 steps; the grid's store has 1000): cut at 0.7 x 2000 = 1400, so the episode
    # at 1300 (return 0) is out and the one at 1500 counts. CleanRL 10, 12 (mean 11); ours 14, 16 (mean 15): +4,
    # Welch 95% 4 -+ 4.303 (t at 2 df) x sqrt(2/2 + 2/2) = [-2.08, 10.08].
    ref = tmp_path / "cleanrl_continuous"
    for seed, v in ((1, 10.0), (2, 12.0)):
        write_run(
            ref,
            "BipedalWalker-v3",
            "cleanrl-ppo-continuous",
            seed,
            [[1300, 0.0], [1500, v]],
            total=2000,
            external={"source": "CleanRL ppo_continuous_action.py"},
        )
    for seed, v in ((1, 14.0), (2, 16.0)):
        write_run(ref, "BipedalWalker-v3", "ppo+ref", seed, [[1300, 0.0], [1500, v]], total=2000)
    write_scores(tmp_path / "results", "BipedalWalker-v3", "capo", [1, 2])
    text = run_report(tmp_path, envs=("BipedalWalker-v3",))
    part = section(text, "## Reference PPO for continuous actions")
    assert "Both at 2,000 steps" in part
    assert "| BipedalWalker-v3 | cleanrl-ppo-continuous | 10.00, 12.00 | 11.00 ± 1.41 (n=2) |  |  |  |" in part
    assert (
        "| BipedalWalker-v3 | ppo+ref | 14.00, 16.00 | 15.00 ± 1.41 (n=2) | 4.00 | [-2.08, 10.08] (n=2, 2) | no |"
        in part
    )
    assert "| BipedalWalker-v3 | ppo |" not in part  # the check's store holds the reference and ppo+ref only


def test_chance_line_counts_the_cells_that_exclude_0_against_binomial_chance():
    up, down, none = (
        report_cells.Difference(5, 1, 9, 10, 10),
        report_cells.Difference(-5, -9, -1, 10, 10),
        report_cells.Difference(0, -1, 1, 10, 10),
    )
    # 3 cells, 2 exclude 0: P(X >= 2) for X ~ Binomial(3, 0.05) = 3 x 0.05^2 x 0.95 + 0.05^3 = 0.00725
    # each side alone: P(X >= 1) for X ~ Binomial(3, 0.025) = 1 - 0.975^3 = 0.0731
    assert report_cells.chance_line([up, down, none]) == (
        "Of these 3 comparisons, 2 exclude 0 (1 with CAPO higher, 1 lower). Each is a 5% test, so were CAPO and PPO alike "
        "everywhere about 0.15 would exclude 0 by chance, and 2 or more would with probability 0.007. Each side alone is "
        "a 2.5% test: about 0.08 would lie above by chance and as many below, 1 or more above with probability 0.07 and "
        "1 or more below with probability 0.07."
    )
    # 12 cells, 2 exclude 0: 1 - 0.95^12 - 12 x 0.05 x 0.95^11 = 0.118; each side 1 - 0.975^12 = 0.262
    assert report_cells.chance_line([up, down] + [none] * 10).endswith(
        "about 0.60 would exclude 0 by chance, and 2 or more would with probability 0.12. Each side alone is a 2.5% "
        "test: about 0.30 would lie above by chance and as many below, 1 or more above with probability 0.26 and 1 or "
        "more below with probability 0.26."
    )
    # 20 cells, 1 excludes 0: P(X >= 1) = 1 - 0.95^20 = 0.64 (P(X = 1) alone would be 0.38); above alone 1 - 0.975^20 = 0.40
    assert report_cells.chance_line([up] + [none] * 19).endswith(
        "about 1.00 would exclude 0 by chance, and 1 or more would with probability 0.64. Each side alone is a 2.5% "
        "test: about 0.50 would lie above by chance and as many below, 1 or more above with probability 0.40."
    )
    # 18 cells, 2 above: 1 - 0.975^18 - 18 x 0.025 x 0.975^17 = 0.0741
    assert report_cells.chance_line([up, up] + [none] * 16).endswith("2 or more above with probability 0.07.")
    # below 0.01 the figure keeps a third decimal, and below 0.001 it says so, not "0.00": 8 cells, 3 above:
    # 1 - 0.975^8 - 8 x 0.025 x 0.975^7 - 28 x 0.025^2 x 0.975^6 = 0.00080; 20 cells, 5 exclude 0 at 5%: 0.0026
    assert report_cells.chance_line([up] * 3 + [none] * 5).endswith("3 or more above with probability below 0.001.")
    assert "and 5 or more would with probability 0.003. " in report_cells.chance_line(
        [up] * 3 + [down] * 2 + [none] * 15
    )
    assert report_cells.chance_line([none] * 4).endswith(
        "0 exclude 0 (0 with CAPO higher, 0 lower). Each is a 5% test, so were CAPO and PPO alike everywhere about "
        "0.20 would exclude 0 by chance. Each side alone is a 2.5% test: about 0.10 would lie above by chance and as "
        "many below."
    )


def test_the_count_reads_each_cell_by_its_difference_and_by_p_capo_above_ppo(monkeypatch):
    """A cell above by its means but holding 0.5 by P(CAPO > PPO) lands in different rows of the two readings; a
    cell extended after a look says so once it holds more than 10 seeds, not before."""
    D = report_cells.Difference
    monkeypatch.setattr(report_cells, "EXTENDED_AFTER_LOOK", {"B-v0": "added after the hit, decided then"})
    cells = [
        ("A-v0", "reference PPO", D(5, 1, 9, 10, 10), (0.7, 0.45, 0.9)),  # above by means, holds 0.5 by rank
        ("B-v0", "reference PPO", D(1, -1, 3, 20, 20), (0.8, 0.6, 0.95)),  # within noise, above by rank, extended
        ("C-v0", "paper's settings", D(-5, -9, -1, 10, 10), (0.2, 0.05, 0.4)),  # below by both
        ("B-v0", "paper's settings", D(0, -1, 1, 20, 20), None),  # no P: counted by its means only
    ]
    lines = report_cells.count_section(cells)
    b = "B-v0 (reference PPO; seeds 11-20 added after the hit, decided then)"
    assert "| above PPO beyond noise | 1 | A-v0 (reference PPO) | 1 | " + b + " |" in lines
    assert "| within noise | 2 |  | 1 |  |" in lines
    assert "| below PPO beyond noise | 1 | C-v0 (paper's settings) | 1 | C-v0 (paper's settings) |" in lines
    assert f"Seeds were extended after a look at n = 10 in {b}:" in lines[-1]
    short = report_cells.count_section([(*cells[1][:2], D(1, -1, 3, 10, 10), cells[1][3])])
    assert "Seeds were extended" not in short[-1] and "B-v0 (reference PPO) |" in "\n".join(short)
    # a MuJoCo cell short of its 10 planned seeds is named as interim, in its row and in the reading; a paper cell
    # at the same n (not in beyond_envs) is not
    early = [("M-v4", "reference PPO", D(5, 1, 9, 5, 5), None), ("P-v0", "reference PPO", D(5, 1, 9, 5, 5), None)]
    lines = report_cells.count_section(early, beyond_envs=("M-v4",))
    m = "M-v4 (reference PPO; interim: 5 of 10 planned seeds)"
    assert f"| above PPO beyond noise | 2 | {m}, P-v0 (reference PPO) |" in "\n".join(lines)
    assert lines[-1].endswith(
        f" Counted before all their planned seeds are in: {m}; such a cell may move when the rest are in."
    )


def test_readme_gets_the_short_verdict_between_its_markers(tmp_path, monkeypatch):

    # CAPO 20, 22 against PPO 10, 12: +10, Welch [3.92, 16.08] (4.303 x sqrt(2)); its batch-mean control 19, 21 is
    # +2 [-4.08, 8.08] below CAPO: not told apart, and +9 [2.92, 15.08] above PPO. Under the reference PPO only CAPO
    # has runs. The paper's 394.58 +- 4.90 against 371.73 +- 13.79 at 6 seeds: +22.85, se 5.97 at 6.2 df, [8.37, 37.33].
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 22])
    write_scores(res, "CartPole-v1", "ppo", [10, 12])
    write_scores(res, "CartPole-v1", "capo-batch-mean", [19, 21])
    write_scores(res, "CartPole-v1", "capo+ref", [1, 2])
    for arm in ("capo", "ppo", "capo+ref", "ppo+ref"):  # Acrobot: 0 -+ 4.303 x sqrt(2/2 + 2/2) in both settings
        write_scores(res, "Acrobot-v1", arm, [1, 3])
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n{report_verdict.README_START}\nold table\n{report_verdict.README_END}\nafter\n")
    run_report(tmp_path, readme=readme, envs=("CartPole-v1", "Acrobot-v1"))
    assert readme.read_text() == (
        f"# title\n{report_verdict.README_START}\n"
        "| environment | paper: CAPO − PPO | ours, paper's settings | ours, reference PPO | in short |\n|---|---|---|---|---|\n"
        "| CartPole-v1 | +22.85 [8.37, 37.33] | +10.00 [3.92, 16.08] (n = 2, 2) | not run | "
        "CAPO higher at the paper's settings, not told from its batch-mean control, which is above PPO too |\n"
        "| Acrobot-v1 | +13.26 [9.52, 17.00] | +0.00 [-6.08, 6.08] (n = 2, 2) | +0.00 [-6.08, 6.08] (n = 2, 2) | "
        "no difference in either setting |\n\n"
        "Over every CAPO − PPO cell held (3: the paper's grid in both settings and MuJoCo): CAPO above PPO beyond noise in 1, "
        "within noise in 2, below in 0; chance alone would put about 0.08 on each side, 1 or more above with "
        'probability 0.07 (RESULTS.md, "Every CAPO − PPO cell, counted").\n'
        f"{report_verdict.README_END}\nafter\n"
    )
    project_readme = (ROOT / "README.md").read_bytes()
    # a report written elsewhere leaves the project's README alone
    run_report(tmp_path, envs=("CartPole-v1", "Acrobot-v1"))
    assert (ROOT / "README.md").read_bytes() == project_readme
    readme.write_text("# no markers\n")
    with pytest.raises(SystemExit, match=r"has no block between"):
        run_report(tmp_path, readme=readme)


def test_wall_time_counts_each_process_once_and_stale_ones_apart(tmp_path, monkeypatch):

    # seeds 1 and 2 shared one process of an hour; seed 3 ran alone for half an hour, resumed after a stopped attempt
    # of a quarter of an hour: 2 processes, 1.75 h;
    # ppo's seed 1 (a process of 2 h) is stale: counted apart
    monkeypatch.setattr(
        sweep_store, "staleness", lambda run, path: "made by another version" if run.algo == "ppo" else None
    )
    res = tmp_path / "results"
    for seed in (1, 2):
        write_run(
            res,
            "CartPole-v1",
            "capo",
            seed,
            [[900, 1.0]],
            process={"seeds": [1, 2], "wall_time_s": 3600.0, "resumed_from_step": None},
        )
    write_run(
        res,
        "CartPole-v1",
        "capo",
        3,
        [[900, 1.0]],
        process={"seeds": [3], "wall_time_s": 1800.0, "resumed_from_step": 500, "earlier_attempts_s": [900.0]},
    )
    write_run(
        res,
        "CartPole-v1",
        "ppo",
        1,
        [[900, 1.0]],
        process={"seeds": [1], "wall_time_s": 7200.0, "resumed_from_step": None},
    )
    # not ours: not counted
    write_run(res, "CartPole-v1", "cleanrl-ppo", 1, [[900, 1.0]], external={"source": "CleanRL ppo.py"})
    text = run_report(tmp_path)
    assert "| CartPole-v1 | 2 | 3 | 1.75 | 1 | 1, 2.00 |" in section(text, "## Wall time")
    # the runs' table says which run's wall time counts from a resume, and from which step
    runs = section(text, "## Runs")
    assert "| CartPole-v1 | capo | 3 | 1000 | 1.0 (from step 500) | 1000 | abcdef12 |" in runs
    assert "| CartPole-v1 | capo | 1 | 1000 | 1.0 | 1000 | abcdef12 |" in runs


# --- completeness against the grid ------------------------------------------------------------------------
def test_completeness_against_issue_17s_grid(tmp_path, monkeypatch):

    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 21, 22])
    write_scores(res, "CartPole-v1", "ppo", [10, 11, 12])
    write_scores(res, "CartPole-v1", "capo-shuffled", [15, 16])
    write_scores(res, "Acrobot-v1", "capo-shuffled", [15, 16])
    write_scores(res, "Acrobot-v1", "ppo+term", [15, 16])
    write_scores(res, "CartPole-v1", "cleanrl-ppo", [30, 31], external={"source": "CleanRL ppo.py"})
    # the report asks the runner's own staleness check (whatever it compares) which runs are stale
    monkeypatch.setattr(
        sweep_store, "staleness", lambda run, path: "made by another version" if run.seed == 2 else None
    )
    text = run_report(tmp_path, envs=("CartPole-v1", "Acrobot-v1", "BipedalWalker-v3"), algos=report.Args.algos)
    grid = section(text, "## Completeness against the grid")
    # a cell with current runs averages those only: seed 2 is stale, named, not averaged
    # CartPole's extra arms
    # CAPO - PPO excludes 0: its control
    for row in [
        "| CartPole-v1 | capo | 1-10 | 1, 3 | 2 | 4-10 | 1000 (presets: 500000) |",
        "| CartPole-v1 | ppo | 1-10 | 1, 3 | 2 | 4-10 | 1000 (presets: 500000) |",
        "| CartPole-v1 | capo-shuffled | 1-10 | 1 | 2 | 3-10 | 1000 (presets: 500000) |",
        "| CartPole-v1 | capo-batch-mean | 1-10 | none | none | 1-10 |  |",
        "| CartPole-v1 | cleanrl-ppo | imported | 1-2 | none | none | 1000 (presets: 500000) |",
        "| Acrobot-v1 | capo-shuffled | 1-10 | 1 | 2 | 3-10 | 1000 (presets: 500000) |",  # issue 26: FOLLOW_UPS
        "| Acrobot-v1 | capo-adv-only | 1-10 | none | none | 1-10 |  |",
        "| Acrobot-v1 | ppo+lam85+ref | 1-10 | none | none | 1-10 |  |",
        "| Acrobot-v1 | ppo+term | outside the grid | 1 | 2 | none | 1000 (presets: 500000) |",
        "| Acrobot-v1 | capo | 1-10 | none | none | 1-10 |  |",
        "| BipedalWalker-v3 | capo | 1-10 | none | none | 1-10 |  |",
        "| BipedalWalker-v3 | ppo+ref | 1-6 | none | none | 1-6 |  |",
    ]:
        assert row in grid, grid
    # follow-ups of envs reported only
    assert "| BipedalWalker-v3 | ppo+lam85" not in grid and "| LunarLander-v3 |" not in grid
    assert "| CartPole-v1 | capo-batch-mean | 1-10 |" in section(text, "### Missing runs")
    assert "| CartPole-v1 | capo | 2 | made by another version |" in section(text, "### Stale runs")
    assert "| CartPole-v1 | capo | 20.00, 22.00 | 21.00 ± 1.41 (n=2) | 394.58 ± 4.90 | — | 1, 3 (stale: 2) |" in text
    # with --seeds, those seeds of every arm are expected instead
    grid = section(run_report(tmp_path, envs=("CartPole-v1",), seeds=(1, 2, 3, 4)), "## Completeness against the grid")
    assert "| CartPole-v1 | capo | 1-4 | 1, 3 | 2 | 4 |" in grid and "| CartPole-v1 | capo-batch-mean |" not in grid


def test_runs_of_another_script_version_are_named_stale_not_refused(tmp_path):
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 22], script="capo_discrete.py", script_sha256="old")
    write_scores(res, "CartPole-v1", "capo", [24], first_seed=3, script="capo_discrete.py", script_sha256="new")
    text = run_report(tmp_path, algos=("capo",))
    assert "| CartPole-v1 | capo | 20.00, 22.00, 24.00 | 22.00 ± 2.00 (n=3) |" in text
    write_scores(res, "CartPole-v1", "capo", [24], first_seed=3, total=2000)  # other settings, all stale: not averaged
    text = run_report(tmp_path, algos=("capo",))
    assert "(n=3)" not in text and "(n=2)" not in text
    assert "| CartPole-v1 | capo | 1-10 | none | 1-3 | 4-10 |" in section(text, "## Completeness against the grid")


# --- figures ----------------------------------------------------------------------------------------------
def test_step_axis_labels():
    assert [
        report_figures.step_label(x) for x in (0, 500, 1000, 100_000, 250_000, 1_000_000, 1_500_000, 300000.00000000006)
    ] == ["0", "500", "1k", "100k", "250k", "1M", "1.5M", "300k"]


def test_figures_one_colour_per_algorithm_n_in_every_legend_no_empty_panel(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = tmp_path / "results"
    for arm, values in {
        "capo": [10, 20],
        "ppo": [5, 5],
        "capo+ref": [10, 12],
        "ppo+ref": [8, 9],
        "capo-batch-mean+ref": [7, 7],
    }.items():
        for seed, v in enumerate(values, 1):
            write_run(res, "CartPole-v1", arm, seed, [[50 * k, float(v)] for k in range(1, 21)])
    write_scores(res, "Acrobot-v1", "ppo", [1, 2])
    args = report.Args(
        results_dir=res,
        envs=("CartPole-v1", "Acrobot-v1", "LunarLander-v3"),
        algos=("capo", "ppo", "capo+ref", "ppo+ref"),
        grid_points=20,
        window_fraction=0.05,
    )
    runs = {
        (e, a, seed): report_store.read_result(res / e / a / f"seed{seed}.json")
        for (e, a), seeds in report_store.scan_store(res, args.envs).items()
        for seed in seeds
    }
    s = report_cells.score(args, runs)
    fig4, skipped = report_figures.figure4(args, s, plt)
    sens = report_figures.sensitivity_figure(args, s, plt)
    assert skipped == ["LunarLander-v3"] and len(fig4.axes) == 2  # a panel per environment with runs, none empty
    assert len(sens.axes) == 2  # CartPole defaults and ref; Acrobot has no CAPO: no row, no empty panel
    for fig in (fig4, sens):
        for ax in fig.axes:
            assert ax.lines and all("(n=" in t.get_text() for t in ax.get_legend().get_texts())
            assert ax.xaxis.get_major_formatter()(1_000, 0) == "1k"
    colours = {}
    for fig in (fig4, sens):
        for ax in fig.axes:
            for line in ax.lines:
                arm = line.get_label().split(" (n=")[0]
                colours.setdefault(arm.split("+")[0], set()).add(matplotlib.colors.to_hex(line.get_color()))
    assert colours == {
        a: {matplotlib.colors.to_hex(report_figures.COLOURS[a])} for a in ("capo", "ppo", "capo-batch-mean")
    }
    # the band: capo's two seeds at 10 and 20 -> mean 15 ± 7.071 (sample std), not ± 5
    band = fig4.axes[0].collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() == pytest.approx(15 + math.sqrt(50)) and band.min() == pytest.approx(15 - math.sqrt(50))
    plt.close("all")


def test_the_report_says_in_one_line_when_runs_were_made_under_more_than_one_python(tmp_path):
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [1, 2], python="3.11.7")
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1, 2], python="3.11.7")
    assert "made under Python 3.11.7 (4 runs)." in run_report(tmp_path)
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1], first_seed=2, python="3.13.0")
    text = run_report(tmp_path)
    assert "Runs were made under more than one Python: 3.11.7 (3 runs), 3.13.0 (1 runs)." in text
    assert "made under Python 3.11.7 (" not in text


def test_the_report_names_the_cpus_that_trained_the_runs_and_counts_those_that_record_none(tmp_path):
    epyc = {"cpu": "AMD EPYC", "cpu_count": 2, "torch_cpu_capability": "AVX512"}
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [1, 2], machine=epyc)
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1, 2], machine=epyc)
    assert "Every run that records its CPU was trained on AMD EPYC, AVX512 (4 runs)." in run_report(tmp_path)
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1], first_seed=3)  # recorded before the CPU was
    write_scores(
        tmp_path / "results", "CartPole-v1", "ppo", [1], first_seed=2, machine={**epyc, "torch_cpu_capability": "AVX2"}
    )
    text = run_report(tmp_path)
    assert (
        "Runs were trained on more than one kind of CPU: AMD EPYC, AVX2 (1 runs), AMD EPYC, AVX512 (3 runs); 1 runs, "
        "made before the CPU was recorded, name none. Their kernels"
    ) in text
    assert "Every run that records its CPU" not in text


def test_mujoco_part_by_hand_apart_from_the_papers_tables(tmp_path):
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [1, 2])
    write_scores(res, "CartPole-v1", "ppo", [1, 2])
    # Hopper-v4: 150 episodes per run, returns 0..149 shifted per seed; the final stage (after 700 of 1000 steps) holds
    # the episodes at steps 701..749. CleanRL's metric: the mean of the last 100 episodes = mean(50..149) + shift = 99.5 + shift.
    for arm, shift in (("ppo+ref", 0.0), ("capo+ref", 1000.0)):
        for seed, extra in ((1, 0.0), (2, 10.0), (3, 20.0)):
            returns = [[600 + i, float(i) + shift + extra] for i in range(150)]
            write_run(
                res,
                "Hopper-v4",
                arm,
                seed,
                returns,
                evaluation=dict(
                    episodes=1, mean=shift + extra, std=0.0, returns=[shift + extra], env_seed=1, deterministic=True
                ),
            )
    (tmp_path / "README.md").write_text(f"{report_verdict.README_START}\n{report_verdict.README_END}\n")
    text = run_report(tmp_path, readme=tmp_path / "README.md")
    part = section(text, "## Beyond the paper: MuJoCo locomotion")
    # final stage: episodes 101..149 (steps 701..749): mean 125 + shift + extra
    assert (
        "| Hopper-v4 | ppo+ref | 125.00, 135.00, 145.00 | 135.00 ± 10.00 (n=3) | 10.00 ± 10.00 (n=3 × 1 episodes) |"
        in part
    )
    assert "| Hopper-v4 | +1000.00 | [" in part  # CAPO − PPO, beyond noise: the batch-mean control is then expected
    # Walker2d-v4, HalfCheetah-v4 not run
    assert "Of this 1 comparison, 1 excludes 0 (1 with CAPO higher, 0 lower)." in part
    assert "Hopper-v4 capo-batch-mean+ref seeds 1-10" in part and "Walker2d-v4 ppo+ref seeds 1-10" in part
    mean, std = report_beyond.CLEANRL_MUJOCO["Hopper-v4"]
    ours = np.array([99.5, 109.5, 119.5])
    lo, hi = report_stats.welch_from_stats(ours.mean(), ours.std(ddof=1), 3, mean, std * math.sqrt(1.5), 3)
    assert (
        f"| Hopper-v4 | 2382.86 ± 271.74 | 109.50 ± {ours.std():.2f} (n=3) | {109.5 - mean:+.2f} | [{lo:.2f}, {hi:.2f}] (n=3, 3) | yes, lower |"
        in part
    )
    assert "| Walker2d-v4 | 2287.95 ± 571.78 | not run |" in part and "**Walker2d-v4.** Not run yet." in part
    # never in the paper's tables: Table 2 and the IQM list CartPole-v1 only
    assert "Hopper-v4" not in section(text, "## Table 2: final-stage return") and "Hopper-v4" not in section(
        text, "## IQM"
    )
    readme = (tmp_path / "README.md").read_text()
    assert f"| Hopper-v4 | 2382.86 ± 271.74 | 109.50 ± {ours.std():.2f} (n = 3), below it | +1000.00 [" in readme
    assert "CAPO higher under the reference PPO (batch-mean control not run yet) |" in readme
    assert "| Walker2d-v4 | 2287.95 ± 571.78 | not run | not run | not measured yet |" in readme
    assert "| *beyond the paper: MuJoCo, reference PPO only* | *not in the paper; instead CleanRL's published" in readme
    # every CAPO - PPO cell counted: CartPole-v1 at the paper's settings (alike: within noise) and Hopper-v4 (above)
    count = section(text, "## Every CAPO − PPO cell, counted")
    hopper = "Hopper-v4 (reference PPO; interim: 3 of 10 planned seeds)"  # 3 seeds of 10 planned
    assert f"| above PPO beyond noise | 1 | {hopper} |" in count and "| within noise | 1 |  |" in count
    assert (
        "| below PPO beyond noise | 0 |  |" in count
        and "CAPO matches or beats PPO (within noise or above) in 2 of 2 cells" in count
    )
    assert (
        "Over every CAPO − PPO cell held (2: the paper's grid in both settings and MuJoCo): CAPO above PPO beyond noise in 1, "
        "within noise in 1, below in 0; chance alone would put about 0.05 on each side, 1 or more above with "
        "probability 0.05"
    ) in readme
    # the batch-mean control, as high as CAPO: said in the paragraph and the README row
    for seed, extra in ((1, 0.0), (2, 10.0), (3, 20.0)):
        write_run(
            res, "Hopper-v4", "capo-batch-mean+ref", seed, [[600 + i, float(i) + 1000.0 + extra] for i in range(150)]
        )
    text = run_report(tmp_path, readme=tmp_path / "README.md")
    assert (
        "CAPO − `capo-batch-mean+ref` is +0.00 [-22.67, 22.67] (n=3, 3), interim: 3 of 10 planned seeds, P(CAPO > it) 0.50 ["
    ) in section(text, "## Beyond the paper: MuJoCo locomotion")
    assert (
        "]: the batch-mean control cannot be told from CAPO, so these seeds do not show that the per-sample signal"
    ) in section(text, "## Beyond the paper: MuJoCo locomotion")
    # ... and itself above PPO beyond noise (final stage 1125, 1135, 1145 against PPO's 125, 135, 145)
    lo, hi = report_stats.welch_ci(np.array([1125.0, 1135.0, 1145.0]), np.array([125.0, 135.0, 145.0]))
    assert (
        f"; the control is itself above PPO beyond noise, batch-mean − PPO +1000.00 [{lo:.2f}, {hi:.2f}] (n = 3, 3): "
        "the batch-average omega already gives a gain over PPO."
    ) in section(text, "## Beyond the paper: MuJoCo locomotion")
    assert (
        "CAPO higher under the reference PPO, not told from its batch-mean control (interim: 3 of 10 planned seeds), "
        "which is above PPO too |" in (tmp_path / "README.md").read_text()
    )


def test_halfcheetah_paragraph_says_whether_its_difference_stands_and_which_half_carries_it(tmp_path, monkeypatch):

    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)

    def paragraph(root, arms):
        write_scores(root / "results", "CartPole-v1", "capo", [1, 2])
        write_scores(root / "results", "CartPole-v1", "ppo", [1, 2])
        for arm, scores in arms.items():
            write_scores(root / "results", "HalfCheetah-v4", arm, scores)
        text = run_report(root)
        return next(x for x in text.splitlines() if x.startswith("**HalfCheetah-v4.**"))

    # means: CAPO 21 against PPO 11 at 12 seeds, beyond noise, and so at seeds 1-10; the fused advantage alone scores as
    # CAPO, the clip alone as PPO: the fused advantage carries it. The batch-mean control scores as PPO.
    hi, lo = [20.0, 22.0], [10.0, 12.0]
    text = paragraph(
        tmp_path / "mean",
        {
            "capo+ref": hi * 6,
            "ppo+ref": lo * 6,
            "capo-batch-mean+ref": lo * 6,
            "capo-adv-only+ref": hi * 5,
            "capo-clip-only+ref": lo * 5,
            "capo-shuffled+ref": hi * 5,
        },
    )
    a, b = report_stats.welch_ci(np.array(hi * 5), np.array(lo * 5))
    assert (
        f"At seeds 1-10 alone CAPO − PPO was +10.00 [{a:.2f}, {b:.2f}] (n = 10, 10): beyond noise; at n = 12 it holds "
        "(seeds 11-20 were added after the hit, decided then; 12 of 20 in so far)." in text
    )
    a, b = report_stats.welch_ci(np.array(hi * 5), np.array(lo * 6))
    assert (
        f"the fused advantage alone (clip 0.2), `capo-adv-only+ref` − PPO +10.00 [{a:.2f}, {b:.2f}] (n = 10, 12)"
        in text
    )
    assert (
        "only `capo-adv-only+ref` shows what CAPO shows (CAPO − PPO beyond noise) on its own (the halves are not"
        in text
    )
    assert "`capo-shuffled+ref` (omega permuted across the batch) − CAPO is +0.00 [" in text
    assert "(n = 10, 12): it cannot be told from CAPO." in text
    assert report_cells.CONTROL_MEANING[1] in text
    # ranks only: PPO's one outlier (1000) swamps the means, yet CAPO is above PPO on 11 of 12 seeds; the clip alone
    # scores as CAPO, the fused advantage alone as PPO, and the batch-mean control as CAPO
    capo, ppo = [k + 20.0 for k in range(1, 13)], [*map(float, range(1, 12)), 1000.0]
    text = paragraph(
        tmp_path / "rank",
        {
            "capo+ref": capo,
            "ppo+ref": ppo,
            "capo-batch-mean+ref": capo,
            "capo-adv-only+ref": ppo[:10],
            "capo-clip-only+ref": capo[:10],
        },
    )
    assert "the seeds cannot tell CAPO from PPO; P(CAPO > PPO) 0.92 [" in text
    assert "P(CAPO > it) 0.50 [" in text
    assert (
        "only the rank measure separates CAPO from PPO (P(CAPO > PPO) above 0.5 beyond noise, the means within noise); "
        "P(CAPO > its batch-mean control) holds 0.5, so the per-sample omega is not shown to make that difference"
    ) in text
    assert "only `capo-clip-only+ref` shows what CAPO shows (P(CAPO > PPO) beyond noise) on its own (" in text
    assert "`capo-shuffled+ref` (omega permuted across the batch): not run." in text
    # a half not run yet: said so, no verdict
    (tmp_path / "rank" / "results" / "HalfCheetah-v4" / "capo-clip-only+ref" / "seed1.json").unlink()
    for seed in range(2, 11):
        (tmp_path / "rank" / "results" / "HalfCheetah-v4" / "capo-clip-only+ref" / f"seed{seed}.json").unlink()
    text = paragraph(tmp_path / "rank", {})
    assert "Which half: not known yet (`capo-clip-only+ref` not run)." in text


def test_halves_short_of_their_planned_seeds_read_as_interim_and_humanoid_asks_for_no_shuffled_arm(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [1, 2])
    write_scores(res, "CartPole-v1", "ppo", [1, 2])
    hi, lo = [20.0, 22.0] * 10, [10.0, 12.0] * 10
    for arm, scores in (("capo+ref", hi), ("ppo+ref", lo), ("capo-batch-mean+ref", hi)):
        write_scores(res, "Humanoid-v4", arm, scores)
    write_scores(res, "Humanoid-v4", "capo-adv-only+ref", hi[:5])
    write_scores(res, "Humanoid-v4", "capo-clip-only+ref", lo[:6])

    readme = tmp_path / "README.md"
    readme.write_text(f"{report_verdict.README_START}\n{report_verdict.README_END}\n")

    def humanoid():
        return next(x for x in run_report(tmp_path, readme=readme).splitlines() if x.startswith("**Humanoid-v4.**"))

    text = humanoid()
    assert "only `capo-adv-only+ref` shows what CAPO shows (CAPO − PPO beyond noise) on its own (" in text
    assert (
        "each has its own seeds against PPO's). This is an interim reading: 5 of the 10 planned seeds per half are in."
        in text
    )
    assert "capo-shuffled" not in text  # HalfCheetah-v4's arm, not asked of Humanoid-v4
    row = "batch-mean control, which is above PPO too; of its halves only `capo-adv-only+ref` shows it alone"
    assert f"{row} (interim: 5 of 10 planned seeds) |" in readme.read_text()
    write_scores(res, "Humanoid-v4", "capo-adv-only+ref", hi[:10])
    write_scores(res, "Humanoid-v4", "capo-clip-only+ref", lo[:10])
    assert "planned seeds per half" not in humanoid() and f"{row} |" in readme.read_text()
    write_scores(res, "Humanoid-v4", "capo-clip-only+ref", hi[:10])  # now the clip alone shows it too
    assert "each half shows what CAPO shows (CAPO − PPO beyond noise) on its own" in humanoid()
    assert "too; each half shows it alone |" in readme.read_text()


def test_what_more_seeds_did_to_a_difference_in_words():
    beyond, within, below = (
        report_cells.Difference(d, lo, hi, 20, 20) for d, lo, hi in ((5, 1, 9), (1, -3, 5), (-5, -9, -1))
    )
    early = report_cells.Difference(5, 1, 9, 10, 10)
    assert report_beyond.held(early, beyond) == "beyond noise; at n = 20 it holds"
    assert report_beyond.held(early, within) == "beyond noise; at n = 20 it does not stand"
    assert report_beyond.held(early, below) == "beyond noise; at n = 20 it is reversed beyond noise"
    early = report_cells.Difference(1, -3, 5, 10, 10)
    assert report_beyond.held(early, within) == "within noise, as it is now"
    assert report_beyond.held(early, beyond) == "within noise; at n = 20 it is beyond noise"


def test_ablations_under_the_reference_ppo_get_their_own_table_and_a_sentence_per_arm(tmp_path, monkeypatch):

    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    res = tmp_path / "results"
    write_scores(res, "LunarLander-v3", "capo+ref", [10, 12])
    write_scores(res, "LunarLander-v3", "ppo+ref", [20, 22])
    write_scores(res, "LunarLander-v3", "capo-adv-only+ref", [10, 12])  # CAPO's score: the clip is not the cost
    write_scores(res, "LunarLander-v3", "capo-clip-only+ref", [20, 22])  # PPO's: the fused advantage is
    text = run_report(tmp_path, envs=("LunarLander-v3",), algos=("capo+ref", "ppo+ref"))
    part = section(text, "## Ablations")
    assert "### LunarLander-v3, reference PPO" in part and "### LunarLander-v3, paper's settings" not in part
    assert (
        "| LunarLander-v3 | capo-clip-only+ref | 20.00, 22.00 | 21.00 ± 1.41 (n=2) | 10.00 | [3.92, 16.08] (n=2, 2) | yes, higher |"
        in part
    )
    assert (
        "`capo-clip-only+ref` switches off the fused advantage (GAE(0.95), the per-sample clip kept): +10.00 [3.92, 16.08] "
        "against CAPO (n = 2, 2); against PPO +0.00 [-6.08, 6.08]: without it CAPO does better, so the fused advantage costs "
        "CAPO here, and switching it off brings CAPO level with PPO."
    ) in part
    assert (
        "`capo-adv-only+ref` switches off the per-sample clip (fixed clip 0.2, the fused advantage kept): +0.00 [-6.08, 6.08] "
        "against CAPO (n = 2, 2); against PPO -10.00 [-16.08, -3.92]: the seeds cannot tell it from CAPO"
    ) in part
    assert "| LunarLander-v3 | capo-shuffled+ref | not run |" in part


def test_ppo_at_capos_own_lambda_against_the_best_of_three(tmp_path, monkeypatch):

    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    res = tmp_path / "results"
    write_scores(res, "CartPole-v1", "capo", [20, 22])
    write_scores(res, "CartPole-v1", "ppo", [10, 12])
    write_scores(res, "CartPole-v1", "ppo+lam85", [30, 32])  # the best of PPO's three: CAPO − it = -10 [-16.08, -3.92]
    write_scores(res, "CartPole-v1", "ppo+lam97", [0, 2])
    text = run_report(tmp_path)
    part = section(text, "## PPO at CAPO's own λ")
    assert "### reference PPO" not in part  # no +ref lambda arms: no table for that setting
    assert (
        "| CartPole-v1 | 31.00 ± 1.41 (n=2) | 11.00 ± 1.41 (n=2) | 1.00 ± 1.41 (n=2) | 21.00 ± 1.41 (n=2) | λ 0.85 | "
        "-10.00 [-16.08, -3.92] (n=2, 2) |"
    ) in part
    assert (
        "**CartPole-v1** (paper's settings): PPO's best λ is 0.85 (31.00; the others λ 0.95 11.00, λ 0.97 1.00); CAPO − it "
        "is -10.00 [-16.08, -3.92] (n = 2, 2): CAPO is below the best single λ beyond noise."
    ) in part
    # an environment of issue 26's lambda grid without lambda arms yet keeps its row; one outside the grid is left out
    write_scores(res, "Acrobot-v1", "capo", [-80, -82])
    write_scores(res, "BipedalWalker-v3", "capo", [200, 220])
    part = section(
        run_report(tmp_path, envs=("CartPole-v1", "Acrobot-v1", "BipedalWalker-v3")), "## PPO at CAPO's own λ"
    )
    assert "| Acrobot-v1 | – | – | – | -81.00 ± 1.41 (n=2) |  |  |" in part
    assert (
        "| BipedalWalker-v3 |" not in part
        and "BipedalWalker-v3: no λ arms (outside issue 26's grid), left out." in part
    )


def write_fixture(results_dir, env_id, algo, seed, returns, total=1000):
    path = results_dir / env_id / algo / f"seed{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"args": {"total_timesteps": total}, "wall_time_s": 1.0, "sps": 1000, "git_commit": "abcdef1234"}
    path.write_text(json.dumps({"returns": returns, "meta": meta}))


def test_report_tables_on_fixture_results(tmp_path):
    res = tmp_path / "results"
    write_fixture(res, "CartPole-v1", "capo", 1, [[100, 0], [800, 390], [1000, 400]])  # final 395, reaches 380
    write_fixture(res, "CartPole-v1", "capo", 2, [[100, 0], [800, 380], [1000, 380]])  # final 380
    write_fixture(res, "CartPole-v1", "ppo", 1, [[500, 10], [900, 20]])  # final 20, never reaches
    out = tmp_path / "RESULTS.md"
    report.main(
        report.Args(
            results_dir=res,
            out=out,
            figures_dir=tmp_path / "fig",
            envs=("CartPole-v1",),
            algos=("capo", "ppo"),
            seeds=(1, 2),
            grid_points=10,
            window_fraction=0.1,
            bootstrap=200,
        )
    )
    text = out.read_text()
    assert "| CartPole-v1 | capo | 395.00, 380.00 | 387.50 ± 10.61 (n=2) | 394.58 ± 4.90 |" in text
    assert "| CartPole-v1 | ppo | 20.00 | 20.00 (n=1) | 371.73 ± 13.79 |" in text
    # seed-mean (390+380)/2 = 385 >= 380 first at step 800 -> 1k
    assert "| CartPole-v1 | 380 | 1k | – | 63k | 72k |" in text
    assert "| environment | arm | missing seeds |\n|---|---|---|\n| CartPole-v1 | ppo | 2 |" in text  # missing, tabled
    assert (tmp_path / "fig" / "figure4_returns.png").stat().st_size > 1000


def test_report_ablation_section(tmp_path):
    res = tmp_path / "results"
    for seed, (capo_final, shuffled_final) in enumerate([(400, 300), (380, 310)], 1):
        write_fixture(res, "CartPole-v1", "capo", seed, [[900, capo_final]])
        write_fixture(res, "CartPole-v1", "capo-shuffled", seed, [[900, shuffled_final]])
    out = tmp_path / "R.md"
    args = dict(
        results_dir=res, out=out, figures_dir=tmp_path / "fig", envs=("CartPole-v1",), seeds=(1, 2), bootstrap=500
    )
    report.main(report.Args(algos=("capo",), **args))
    text = out.read_text()
    assert "| CartPole-v1 | capo-shuffled | 300.00, 310.00 | 305.00 ± 7.07 (n=2) | -85.00 | [" in text
    assert "| CartPole-v1 | capo-batch-mean | 1-2 |" not in text  # an arm never run is not a missing run of this report
    report.main(report.Args(algos=("capo",), ablations=(), **args))
    assert "## Ablations" not in out.read_text()


def report_args(tmp_path, **kw):
    base = dict(
        results_dir=tmp_path / "results",
        out=tmp_path / "R.md",
        figures_dir=tmp_path / "fig",
        envs=("CartPole-v1",),
        algos=("capo", "ppo"),
        seeds=(1, 2, 3),
        bootstrap=200,
    )
    return report.Args(**{**base, **kw})


def test_report_refuses_bad_files_with_one_sentence(tmp_path):
    write_fixture(tmp_path / "results", "CartPole-v1", "capo", 1, [[900, 1.0]])
    path = tmp_path / "results/CartPole-v1/capo/seed1.json"
    data = json.loads(path.read_text())
    del data["meta"]["sps"]
    path.write_text(json.dumps(data))
    with pytest.raises(SystemExit) as err:
        report.main(report_args(tmp_path))
    assert (
        str(err.value.code)
        == f"error: {path} has no valid meta.sps; it was not written by scripts/benchmark.py or scripts/import_runs.py; delete it and rerun that run."
    )
    path.write_text(json.dumps({"meta": data["meta"]}))
    with pytest.raises(SystemExit, match="has no valid returns;"):
        report.main(report_args(tmp_path))


def test_report_shows_a_missing_score_as_a_dash_not_nan(tmp_path):
    res = tmp_path / "results"
    write_fixture(res, "CartPole-v1", "capo", 1, [[100, 5.0]])  # no episode in the final stage: no score
    write_fixture(res, "CartPole-v1", "capo", 2, [[900, 10.0]])
    write_fixture(res, "CartPole-v1", "capo", 3, [[900, 20.0]])
    report.main(report_args(tmp_path, algos=("capo",)))
    text = (tmp_path / "R.md").read_text()
    assert "| CartPole-v1 | capo | –, 10.00, 20.00 | 15.00 ± 7.07 (n=2) |" in text and "nan" not in text


def test_report_refuses_to_average_runs_made_with_different_settings(tmp_path, monkeypatch):

    # current runs (all-stale cells are not averaged)
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    res = tmp_path / "results"
    for seed, budget in ((1, 1000), (2, 1000), (3, 2000)):
        write_fixture(res, "CartPole-v1", "ppo", seed, [[900, 10.0]], total=budget)
    with pytest.raises(SystemExit) as err:
        report.main(report_args(tmp_path, algos=("ppo",)))
    assert str(err.value.code).startswith(
        "error: CartPole-v1 / ppo mixes runs made with different settings or script versions (seeds 1, 2; 3)"
    )


def test_report_lists_stale_runs_and_keeps_the_iqm_when_arms_are_added(tmp_path):
    r = run_benchmark(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1", "--results-dir", str(tmp_path / "results"))
    assert r.returncode == 0, r.stderr
    for algo, seed, value in [("capo", 1, 50.0), ("capo", 2, 60.0)]:
        write_fixture(tmp_path / "results", "CartPole-v1", algo, seed, [[1000, value]], total=1024)
    report.main(report_args(tmp_path, seeds=(1, 2)))
    text = (tmp_path / "R.md").read_text()
    stale = text[text.index("## Stale runs") : text.index("## Runs")]
    # the sweep's own run is current
    assert "| CartPole-v1 | capo | 1-2 |" in stale and "| CartPole-v1 | ppo |" not in stale
    iqm = text[text.index("| algorithm | IQM |") :].split("\n\n")[0]
    # far outside
    write_fixture(tmp_path / "results", "CartPole-v1", "capo-batch-mean", 1, [[1000, 1000.0]], total=1024)
    write_fixture(tmp_path / "results", "CartPole-v1", "capo-batch-mean", 2, [[1000, -1000.0]], total=1024)
    report.main(report_args(tmp_path, seeds=(1, 2)))
    text = (tmp_path / "R.md").read_text()
    assert (
        text[text.index("| algorithm | IQM |") :].split("\n\n")[0] == iqm
        and "| CartPole-v1 | capo-batch-mean |" in text
    )


def test_report_sensitivity_and_reference_sections(tmp_path):
    res = tmp_path / "results"
    cells = {
        "ppo": [10, 12, 14],
        "capo": [20, 22, 24],
        "ppo+ref": [30, 31, 32],
        "capo+ref": [29, 31, 33],
        "capo-batch-mean+ref": [30, 30, 33],
        "cleanrl-ppo": [30, 32, 31],
    }
    for arm, values in cells.items():
        for seed, v in enumerate(values, 1):
            write_fixture(res, "CartPole-v1", arm, seed, [[1000, float(v)]])
    report.main(report_args(tmp_path))
    text = (tmp_path / "R.md").read_text()
    # defaults: CAPO - PPO = 10, se^2 = 4/3 + 4/3, df = 4, t = 2.776445: [5.466, 14.534]
    assert (
        "| CartPole-v1 | defaults | 12.00 ± 2.00 (n=3) | 22.00 ± 2.00 (n=3) | 10.00 | [5.47, 14.53] (n=3, 3) | yes, higher | 1.00 [1.00, 1.00] |"
        in text
    )
    assert (
        "| CartPole-v1 | ref | 31.00 ± 1.00 (n=3) | 31.00 ± 2.00 (n=3) | 0.00 | [" in text and "| no | 0.50 [" in text
    )
    assert "| CartPole-v1 | ref: capo-batch-mean | | 31.00 ± 1.73 (n=3) | CAPO − batch-mean 0.00 | [" in text
    assert "## Reference PPO: ours beside CleanRL's own ppo.py" in text
    assert "| CartPole-v1 | ppo+ref | 30.00, 31.00, 32.00 | 31.00 ± 1.00 (n=3) | 0.00 | [" in text
    assert (
        "| CartPole-v1 | ppo | 10.00, 12.00, 14.00 | 12.00 ± 2.00 (n=3) | -19.00 | [" in text
        and "| yes, lower |" in text
    )
    assert (tmp_path / "fig" / "sensitivity.png").stat().st_size > 1000


# --- Humanoid-v4: packing, what the gain is made of (scripts/report_humanoid.py) ----------------------------
from reporting import humanoid as report_humanoid  # noqa: E402


def test_episode_shape_reads_lengths_off_one_envs_episode_ends():
    # one env: episodes end at steps 100, 250, 450, 800 -> lengths 100, 150, 200, 350; the final stage (after 700 of
    # 1000) holds the last one only: length 350, return 700, 2.0 per step
    r = {
        "returns": [[100, 50.0], [250, 150.0], [450, 100.0], [800, 700.0]],
        "meta": {"args": {"total_timesteps": 1000}},
    }
    assert report_humanoid.episode_shape(r, 0.3) == (350.0, 2.0)
    # at the last 60% (after step 400): lengths 200, 350 -> 275; per step 0.5 and 2.0 -> 1.25
    assert report_humanoid.episode_shape(r, 0.6) == (275.0, 1.25)
    # resumed from a checkpoint at step 600: the env restarted at 600, so the episode ending at 800 is 200 steps long
    r["meta"]["process"] = {"resumed_from_step": 600}
    assert report_humanoid.episode_shape(r, 0.3) == (200.0, 3.5)
    assert report_humanoid.episode_shape(r, 0.6) == (200.0, 0.5 * 0.5 + 0.5 * 3.5)


def test_episode_table_holds_every_arm_of_the_gain_the_halves_included(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [1, 2])
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1, 2])
    # one env, budget 1000: each run's last episode ends at 800 after one ending at 400 (length 400), the final stage's
    # only one; return 400 x (arm's per-step reward + seed's offset)
    per_step = {"ppo+ref": 1.0, "capo+ref": 2.0, "capo-adv-only+ref": 1.5, "capo-clip-only+ref": 1.25}
    for arm, r in per_step.items():
        for seed, extra in ((1, 0.0), (2, 0.5)):
            ends = [[400, 0.0], [800, 400 * (r + extra)]]
            write_run(tmp_path / "results", "Humanoid-v4", arm, seed, ends, run_args={"num_envs": 1})
    part = section(run_report(tmp_path), "### What the Humanoid-v4 gain is made of")
    # per step: the arm's r and r + 0.5, mean r + 0.25, sample std 0.354
    for arm, r in per_step.items():
        assert f"| Humanoid-v4 | {arm} | 400.0 ± 0.0 | {r + 0.25:.3f} ± 0.354 | 1-2 |" in part
    assert "capo-batch-mean+ref |" not in part  # not run: no row


def test_mechanism_is_read_at_the_iteration_nearest_each_share_of_the_budget():
    rows = [[2048 * i, 0.1 * i, 0.3, 0.08 + 0.017 * i] for i in range(1, 6)]  # step, omega_mean, omega_std, eps_mean
    r = {"mechanism": {"rows": rows}, "meta": {"args": {"total_timesteps": 10240}}}
    assert report_humanoid.mechanism_at(r, 0.4) == pytest.approx((0.2, 0.3, 0.114))  # 4096 is nearest 4096
    assert report_humanoid.mechanism_at(r, 0.25) == pytest.approx((0.1, 0.3, 0.097))  # 2560: 2048 is nearer than 4096
    assert report_humanoid.mechanism_at(r, 1.0) == pytest.approx((0.5, 0.3, 0.165))


def test_paired_difference_is_the_t_interval_of_the_per_seed_differences():
    from scipy import stats

    a, b = {1: 10.0, 2: 12.0, 3: 20.0, 9: 5.0}, {1: 8.0, 2: 11.0, 3: 14.0, 4: 0.0}  # seeds 1-3 shared: d = 2, 1, 6
    d = report_humanoid.paired(a, b)
    half = stats.t.ppf(0.975, 2) * np.std([2, 1, 6], ddof=1) / math.sqrt(3)
    assert (d.diff, d.n_a) == (3.0, 3) and d.lo == pytest.approx(3 - half) and d.hi == pytest.approx(3 + half)
    assert report_humanoid.paired({1: 1.0}, {1: 0.0}) is None


def test_packing_section_holds_the_packed_store_against_the_one_seed_per_process_cells(tmp_path, monkeypatch):
    monkeypatch.setattr(report_store, "BEYOND_SEEDS", {})
    res, packed = tmp_path / "results", tmp_path / "packed"
    write_scores(res, "CartPole-v1", "capo", [1, 2])
    write_scores(res, "CartPole-v1", "ppo", [1, 2])
    one, five = ({"process": {"seeds": s, "wall_time_s": 1.0}} for s in ([1], [1, 2, 3]))
    # one seed per process: CAPO 20, 22, 24 and PPO 10, 11, 12; packed (3 per process): CAPO 21, 22, 26, PPO 10, 12, 12
    for store, meta, capo, ppo in ((res, one, [20, 22, 24], [10, 11, 12]), (packed, five, [21, 22, 26], [10, 12, 12])):
        write_scores(store, "Humanoid-v4", "capo+ref", capo, **meta)
        write_scores(store, "Humanoid-v4", "ppo+ref", ppo, **meta)
    text = run_report(tmp_path, beyond_envs=("Humanoid-v4",), packed_dir=packed)
    part = section(text, "### Packing: seeds trained together")
    lo, hi = report_stats.welch_ci(np.array([21.0, 22, 26]), np.array([20.0, 22, 24]))
    t = report_humanoid.paired({1: 21, 2: 22, 3: 26}, {1: 20, 2: 22, 3: 24})  # d = 1, 0, 2
    assert (
        f"| Humanoid-v4 | capo+ref | 23.00 (n = 3, seeds 1-3, K = 3) | 22.00 (n = 3) | +1.00 [{lo:.2f}, {hi:.2f}] (n = 3) | "
        f"+1.00 [{t.lo:.2f}, {t.hi:.2f}] (n = 3) | 1 of 3 |" in part  # seed 2 scored 22 in both: the same returns
    )
    # CAPO − PPO paired: packed 11, 10, 14 (11.67); one per process 10, 11, 12 (11); packing moves it by 1, -1, 2
    shift = report_humanoid.paired({1: 11, 2: 10, 3: 14}, {1: 10, 2: 11, 3: 12})
    assert "packed +11.67 [" in part and "one seed per process +11.00 [" in part
    assert f"packing moves CAPO − PPO by +0.67 [{shift.lo:.2f}, {shift.hi:.2f}] (n = 3), within noise" in part
    assert "no arm's packed runs differ from its one-per-process runs beyond noise" in part
    assert "The packed runs took 2 processes, 0.00 core-hours" in part  # one process per arm, 1 s each
    # one packed seed per arm: nothing can be judged, and the section says so instead of a verdict
    for arm in ("capo+ref", "ppo+ref"):
        for seed in (2, 3):
            (packed / "Humanoid-v4" / arm / f"seed{seed}.json").unlink()
    few = section(run_report(tmp_path, beyond_envs=("Humanoid-v4",), packed_dir=packed), "### Packing")
    assert "there are too few seeds to judge packing" in few and "no arm's packed runs differ" not in few
    # with no packed store the section says so
    assert "Not run yet" in section(
        run_report(tmp_path, beyond_envs=("Humanoid-v4",), packed_dir=tmp_path / "none"), "### Packing"
    )


def test_a_cell_short_of_its_planned_seeds_is_read_as_interim_and_one_with_no_published_figure_stands_alone(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [1, 2])
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1, 2])
    write_scores(tmp_path / "results", "Ant-v4", "capo+ref", [20.0, 22.0, 21.0])
    write_scores(tmp_path / "results", "Ant-v4", "ppo+ref", [10.0, 12.0, 11.0, 13.0])
    readme = tmp_path / "README.md"
    readme.write_text(f"{report_verdict.README_START}\n{report_verdict.README_END}\n")
    text = run_report(tmp_path, readme=readme)
    ant = next(x for x in text.splitlines() if x.startswith("**Ant-v4.**"))
    assert "(n = 3, 4), CAPO is higher beyond noise;" in ant
    assert "This is an interim reading: 3 of the 10 planned seeds per arm are in." in ant
    assert (
        "No published PPO figure matches Ant-v4 at 1M steps (CleanRL's only Ant-v4 PPO figure, on its RPO page, is at "
        "8M steps; RL Zoo's at 1M is Ant-v3, one agent), so ours stands alone." in ant
    )
    assert "(n = 3, 4), interim: 3 of 10 planned seeds | CAPO higher under the reference PPO" in readme.read_text()
    write_scores(tmp_path / "results", "Ant-v4", "capo+ref", [20.0, 22.0, 21.0] * 4, first_seed=1)
    write_scores(tmp_path / "results", "Ant-v4", "ppo+ref", [10.0, 12.0, 11.0, 13.0] * 3, first_seed=1)
    # the batch-mean control at 5 of its 10 planned seeds: the arms are complete, the control is not
    write_scores(tmp_path / "results", "Ant-v4", "capo-batch-mean+ref", [20.0, 22.0, 21.0, 20.0, 22.0])
    full = next(x for x in run_report(tmp_path, readme=readme).splitlines() if x.startswith("**Ant-v4.**"))
    assert "(n = 12, 12), CAPO is higher beyond noise;" in full and "This is an interim reading" not in full
    assert "(n=12, 5), interim: 5 of 10 planned seeds, P(CAPO > it)" in full
    assert (
        "| CAPO higher under the reference PPO, not told from its batch-mean control (interim: 5 of 10 planned seeds), "
        "which is above PPO too |" in readme.read_text()
    )
    write_scores(tmp_path / "results", "Ant-v4", "capo-batch-mean+ref", [20.0, 22.0] * 5)
    full = next(x for x in run_report(tmp_path, readme=readme).splitlines() if x.startswith("**Ant-v4.**"))
    assert "(n=12, 10), P(CAPO > it)" in full and "interim" not in full + readme.read_text()


def test_the_evaluations_sentence_says_whether_they_agree_with_the_final_stage_return(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_store, "staleness", lambda run, path: None)
    write_scores(tmp_path / "results", "CartPole-v1", "capo", [1, 2])
    write_scores(tmp_path / "results", "CartPole-v1", "ppo", [1, 2])

    def sentence(capo_eval, ppo_eval):
        # final stage: CAPO 21 against PPO 11, beyond noise; the evaluations as given, one per seed
        for arm, finals, evals in (("capo+ref", [20.0, 22.0], capo_eval), ("ppo+ref", [10.0, 12.0], ppo_eval)):
            for seed, (v, e) in enumerate(zip(finals * 2, evals), 1):
                write_run(tmp_path / "results", "Ant-v4", arm, seed, [[900, v]], evaluation=evaluation(e))
        ant = next(x for x in run_report(tmp_path).splitlines() if x.startswith("**Ant-v4.**"))
        return ant[ant.index("The deterministic evaluations") :].split(":")[0]

    assert sentence([30, 32, 30, 32], [10, 12, 10, 12]) == "The deterministic evaluations agree"
    # within noise while the final stage is beyond it: they do not confirm it, and they are not "otherwise"
    assert sentence([10, 40, 10, 40], [10, 12, 10, 12]) == "The deterministic evaluations cannot tell them apart"
    assert (
        sentence([10, 12, 10, 12], [30, 32, 30, 32])
        == "The deterministic evaluations point the other way, beyond noise"
    )
