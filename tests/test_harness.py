"""The sweep runner and the report: statistics by hand, a tiny real sweep, kill-and-resume, failures, SLURM."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import report  # noqa: E402
import report_cells  # noqa: E402
import report_stats  # noqa: E402
import report_store  # noqa: E402
from conftest import read_scalars  # noqa: E402

TINY = ["--envs", "CartPole-v1", "--total-timesteps", "1024"]


def sweep(tmp_path, *flags, wait=True):
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "benchmark.py"),
        "--results-dir",
        str(tmp_path / "results"),
        "--run-dir",
        str(tmp_path / "runs"),
        *flags,
    ]
    if not wait:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def commands(r):
    """The command lines a dry run prints (after its summary and estimate)."""
    return [line for line in r.stdout.splitlines() if line.startswith(sys.executable + " ")]


def results(tmp_path):
    return sorted(
        p.relative_to(tmp_path / "results").as_posix() for p in (tmp_path / "results").rglob("*") if p.is_file()
    )


# --- statistics by hand -------------------------------------------------------------------------------
def test_final_stage_return_by_hand():
    steps, returns = np.array([100, 500, 800, 900, 1000]), np.array([1.0, 2, 3, 4, 5])
    assert report_stats.final_stage_return(steps, returns, 1000) == 4.0  # episodes after step 700: 3, 4, 5
    assert report_stats.final_stage_return(steps, returns, 1000, final_fraction=0.5) == 4.0
    assert np.isnan(report_stats.final_stage_return(np.array([10]), np.array([1.0]), 1000))


def test_curve_and_steps_to_threshold_by_hand():
    grid = np.array([10, 20, 30, 40, 50, 60])
    c = report_stats.curve(np.array([10, 20, 50]), np.array([1.0, 3, 5]), grid, window=15)
    assert c.tolist() == [1, 2, 3, 3, 5, 5]  # (g-15, g] means; 40 carries 30's value forward
    assert report_stats.steps_to_threshold(grid, c, 3) == 30
    assert report_stats.steps_to_threshold(grid, c, 6) is None  # never reached
    assert report_stats.steps_to_threshold(grid[:3], np.array([-500.0, -150, -90]), -100) == 30  # Acrobot-style


def test_iqm_and_bootstrap_by_hand():
    assert report_stats.iqm(np.array([1, 2, 3, 4, 5, 6, 7, 100])) == 4.5
    rng = np.random.default_rng(0)
    point, lo, hi = report_stats.stratified_bootstrap_iqm(
        [np.array([0.0, 1, 1, 1]), np.array([1.0, 1, 1, 0])], 200, rng
    )
    assert point == 1.0 and lo <= point <= hi


def test_welch_interval_by_hand_and_against_scipy():
    # a = [1, 2, 3], b = [0, 0, 0]: se^2 = 1/3, df = 2, t(0.975, 2) = 4.302653 (the textbook table value)
    lo, hi = report_stats.welch_ci(np.array([1.0, 2, 3]), np.array([0.0, 0, 0]))
    half = 4.302653 * (1 / 3) ** 0.5
    assert (lo, hi) == pytest.approx((2 - half, 2 + half), abs=1e-5)
    # no spread: the difference itself
    assert report_stats.welch_ci(np.array([1.0, 1, 1]), np.array([0.0, 0, 0])) == (1.0, 1.0)
    from scipy import stats

    a, b = np.array([1.0, 2, 3, 4]), np.array([2.0, 4, 6])
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert report_stats.welch_ci(a, b) == pytest.approx((ci.low, ci.high), rel=1e-9)
    # a percentile bootstrap at n = 3 would have given about [1, 3] for the first case: too narrow to be honest
    assert hi - lo > 4.9


def test_probability_of_improvement_by_hand():
    # pairs (1,2)x2 -> 0, (2,2)x2 -> 1/2 each, (3,2)x2 -> 1: 3 of 6
    assert report_stats.probability_of_improvement(np.array([1.0, 2, 3]), np.array([2.0, 2])) == 0.5
    assert report_stats.probability_of_improvement(np.array([3.0, 4]), np.array([1.0, 2])) == 1.0
    rng = np.random.default_rng(0)
    point, lo, hi = report_stats.aggregate_poi(
        [(np.array([1.0, 2, 3]), np.array([2.0, 2])), (np.array([3.0, 4]), np.array([1.0, 2]))], 500, rng
    )
    assert point == 0.75 and lo <= 0.75 <= hi and hi <= 1.0
    # no overlap: no spread
    assert report_stats.aggregate_poi([(np.array([3.0, 4]), np.array([1.0, 2]))], 100, rng) == (1.0, 1.0, 1.0)


def test_seed_list():
    assert report_cells.seed_list([5, 1, 2, 3, 7, 8]) == "1-3, 5, 7-8"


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
    import benchmark

    # current runs (all-stale cells are not averaged)
    monkeypatch.setattr(benchmark, "staleness", lambda run, path: None)
    res = tmp_path / "results"
    for seed, budget in ((1, 1000), (2, 1000), (3, 2000)):
        write_fixture(res, "CartPole-v1", "ppo", seed, [[900, 10.0]], total=budget)
    with pytest.raises(SystemExit) as err:
        report.main(report_args(tmp_path, algos=("ppo",)))
    assert str(err.value.code).startswith(
        "error: CartPole-v1 / ppo mixes runs made with different settings or script versions (seeds 1, 2; 3)"
    )


def test_report_lists_stale_runs_and_keeps_the_iqm_when_arms_are_added(tmp_path):
    r = sweep(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1", "--results-dir", str(tmp_path / "results"))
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


# --- the runner ---------------------------------------------------------------------------------------
def test_tiny_sweep_end_to_end_then_resume_skips(tmp_path):
    r = sweep(tmp_path, *TINY, "--algos", "capo", "ppo", "--seeds", "1", "2", "--workers", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert results(tmp_path) == [f"CartPole-v1/{a}/seed{s}.json" for a in ("capo", "ppo") for s in (1, 2)]
    data = json.loads((tmp_path / "results/CartPole-v1/capo/seed1.json").read_text())
    assert data["meta"]["args"]["lambda_s"] == 0.85 and data["meta"]["args"]["total_timesteps"] == 1024
    assert [row[0] for row in data["mechanism"]["rows"]] == [512, 1024] and data["returns"][0][0] > 0
    again = sweep(tmp_path, *TINY, "--algos", "capo", "ppo", "--seeds", "1", "2")
    assert "4 runs, 4 already finished, 0 stale, 0 to do" in again.stdout
    out = tmp_path / "R.md"
    report.main(
        report.Args(
            results_dir=tmp_path / "results",
            out=out,
            figures_dir=tmp_path / "fig",
            envs=("CartPole-v1",),
            algos=("capo", "ppo"),
            seeds=(1, 2),
            bootstrap=100,
        )
    )
    assert "## Missing runs\n\nnone" in out.read_text() and (tmp_path / "fig" / "capo_mechanism.png").exists()


def test_kill_and_resume_loses_nothing(tmp_path):
    flags = [*TINY, "--algos", "capo", "--seeds", "1", "2", "3", "--workers", "1", "--seeds-per-process", "1"]
    proc = sweep(tmp_path, *flags, wait=False)
    first = tmp_path / "results/CartPole-v1/capo/seed1.json"
    deadline = time.time() + 120
    while not first.exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # mid-sweep: seed 2 is training now
    proc.wait(timeout=60)
    assert proc.returncode != 0
    assert results(tmp_path) == ["CartPole-v1/capo/seed1.json"]  # nothing half-written (no .tmp, no partial seed 2)
    mtime = first.stat().st_mtime_ns
    r = sweep(tmp_path, *flags)
    assert r.returncode == 0 and "3 runs, 1 already finished, 0 stale, 2 to do" in r.stdout
    assert first.stat().st_mtime_ns == mtime  # the finished run was not redone
    assert results(tmp_path) == [f"CartPole-v1/capo/seed{s}.json" for s in (1, 2, 3)]


def test_sweep_killed_mid_run_resumes_that_run_from_its_checkpoint(tmp_path):
    flags = [
        "--envs",
        "CartPole-v1",
        "--total-timesteps",
        "20480",
        "--algos",
        "ppo",
        "--seeds",
        "1",
        "2",
        "--seeds-per-process",
        "2",
        "--checkpoint-every",
        "1024",
        "--workers",
        "1",
    ]
    proc = sweep(tmp_path, *flags, wait=False)
    checkpoint = tmp_path / "runs/CartPole-v1__ppo__seed1/checkpoint.pt"
    deadline = time.time() + 120
    while not checkpoint.exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert proc.returncode != 0 and results(tmp_path) == []
    r = sweep(tmp_path, *flags)
    assert r.returncode == 0, r.stdout + r.stderr
    log = (tmp_path / "runs/CartPole-v1__ppo__seed1-2.log").read_text()
    assert "resuming CartPole-v1__ppo__seed1, CartPole-v1__ppo__seed2 at step " in log
    meta = json.loads((tmp_path / "results/CartPole-v1/ppo/seed2.json").read_text())["meta"]
    assert 0 < meta["process"]["resumed_from_step"] < 20480 and meta["command"].endswith(
        "--checkpoint-every 1024 --resume"
    )
    for seed in (1, 2):  # the curve continues: every iteration's step once
        steps = [s for s, _ in read_scalars(tmp_path / f"runs/CartPole-v1__ppo__seed{seed}")["charts/learning_rate"]]
        assert steps == list(range(512, 20481, 512))
    # recorded: a later rerun of these seeds starts afresh, not from a finished checkpoint
    assert not checkpoint.exists()


def test_seeds_pack_into_processes_and_a_restart_packs_what_is_left(tmp_path):
    r = sweep(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1", "2", "3", "5", "--seeds-per-process", "2", "--dry-run")
    lines = commands(r)
    assert "4 runs, 0 already finished, 0 stale, 4 to do in 3 process(es)" in r.stdout and len(lines) == 3
    assert (
        "--seed 1 " in lines[0]
        and "--num-seeds 2 " in lines[0]
        and "--run-name 'CartPole-v1__ppo__seed{seed}' " in lines[0]
    )
    assert (
        "--seed 3 " in lines[1] and "--num-seeds" not in lines[1] and "--run-name CartPole-v1__ppo__seed3 " in lines[1]
    )
    assert "--seed 5 " in lines[2] and "--num-seeds" not in lines[2]  # 5 does not follow 3: its own process
    flags = [*TINY, "--algos", "ppo", "--seeds", "1", "2", "3"]
    r = sweep(tmp_path, *flags)
    assert r.returncode == 0 and "3 to do in 1 process(es)" in r.stdout, r.stdout + r.stderr
    assert results(tmp_path) == [f"CartPole-v1/ppo/seed{s}.json" for s in (1, 2, 3)]
    metas = [json.loads((tmp_path / f"results/CartPole-v1/ppo/seed{s}.json").read_text())["meta"] for s in (1, 2, 3)]
    assert [m["args"]["seed"] for m in metas] == [1, 2, 3] and all(m["process"]["seeds"] == [1, 2, 3] for m in metas)
    assert "--num-seeds 3" in metas[0]["command"] and (tmp_path / "runs" / "CartPole-v1__ppo__seed1-3.log").exists()
    kept = tmp_path / "results/CartPole-v1/ppo/seed1.json"
    mtime = kept.stat().st_mtime_ns
    (tmp_path / "results/CartPole-v1/ppo/seed2.json").unlink()
    # must not be resumed
    (tmp_path / "runs/CartPole-v1__ppo__seed2/checkpoint.pt").write_bytes(b"left by another packing")
    r = sweep(tmp_path, *flags)
    assert r.returncode == 0 and "3 runs, 2 already finished, 0 stale, 1 to do in 1 process(es)" in r.stdout
    assert kept.stat().st_mtime_ns == mtime and json.loads(
        (tmp_path / "results/CartPole-v1/ppo/seed2.json").read_text()
    )["meta"]["process"]["seeds"] == [2]
    assert "--resume" not in (tmp_path / "runs/CartPole-v1__ppo__seed2.log").read_text() + r.stdout


def test_failed_run_is_reported_and_exit_is_nonzero(tmp_path):
    presets = (
        (ROOT / "scripts/presets.toml")
        .read_text()
        .replace("[CartPole-v1.a2c]\n", "[CartPole-v1.a2c]\nlearning_rate = -1.0\n")
    )
    (tmp_path / "presets.toml").write_text(presets)
    r = sweep(tmp_path, *TINY, "--algos", "a2c", "ppo", "--seeds", "1", "--presets", str(tmp_path / "presets.toml"))
    assert r.returncode == 1
    log = tmp_path / "runs" / "CartPole-v1__a2c__seed1.log"
    assert f"1 run(s) failed:\n  CartPole-v1__a2c__seed1 (exit 1): {log}" in r.stdout
    assert "--learning-rate must be positive" in log.read_text()
    assert results(tmp_path) == ["CartPole-v1/ppo/seed1.json"]


def test_slurm_script_is_bash_and_names_every_run_once(tmp_path):
    path = tmp_path / "sweep.sbatch"
    for per_process, array, names in [
        (
            1,
            "0-11",
            [
                f"{e}__{a}__seed{s}"
                for e in ("CartPole-v1", "BipedalWalker-v3")
                for a in ("capo", "ppo", "a2c")
                for s in (1, 2)
            ],
        ),
        (6, "0-5", [f"{e}__{a}__seed1-2" for e in ("CartPole-v1", "BipedalWalker-v3") for a in ("capo", "ppo", "a2c")]),
    ]:
        r = sweep(
            tmp_path,
            "--envs",
            "CartPole-v1",
            "BipedalWalker-v3",
            "--seeds",
            "1",
            "2",
            "--slurm",
            str(path),
            "--seeds-per-process",
            str(per_process),
        )
        assert r.returncode == 0, r.stderr
        text = path.read_text()
        assert subprocess.run(["bash", "-n", str(path)]).returncode == 0
        assert f"#SBATCH --array={array}\n" in text and '--only-index "$SLURM_ARRAY_TASK_ID"' in text
        assert f"--seeds-per-process {per_process}" in text
        assert all(text.count(f": {n}\n") == 1 for n in names)
    assert not (tmp_path / "results").exists()  # nothing ran


def test_ablation_arms_run_capo_with_one_switch(tmp_path):
    r = sweep(
        tmp_path, "--envs", "Acrobot-v1", "--seeds", "1", "--algos", "capo-clip-only", "capo-shuffled", "--dry-run"
    )
    lines = commands(r)
    assert len(lines) == 2 and all("capo_discrete.py" in line for line in lines)
    # the presets' checkpoint interval for Acrobot-v1
    assert lines[0].endswith(
        "--no-adaptive-advantage --num-threads 1 --run-dir "
        + str(tmp_path / "runs")
        + " --run-name Acrobot-v1__capo-clip-only__seed1"
        " --save-model --checkpoint-every 750000"
    )
    assert "--omega-source shuffled" in lines[1] and "--num-envs 4 --num-steps 128" in lines[1]


def test_bad_sweep_input(tmp_path):
    r = sweep(tmp_path, "--envs", "Pong-v5", "--dry-run")
    assert (
        r.returncode == 1
        and "error: --envs Pong-v5 cannot be made by gymnasium (" in r.stderr
        and "Traceback" not in r.stderr
    )
    r = sweep(tmp_path, "--algos", "sac", "--dry-run")
    assert r.returncode == 1 and "--algos sac is not one of capo, ppo, a2c, capo-adv-only," in r.stderr
    for flags, says in [
        (["--seeds", "-1"], "error: --seeds -1 is outside [0, 2^32 - 1], the seeds numpy takes."),
        (
            ["--total-timesteps", "0"],
            "error: --total-timesteps must be a positive number of steps (got 0); leave it "
            "out for the presets' budgets.",
        ),
    ]:
        r = sweep(tmp_path, "--envs", "CartPole-v1", *flags, "--dry-run")
        assert r.returncode == 1 and r.stderr.strip() == says, r.stderr


# --- the settings-checked store -----------------------------------------------------------------------
def presets_copy(tmp_path, old="", new=""):
    text = (ROOT / "scripts/presets.toml").read_text()
    assert old in text
    path = tmp_path / "presets.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_record_carries_what_made_it_and_a_changed_setting_is_stale(tmp_path):
    import hashlib

    presets = presets_copy(tmp_path)
    flags = [*TINY, "--algos", "ppo", "--seeds", "1", "--presets", str(presets)]
    assert sweep(tmp_path, *flags).returncode == 0
    path = tmp_path / "results/CartPole-v1/ppo/seed1.json"
    meta = json.loads(path.read_text())["meta"]
    assert meta["script_sha256"] == hashlib.sha256((ROOT / "ppo_discrete.py").read_bytes()).hexdigest()
    assert len(meta["script_code_sha256"]) == 64 and meta["script_code_sha256"] != meta["script_sha256"]
    assert meta["preset"]["ppo_capo"] == {"num_envs": 4, "num_steps": 128} and meta["args"]["total_timesteps"] == 1024
    assert meta["args"]["truncation"] == "bootstrap" and meta["arm_settings"] == {}
    presets_copy(
        tmp_path,
        "[CartPole-v1.ppo_capo]\nnum_envs = 4\nnum_steps = 128",
        "[CartPole-v1.ppo_capo]\nnum_envs = 4\nnum_steps = 256",
    )
    r = sweep(tmp_path, *flags)
    assert r.returncode == 1 and "CartPole-v1__ppo__seed1: settings differ: num_steps 128 -> 256" in r.stderr
    assert (
        r.stderr.splitlines()[-1]
        == f"error: 1 stale run(s) in {tmp_path / 'results'}; rerun them with --rerun-stale, or use another --results-dir."
    )
    assert json.loads(path.read_text())["meta"] == meta  # refused: nothing touched
    r = sweep(tmp_path, *flags, "--rerun-stale")
    assert r.returncode == 0 and "1 runs, 0 already finished, 1 stale, 1 to do" in r.stdout
    assert json.loads(path.read_text())["meta"]["args"]["num_steps"] == 256
    data = json.loads(path.read_text())
    data["meta"]["script_code_sha256"] = "0" * 64  # as if made by another version of the script
    path.write_text(json.dumps(data))
    r = sweep(tmp_path, *flags, "--dry-run")
    assert (
        r.returncode == 1
        and (
            "CartPole-v1__ppo__seed1: made by another version of ppo_discrete.py (its code differs; "
            "scripts/rekey.py re-keys the runs of a version proven to train alike)\n"
        )
        in r.stderr
    )
    del data["meta"]["script_code_sha256"]  # made before the code was hashed
    data["meta"]["args"]["num_steps"] = 64
    path.write_text(json.dumps(data))
    r = sweep(tmp_path, *flags, "--dry-run")
    assert (
        r.returncode == 1
        and "CartPole-v1__ppo__seed1: settings differ: num_steps 64 -> 256; records no code hash\n" in r.stderr
    )


def test_budget_override_stays_out_of_the_committed_store_and_seeds_collapse(tmp_path):
    cmd = [
        sys.executable,
        str(ROOT / "scripts/benchmark.py"),
        "--envs",
        "CartPole-v1",
        "--algos",
        "ppo",
        "--seeds",
        "1",
        "1",
        "2",
        "--total-timesteps",
        "1024",
        "--run-dir",
        str(tmp_path / "runs"),
        "--dry-run",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0 and f"results go to {ROOT / 'runs' / 'trial-results'}, not the committed store" in r.stdout
    r = subprocess.run(cmd[: cmd.index("--run-dir")] + ["--dry-run"], capture_output=True, text=True)
    assert f"--run-dir {ROOT / 'runs' / 'trial-runs'} " in r.stdout  # nor into the store's runs and checkpoints
    assert "2 runs, 0 already finished, 0 stale, 2 to do" in r.stdout  # seed 1 once


def hold_lock(directory):
    """A process that takes the sweep lock of `directory` and sleeps; returns once it holds it."""
    code = (
        f"import sys, time; sys.path.insert(0, {str(ROOT / 'scripts')!r}); import benchmark, pathlib; "
        f"benchmark.lock(pathlib.Path({str(directory)!r})); print('held', flush=True); time.sleep(120)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "held\n"
    return holder


def test_sweep_lock_is_the_kernels_and_dies_with_its_holder(tmp_path):
    take = [
        sys.executable,
        "-c",
        f"import sys; sys.path.insert(0, {str(ROOT / 'scripts')!r}); import benchmark, pathlib; "
        f"benchmark.lock(pathlib.Path({str(tmp_path / 'results')!r})); print('took it')",
    ]
    holder = hold_lock(tmp_path / "results")
    try:
        r = subprocess.run(take, capture_output=True, text=True)
        assert r.returncode == 1 and r.stderr == (
            f"error: another sweep (pid {holder.pid}) is using {tmp_path / 'results'}; "
            "wait for it to finish or stop it.\n"
        )
        r = sweep(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1")  # a whole sweep is refused, and trains nothing
        assert (
            r.returncode == 1
            and f"error: another sweep (pid {holder.pid}) is using {tmp_path / 'results'}; wait" in r.stderr
        )
        assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").glob("*.log"))
    finally:
        holder.kill()  # dies without a chance to clean up: the kernel lets the lock go
        holder.wait()
    assert (tmp_path / "results/.sweep.lock").read_text() == str(holder.pid)  # what is left is a file, not a lock
    r = subprocess.run(take, capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout == "took it\n", r.stderr


def test_exception_in_the_runner_is_a_failed_run(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results/CartPole-v1").write_text("a file where the env's folder should be")
    r = sweep(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1", "2", "--workers", "1")
    assert r.returncode == 1 and "2 run(s) failed:" in r.stdout
    assert (
        "  CartPole-v1__ppo__seed1 (runner error: " in r.stdout
        and "  CartPole-v1__ppo__seed2 (runner error: " in r.stdout
    )


@pytest.mark.parametrize(
    "old,new,words",
    [
        (
            "[CartPole-v1.ppo_capo]\nnum_envs = 4\nnum_steps = 128",
            "[CartPole-v1.ppo_capo]\nnum_envs = 4\nnum_step = 128",
            "[CartPole-v1.ppo_capo] num_step is not a setting of capo_discrete.py",
        ),
        (
            "total_timesteps = 500_000\nbudget = \"CleanRL's ppo.py",
            "budget = \"CleanRL's ppo.py",
            "[CartPole-v1] needs total_timesteps, a positive integer (got None).",
        ),
        (
            "[CartPole-v1.a2c]\nnum_envs = 8",
            '[CartPole-v1.a2c]\nnum_envs = "8"',
            "[CartPole-v1.a2c] num_envs = '8' does not fit a2c.py's --num-envs (int).",
        ),
        (
            "[CartPole-v1.capo]   # empty: the script defaults (Table 1)",
            '[CartPole-v1.capo]\nomega_source = "mean"',
            "[CartPole-v1.capo] omega_source = 'mean' does not fit capo_discrete.py's --omega-source",
        ),
        (
            "[CartPole-v1.ppo]    # empty: the script defaults (lambda 0.95, clip 0.2)",
            "[CartPole-v1.ppo]\nseed = 3",
            "[CartPole-v1.ppo] seed is set by the runner, not by a presets table.",
        ),
        ("[CartPole-v1.all]\ngamma = 0.99", "[CartPole-v1.al]\ngamma = 0.99", "[CartPole-v1] has an unknown key al;"),
        (
            "[CartPole-v1.all]\ngamma = 0.99",
            "all = 3",
            "[CartPole-v1] all must be a table ([CartPole-v1.all]), not int.",
        ),
    ],
)
def test_presets_are_validated_before_anything_runs(tmp_path, old, new, words):
    r = sweep(
        tmp_path,
        *TINY,
        "--algos",
        "capo",
        "ppo",
        "a2c",
        "--seeds",
        "1",
        "--presets",
        str(presets_copy(tmp_path, old, new)),
        "--dry-run",
    )
    assert r.returncode == 1 and words in r.stderr and r.stderr.startswith("error: ") and "Traceback" not in r.stderr
    assert not (tmp_path / "results").exists()


def test_non_table_entry_is_one_sentence(tmp_path):
    path = tmp_path / "presets.toml"
    path.write_text("CartPole-v1 = 3\n")
    r = sweep(tmp_path, *TINY, "--presets", str(path), "--dry-run")
    assert r.returncode == 1 and r.stderr == f"error: {path} [CartPole-v1] must be a table, not int.\n"


def test_arms_compose_switches_and_refuse_unknown_ones(tmp_path):
    r = sweep(
        tmp_path, "--envs", "CartPole-v1", "--seeds", "1", "--algos", "ppo+ref", "capo-batch-mean+term", "--dry-run"
    )
    lines = commands(r)
    assert "--truncation terminal --clip-vloss --vf-coef 0.25 --norm-adv-scope minibatch --num-threads" in lines[0]
    assert "ppo_discrete.py" in lines[0] and "--run-name CartPole-v1__ppo+ref__seed1" in lines[0]
    assert (
        "capo_discrete.py" in lines[1] and "--omega-source batch-mean --truncation terminal --num-threads" in lines[1]
    )
    r = sweep(tmp_path, "--envs", "CartPole-v1", "--seeds", "1", "--algos", "ppo+lam85", "ppo+lam97+ref", "--dry-run")
    lines = commands(r)
    assert "--num-steps 128 --gae-lambda 0.85 --num-threads" in lines[0]  # PPO's 0.95 replaced, nothing else changed
    assert (
        "--gae-lambda 0.97 --truncation terminal --clip-vloss --vf-coef 0.25 --norm-adv-scope minibatch --num-threads"
        in lines[1]
    )
    for arm, words in [
        ("ppo+vcilp", "--algos ppo+vcilp: +vcilp is not one of +term, +vclip, +mbnorm, +ref, +lam85, +lam97."),
        ("a2c+term", "--algos a2c+term: the +switches change PPO and CAPO only."),
        (
            "capo+lam85",
            "--algos capo+lam85: +lam85 sets the single GAE lambda, which capo does not use (it fuses "
            "lambda_s and lambda_l); it applies to ppo and capo-clip-only.",
        ),
        (
            "capo-shuffled+ref+lam97",
            "--algos capo-shuffled+ref+lam97: +lam97 sets the single GAE lambda, which "
            "capo-shuffled does not use (it fuses lambda_s and lambda_l); it applies to ppo and capo-clip-only.",
        ),
    ]:
        r = sweep(tmp_path, "--envs", "CartPole-v1", "--algos", arm, "--dry-run")
        assert r.returncode == 1 and r.stderr == f"error: {words}\n"


def test_import_runs_stores_a_tensorboard_run_under_an_arm(tmp_path):
    m = __import__("ppo_discrete")
    # an empty value, as CleanRL's hf_entity
    m.main(m.Args(total_timesteps=1024, seed=4, run_dir=str(tmp_path / "tb"), run_name="ext", wandb_project_name=""))
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts/import_runs.py"),
            str(tmp_path / "tb/ext"),
            "--arm",
            "cleanrl-ppo",
            "--source",
            "a test",
            "--commit",
            "abc",
            "--results-dir",
            str(tmp_path / "results"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "results/CartPole-v1/cleanrl-ppo/seed4.json").read_text())
    events = [(s, v) for s, v in __import__("conftest").read_scalars(tmp_path / "tb/ext")["charts/episodic_return"]]
    assert [tuple(x) for x in data["returns"]] == [(s, round(v, 3)) for s, v in events]
    assert data["meta"]["args"]["num_steps"] == 128 and data["meta"]["args"]["norm_adv_scope"] == "batch"
    assert data["meta"]["args"]["wandb_project_name"] == ""
    assert data["meta"]["external"] == {"source": "a test", "run": "ext"} and data["meta"]["git_commit"] == "abc"
    report_store.read_result(tmp_path / "results/CartPole-v1/cleanrl-ppo/seed4.json")  # a valid record for the report
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/import_runs.py"), str(tmp_path), "--arm", "x", "--source", "y"],
        capture_output=True,
        text=True,
    )
    assert (
        r.returncode == 1
        and r.stderr
        == f"error: {tmp_path} has no hyperparameters text; it was not written by CleanRL or these scripts.\n"
    )


def test_no_run_starts_once_the_sweep_is_stopping(tmp_path, monkeypatch):
    """The SIGTERM race: a worker that reaches the start of its next run after the stop must not start it."""
    import benchmark_plan

    import benchmark

    args = benchmark.Args(
        envs=("CartPole-v1",),
        algos=("ppo",),
        seeds=(1,),
        total_timesteps=1024,
        results_dir=tmp_path / "results",
        run_dir=tmp_path / "runs",
    )
    run = benchmark_plan.build_grid(args)[0]
    started = []
    monkeypatch.setattr(benchmark.subprocess, "Popen", lambda *a, **k: started.append(a))
    monkeypatch.setattr(benchmark, "STOPPING", benchmark.threading.Event())
    benchmark.STOPPING.set()
    assert benchmark.execute((run,), args) == ((run,), {run: "not started"}, tmp_path / "runs" / f"{run.name}.log")
    assert started == [] and not (tmp_path / "results").exists()


def test_summarize_runs_averages_other_scalars_over_the_final_stage(tmp_path):
    from conftest import read_scalars

    m = __import__("ppo_discrete")
    m.main(m.Args(total_timesteps=2048, num_envs=2, num_steps=128, run_dir=str(tmp_path), run_name="s"))
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/summarize_runs.py"), str(tmp_path / "s"), "--scalars", "losses/grad_norm"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    norms = read_scalars(tmp_path / "s")["losses/grad_norm"]  # steps 256, 512, ..., 2048: the last 30% is after 1433.6
    expected = np.mean([v for step, v in norms if step > 0.7 * 2048])
    assert len([s for s, _ in norms if s > 0.7 * 2048]) == 3
    assert float(r.stdout.splitlines()[1].split()[-1]) == pytest.approx(expected, rel=1e-3)
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/summarize_runs.py"), str(tmp_path / "s"), "--scalars", "losses/nope"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and r.stderr == f"error: {tmp_path / 's'} has no scalar losses/nope (--scalars).\n"
