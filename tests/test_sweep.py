"""The sweep runner, scripts/benchmark.py: tiny real sweeps, kill-and-resume, seeds packed into processes, failures,
arms and presets, the settings-checked store and its code hashes, the lock, the final evaluation, wall-time estimates."""

import ast
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import evaluate  # noqa: E402
import report  # noqa: E402
from conftest import TINY, read_scalars, run_benchmark  # noqa: E402

import benchmark  # noqa: E402
from sweep import estimate as benchmark_estimate  # noqa: E402
from sweep import plan as benchmark_plan  # noqa: E402
from sweep import store as benchmark_store  # noqa: E402
from training import code_hash  # noqa: E402


def tiny_args(tmp_path, **kw) -> benchmark.Args:
    return benchmark.Args(
        **{
            **dict(
                envs=("CartPole-v1",),
                algos=("ppo",),
                seeds=(1,),
                total_timesteps=1024,
                workers=1,
                results_dir=tmp_path / "results",
                run_dir=tmp_path / "runs",
            ),
            **kw,
        }
    )


# --- 1. the store follows the code, not its bytes -----------------------------------------------------------
def test_normalised_code_ignores_comments_docstrings_and_the_order_of_definitions():
    a = 'X = 1\n\n\ndef b():\n    """Doc."""\n    return 1\n\n\nclass A:\n    """Doc."""\n    k: int = 1\n    """help of k"""\n\n\ndef a():\n    return 2\n'
    b = '"""A module."""\n# a comment\nX = 1\n\n\ndef a():\n    return 2  # two\n\n\ndef b():\n    """Other words."""\n    return 1\n\n\nclass A:\n    k: int = 1\n'
    assert code_hash.normalised_code(a) == code_hash.normalised_code(b)
    assert code_hash.normalised_code(a) != code_hash.normalised_code(a.replace("return 2", "return 3"))
    assert code_hash.normalised_code(a) != code_hash.normalised_code(a.replace("X = 1", "X = 2"))
    # statements keep their order
    assert code_hash.normalised_code("X = 1\nY = X\n") != code_hash.normalised_code("Y = X\nX = 1\n")


def code_tree(tmp_path) -> Path:
    """A copy of the scripts, the runner and its presets: the runner's ROOT is the copy."""
    root = tmp_path / "code"
    (root / "scripts").mkdir(parents=True)
    for name in (
        "capo_discrete.py",
        "capo_continuous.py",
        "ppo_discrete.py",
        "ppo_continuous.py",
        "a2c.py",
        "machinery.py",
        "harness.py",
    ):
        shutil.copy(ROOT / name, root / name)
    for name in ("benchmark.py", "evaluate.py", "presets.toml"):
        shutil.copy(ROOT / "scripts" / name, root / "scripts" / name)
    for package in ("sweep", "training"):
        shutil.copytree(
            ROOT / "scripts" / package, root / "scripts" / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    return root


def swap_two_functions(source: str) -> str:
    """The source with its first two adjacent top-level functions swapped (decorators and all)."""
    body, lines = ast.parse(source).body, source.splitlines(keepends=True)
    for f, g in zip(body, body[1:]):
        if isinstance(f, ast.FunctionDef) and isinstance(g, ast.FunctionDef):
            span = lambda n: (min([n.lineno, *(d.lineno for d in n.decorator_list)]) - 1, n.end_lineno)  # noqa: E731
            (f0, f1), (g0, g1) = span(f), span(g)
            return "".join(lines[:f0] + lines[g0:g1] + lines[f1:g0] + lines[f0:f1] + lines[g1:])
    raise AssertionError("no two adjacent top-level functions")


def test_a_comment_or_a_reordering_keeps_results_current_a_changed_default_makes_them_stale(tmp_path):
    root = code_tree(tmp_path)
    runner, script = root / "scripts" / "benchmark.py", root / "ppo_discrete.py"
    flags = [*TINY, "--algos", "ppo", "--seeds", "1"]
    r = run_benchmark(tmp_path, *flags, runner=runner)
    assert r.returncode == 0, r.stdout + r.stderr
    meta = json.loads((tmp_path / "results/CartPole-v1/ppo/seed1.json").read_text())["meta"]
    source = script.read_text()
    edited = swap_two_functions("# a comment the code does not see\n" + source)
    script.write_text(edited)
    assert code_hash.normalised_code(edited) == code_hash.normalised_code(source) and edited != source
    r = run_benchmark(tmp_path, *flags, "--dry-run", runner=runner)
    assert r.returncode == 0 and "1 runs, 1 already finished, 0 stale, 0 to do" in r.stdout, r.stdout + r.stderr
    old = re.search(r"ent_coef: float = ([0-9.e-]+)", source).group(1)
    new = repr(float(old) * 2)
    script.write_text(edited.replace(f"ent_coef: float = {old}", f"ent_coef: float = {new}", 1))
    r = run_benchmark(tmp_path, *flags, "--dry-run", runner=runner)
    assert (
        r.returncode == 1
        and (
            f"CartPole-v1__ppo__seed1: settings differ: ent_coef {float(old)!r} -> {float(new)!r}; "
            "made by another version of ppo_discrete.py (its code differs; scripts/rekey.py"
        )
        in r.stderr
    ), r.stderr
    # refused: nothing touched
    assert json.loads((tmp_path / "results/CartPole-v1/ppo/seed1.json").read_text())["meta"] == meta
    script.write_text(source)  # the script as it was; one token of the module it imports changes: the run is stale too
    machinery = (root / "machinery.py").read_text()
    (root / "machinery.py").write_text(
        machinery.replace("np.minimum(np.maximum(x, -10.0), 10.0)", "np.minimum(np.maximum(x, -10.0), 10.5)", 1)
    )
    r = run_benchmark(tmp_path, *flags, "--dry-run", runner=runner)
    assert (
        r.returncode == 1
        and "CartPole-v1__ppo__seed1: made by another version of ppo_discrete.py (its code differs" in r.stderr
    ), r.stderr


# --- 3. a checkpoint is removed only when it is not this group's ------------------------------------------------
def test_checkpoint_is_removed_only_on_a_mismatch_and_kept_on_an_unexpected_error(tmp_path, monkeypatch):
    args = tiny_args(tmp_path)
    group = tuple(benchmark_plan.build_grid(args))
    made = [benchmark_store.fingerprint(run) for run in group]
    folder = tmp_path / "runs" / group[0].name
    folder.mkdir(parents=True)
    checkpoint, started = folder / "checkpoint.pt", folder / "process.json"
    ours = json.dumps({"seeds": [1], "made": made})
    for record, kept in [
        (ours, True),
        (json.dumps({"seeds": [1], "made": made, "attempts_s": [12.5]}), True),  # an attempt was stopped after it
        ("[1]", False),
        (json.dumps({"seeds": [1, 2], "made": made}), False),
        ("{not json", False),
        (b"\xff\xfe", False),
        (None, False),
    ]:
        torch.save({"global_step": 512}, checkpoint)
        started.unlink(missing_ok=True)
        if isinstance(record, bytes):
            started.write_bytes(record)
        elif record is not None:
            started.write_text(record)
        assert benchmark.checkpoint_step(group, made, args) == (512 if kept else None) and checkpoint.exists() == kept

    torch.save({"global_step": 512}, checkpoint)
    started.write_text(ours)
    monkeypatch.setattr(torch, "load", lambda *a, **k: (_ for _ in ()).throw(OSError("a disk hiccup")))
    with pytest.raises(
        RuntimeError,
        match=r"was written by this group's process but cannot be read \(OSError: a disk hiccup\); it is kept",
    ):
        benchmark.checkpoint_step(group, made, args)
    assert checkpoint.exists()
    monkeypatch.setattr(
        started.__class__, "read_text", lambda self, *a, **k: (_ for _ in ()).throw(PermissionError("no"))
    )
    with pytest.raises(PermissionError):  # an unexpected error reading the record: raised, and nothing removed
        benchmark.checkpoint_step(group, made, args)
    assert checkpoint.exists()


# --- 5. one seed's failure is not its process's ------------------------------------------------------------
STUB = """
import argparse, json, os, sys
from torch.utils.tensorboard import SummaryWriter
p = argparse.ArgumentParser()
p.add_argument("--seed", type=int); p.add_argument("--num-seeds", type=int, default=1); p.add_argument("--run-dir"); p.add_argument("--run-name")
p.add_argument("--fail", type=int, nargs="*", default=[]); p.add_argument("--exit", type=int, default=None)
a, _ = p.parse_known_args()
seeds = [a.seed + k for k in range(a.num_seeds)]
names = [a.run_name.replace("{seed}", str(s)) for s in seeds]
if any(os.path.exists(os.path.join(a.run_dir, n, "failed.json")) for n in names):
    sys.exit("a failed.json of an earlier attempt is still there")
for s, n in zip(seeds, names):
    w = SummaryWriter(os.path.join(a.run_dir, n))
    w.add_scalar("charts/episodic_return", 10.0 * s, 512)
    w.add_scalar("charts/SPS", 1000, 512)
    w.close()
    if s in a.fail:
        with open(os.path.join(a.run_dir, n, "failed.json"), "w") as f:
            json.dump({"seed": s, "iteration": 3, "global_step": 1536, "reason": "the loss became non-finite"}, f)
sys.exit(a.exit if a.exit is not None else 3 if set(a.fail) & set(seeds) else 0)
"""


def test_a_failed_seed_loses_only_itself_and_a_restart_trains_only_it(tmp_path, monkeypatch, capsys):
    stub = tmp_path / "stub.py"
    stub.write_text(STUB)
    extra: list[str] = []
    real_command = benchmark.command
    monkeypatch.setattr(
        benchmark,
        "command",
        lambda group, args, resume=False: [sys.executable, str(stub), *real_command(group, args, resume)[2:], *extra],
    )
    monkeypatch.setattr(
        benchmark,
        "evaluate_model",
        lambda path, env_seed, episodes=10: {"episodes": episodes, "env_seed": env_seed, "model": str(path)},
    )
    monkeypatch.setattr(benchmark.signal, "signal", lambda *a: None)  # main's SIGTERM handler would outlive the test
    res, runs = tmp_path / "results", tmp_path / "runs"
    args = tiny_args(tmp_path, seeds=(1, 2, 3), seeds_per_process=2)  # processes of seeds 1-2 and 3

    extra[:] = ["--fail", "2"]
    with pytest.raises(SystemExit) as exit:
        benchmark.main(args)
    out = capsys.readouterr().out
    assert exit.value.code == 1
    assert sorted(p.name for p in res.rglob("*.json")) == ["seed1.json", "seed3.json"]
    assert (
        f"1 run(s) failed:\n  CartPole-v1__ppo__seed2 (seed 2 failed at step 1536 (iteration 3): the loss became non-finite): "
        f"{runs / 'CartPole-v1__ppo__seed1-2.log'}\n"
    ) in out
    assert "CartPole-v1__ppo__seed1: ok" in out and "CartPole-v1__ppo__seed3: ok" in out
    assert re.search(r"progress: 2/3 runs done, \d+ s elapsed, ETA \d+ s\n", out) and re.search(
        r"progress: 3/3 runs done, \d+ s elapsed, ETA 0 s\n", out
    )
    first = json.loads((res / "CartPole-v1/ppo/seed1.json").read_text())
    assert first["returns"] == [[512, 10.0]] and first["meta"]["process"]["failed_seeds"] == [2]
    assert first["evaluation"] == {
        "episodes": 10,
        "env_seed": benchmark_store.EVAL_SEED_OFFSET + 1,
        "model": str(runs / "CartPole-v1__ppo__seed1/ppo_discrete.pt"),
    }
    assert "--save-model" in first["meta"]["command"]
    assert (
        not (runs / "CartPole-v1__ppo__seed1/checkpoint.pt").exists()
        and (runs / "CartPole-v1__ppo__seed2/failed.json").exists()
    )

    mtime = (res / "CartPole-v1/ppo/seed1.json").stat().st_mtime_ns
    extra[:] = []  # the stub refuses to run while a failed.json of its seeds is left: a fresh start must clear it
    benchmark.main(args)
    out = capsys.readouterr().out
    assert (
        "3 runs, 2 already finished, 0 stale, 1 to do in 1 process(es)" in out and "CartPole-v1__ppo__seed2: ok" in out
    )
    assert json.loads((res / "CartPole-v1/ppo/seed2.json").read_text())["meta"]["process"]["seeds"] == [2]
    assert (res / "CartPole-v1/ppo/seed1.json").stat().st_mtime_ns == mtime and not (
        runs / "CartPole-v1__ppo__seed2/failed.json"
    ).exists()

    extra[:] = ["--exit", "3"]  # "a seed failed", but none says so: the whole process failed
    with pytest.raises(SystemExit):
        benchmark.main(tiny_args(tmp_path, seeds=(4, 5)))
    out = capsys.readouterr().out
    assert "2 run(s) failed:\n  CartPole-v1__ppo__seed4 (exit 3, but no seed wrote its failed.json): " in out
    assert not (res / "CartPole-v1/ppo/seed4.json").exists() and not (res / "CartPole-v1/ppo/seed5.json").exists()


# --- 6. each run's final policy, evaluated ---------------------------------------------------------------
def test_result_records_a_deterministic_evaluation_that_evaluate_py_reproduces(tmp_path):
    r = run_benchmark(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    data = json.loads((tmp_path / "results/CartPole-v1/ppo/seed1.json").read_text())
    ev = data["evaluation"]
    assert (
        ev["episodes"] == benchmark_store.EVAL_EPISODES == 10
        and len(ev["returns"]) == 10
        and ev["deterministic"] is True
    )
    assert ev["mean"] == pytest.approx(np.mean(ev["returns"])) and ev["std"] == pytest.approx(np.std(ev["returns"]))
    # CartPole's shortest episode is 8+ steps
    assert ev["env_seed"] == benchmark_store.EVAL_SEED_OFFSET + 1 and all(r >= 8 for r in ev["returns"])
    assert "evaluation" not in data["meta"] and "episodes" not in data["meta"]["args"]  # not a setting of the run
    model = tmp_path / "runs/CartPole-v1__ppo__seed1/ppo_discrete.pt"
    again = evaluate.main(evaluate.Args(model=model, episodes=10, seed=ev["env_seed"]))
    assert again["returns"] == ev["returns"] and again["mean_return"] == ev["mean"]


# --- 7. wall time, said before ------------------------------------------------------------------------------
def store_result(results_dir, env_id, algo, seed, sps, seeds=None, external=False):
    path = results_dir / env_id / algo / f"seed{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "sps": sps,
        **({"process": {"seeds": seeds}} if seeds else {}),
        **({"external": {"source": "x"}} if external else {}),
    }
    path.write_text(json.dumps({"returns": [], "meta": meta}))


def test_wall_time_estimate_by_hand(tmp_path):
    res, bench = tmp_path / "results", tmp_path / "benchmark"
    store_result(res, "CartPole-v1", "ppo", 1, 1000.0, seeds=[1, 2])  # per-seed speeds at 2 seeds a process: mean 1500
    store_result(res, "CartPole-v1", "ppo", 2, 2000.0, seeds=[1, 2])
    store_result(res, "CartPole-v1", "ppo", 3, 3000.0)  # alone in its process
    store_result(res, "CartPole-v1", "ppo", 4, 1.0, external=True)  # imported: not this runner's speed
    bench.mkdir()
    # 400 a seed
    (bench / "throughput_seeds.json").write_text(
        json.dumps(
            [
                {
                    "env": "Acrobot-v1",
                    "script": "capo_discrete.py",
                    "backend": "gymnasium",
                    "num_seeds": 2,
                    "train_sps": 800,
                },
                # packing gains (a process's speed over one seed's): at 5 seeds the median of 2.0, 3.0, 4.0 is 3.0
                *(
                    {
                        "env": "CartPole-v1",
                        "script": "x.py",
                        "backend": "gymnasium",
                        "num_seeds": 5,
                        "train_sps": 1,
                        "over_one_seed": g,
                    }
                    for g in (2.0, 4.0, 3.0)
                ),
                {
                    "env": "Acrobot-v1",
                    "script": "capo_discrete.py",
                    "backend": "envpool",
                    "num_seeds": 2,
                    "train_sps": 10,
                },
            ]
        )
    )
    (bench / "throughput.json").write_text(
        json.dumps([{"env": "LunarLander-v3", "script": "capo_discrete.py", "backend": "gymnasium", "train_sps": 500}])
    )

    def group(env_id, algo, seeds, steps):
        return tuple(
            benchmark_plan.Run(
                env_id,
                algo,
                s,
                benchmark_plan.script_for(algo, env_id),
                ("--total-timesteps", str(steps), "--gamma", "0.99"),
            )
            for s in seeds
        )

    groups = [
        group("CartPole-v1", "ppo", (1, 2), 60_000),  # 60000 / 1500 = 40 s, measured
        group("CartPole-v1", "ppo", (5,), 60_000),  # 60000 / 3000 = 20 s, measured
        group("Acrobot-v1", "capo", (1, 2), 40_000),  # 40000 / 400 = 100 s, from throughput_seeds.json
        # throughput.json's single seed, 500, scaled to 3 seeds: gain 1 + (3 - 1) x 2/4 = 2 shared by 3, so
        # 500 x 2/3 a seed and 30000 / (1000/3) = 90 s
        group("LunarLander-v3", "capo", (1, 2, 3), 30_000),
        group("MountainCarContinuous-v0", "ppo", (1,), 10_000),
    ]  # no speed anywhere
    est = benchmark_estimate.wall_estimate(groups, res, workers=2, throughput_dir=bench)
    # in order on 2 slots: 40 | 20, then 100 takes the slot free at 20 (ends 120), 90 the one free at 40 (ends 130)
    assert est["total"] == pytest.approx(130.0)
    # each alone
    assert est["envs"] == pytest.approx({"CartPole-v1": 40.0, "Acrobot-v1": 100.0, "LunarLander-v3": 90.0})
    assert est["fallbacks"] == [
        (groups[2], "benchmark/throughput_seeds.json"),
        (groups[3], "benchmark/throughput.json at 1 seed(s) per process, x 0.67 for 3"),
    ]
    # beyond the largest size measured the gain is held: 7 seeds share 3.0
    assert benchmark_estimate.per_seed_factor(7, benchmark_estimate.packing_gains(bench)) == pytest.approx(3 / 7)
    assert est["unknown"] == [groups[4]]


def test_a_lambda_arm_is_estimated_from_its_arm_without_the_switch(tmp_path):
    res = tmp_path / "results"
    store_result(res, "Acrobot-v1", "ppo+ref", 1, 500.0, seeds=[1, 2])
    store_result(res, "Acrobot-v1", "ppo", 1, 4000.0, seeds=[1, 2])  # another setting: not the same work
    runs = [
        benchmark_plan.Run("Acrobot-v1", "ppo+lam97+ref", s, "ppo_discrete.py", ("--total-timesteps", "50000"))
        for s in (1, 2)
    ]
    assert benchmark_estimate.group_seconds([tuple(runs)], res, tmp_path) == [
        (100.0, "the store's ppo+ref")
    ]  # 50000 / 500
    # its own runs come first, and are no fallback
    store_result(res, "Acrobot-v1", "ppo+lam97+ref", 3, 250.0, seeds=[1, 2])
    assert benchmark_estimate.group_seconds([tuple(runs)], res, tmp_path) == [(200.0, None)]


def test_a_capo_ablation_is_estimated_from_capo_with_the_same_switches(tmp_path):
    res = tmp_path / "results"
    store_result(res, "Hopper-v4", "capo+ref", 1, 400.0)
    store_result(res, "Hopper-v4", "capo", 1, 4000.0)  # without +ref: another setting, not the same work
    runs = [
        benchmark_plan.Run(
            "Hopper-v4", "capo-batch-mean+ref", 1, "capo_continuous.py", ("--total-timesteps", "1000000")
        )
    ]
    assert benchmark_estimate.group_seconds([tuple(runs)], res, tmp_path) == [(2500.0, "the store's capo+ref")]


def test_makespan_does_not_split_a_process_across_slots():
    assert benchmark_estimate.makespan([60.0, 60.0, 60.0], workers=2) == 120.0  # not 90: the third runs alone after
    assert (
        benchmark_estimate.makespan([10.0, 50.0, 30.0, 20.0], workers=2) == 60.0
    )  # 10 | 50; 30 after 10 (40); 20 after 40
    assert benchmark_estimate.makespan([45.0], workers=2) == 45.0 and benchmark_estimate.makespan([], workers=2) == 0.0


def test_dry_run_prints_the_estimate_from_the_store(tmp_path, capsys):
    # a seed outside the grid: its speed, not its record
    store_result(tmp_path / "results", "CartPole-v1", "ppo", 9, 1000.0)
    benchmark.main(
        benchmark.Args(
            envs=("CartPole-v1",),
            algos=("ppo",),
            seeds=(1, 2),
            seeds_per_process=1,
            workers=2,
            dry_run=True,
            results_dir=tmp_path / "results",
            run_dir=tmp_path / "runs",
        )
    )
    out = capsys.readouterr().out.splitlines()
    # 2 x 500k steps at 1000 a second, 2 at once
    assert out[1] == "estimated wall time at --workers 2: 8 min (CartPole-v1 8 min)"
    assert out[2].startswith(sys.executable)  # no fallback: the commands follow


def commands(r):
    """The command lines a dry run prints (after its summary and estimate)."""
    return [line for line in r.stdout.splitlines() if line.startswith(sys.executable + " ")]


def results(tmp_path):
    return sorted(
        p.relative_to(tmp_path / "results").as_posix() for p in (tmp_path / "results").rglob("*") if p.is_file()
    )


def test_tiny_sweep_end_to_end_then_resume_skips(tmp_path):
    r = run_benchmark(tmp_path, *TINY, "--algos", "capo", "ppo", "--seeds", "1", "2", "--workers", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert results(tmp_path) == [f"CartPole-v1/{a}/seed{s}.json" for a in ("capo", "ppo") for s in (1, 2)]
    data = json.loads((tmp_path / "results/CartPole-v1/capo/seed1.json").read_text())
    assert data["meta"]["args"]["lambda_s"] == 0.85 and data["meta"]["args"]["total_timesteps"] == 1024
    assert [row[0] for row in data["mechanism"]["rows"]] == [512, 1024] and data["returns"][0][0] > 0
    again = run_benchmark(tmp_path, *TINY, "--algos", "capo", "ppo", "--seeds", "1", "2")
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
    proc = run_benchmark(tmp_path, *flags, wait=False)
    first = tmp_path / "results/CartPole-v1/capo/seed1.json"
    deadline = time.time() + 120
    while not first.exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # mid-sweep: seed 2 is training now
    proc.wait(timeout=60)
    assert proc.returncode != 0
    assert results(tmp_path) == ["CartPole-v1/capo/seed1.json"]  # nothing half-written (no .tmp, no partial seed 2)
    mtime = first.stat().st_mtime_ns
    r = run_benchmark(tmp_path, *flags)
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
    began = time.time()
    proc = run_benchmark(tmp_path, *flags, wait=False)
    checkpoint = tmp_path / "runs/CartPole-v1__ppo__seed1/checkpoint.pt"
    deadline = time.time() + 120
    while not checkpoint.exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    first_attempt = time.time() - began
    assert proc.returncode != 0 and results(tmp_path) == []
    r = run_benchmark(tmp_path, *flags)
    assert r.returncode == 0, r.stdout + r.stderr
    log = (tmp_path / "runs/CartPole-v1__ppo__seed1-2.log").read_text()
    assert "resuming CartPole-v1__ppo__seed1, CartPole-v1__ppo__seed2 at step " in log
    meta = json.loads((tmp_path / "results/CartPole-v1/ppo/seed2.json").read_text())["meta"]
    assert 0 < meta["process"]["resumed_from_step"] < 20480 and meta["command"].endswith(
        "--checkpoint-every 1024 --resume"
    )
    # the stopped attempt's time is kept beside the resumed one's: one attempt, within what the test waited for it
    (stopped,) = meta["process"]["earlier_attempts_s"]
    assert 0.5 < stopped <= first_attempt, (stopped, first_attempt)
    for seed in (1, 2):  # the curve continues: every iteration's step once
        steps = [s for s, _ in read_scalars(tmp_path / f"runs/CartPole-v1__ppo__seed{seed}")["charts/learning_rate"]]
        assert steps == list(range(512, 20481, 512))
    # recorded: a later rerun of these seeds starts afresh, not from a finished checkpoint
    assert not checkpoint.exists()


def test_seeds_pack_into_processes_and_a_restart_packs_what_is_left(tmp_path):
    r = run_benchmark(
        tmp_path, *TINY, "--algos", "ppo", "--seeds", "1", "2", "3", "5", "--seeds-per-process", "2", "--dry-run"
    )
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
    r = run_benchmark(tmp_path, *flags)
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
    r = run_benchmark(tmp_path, *flags)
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
    r = run_benchmark(
        tmp_path, *TINY, "--algos", "a2c", "ppo", "--seeds", "1", "--presets", str(tmp_path / "presets.toml")
    )
    assert r.returncode == 1
    log = tmp_path / "runs" / "CartPole-v1__a2c__seed1.log"
    assert f"1 run(s) failed:\n  CartPole-v1__a2c__seed1 (exit 1): {log}" in r.stdout
    assert "--learning-rate must be positive" in log.read_text()
    assert results(tmp_path) == ["CartPole-v1/ppo/seed1.json"]


def test_ablation_arms_run_capo_with_one_switch(tmp_path):
    r = run_benchmark(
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
    r = run_benchmark(tmp_path, "--envs", "Pong-v5", "--dry-run")
    assert (
        r.returncode == 1
        and "error: --envs Pong-v5 cannot be made by gymnasium (" in r.stderr
        and "Traceback" not in r.stderr
    )
    r = run_benchmark(tmp_path, "--algos", "sac", "--dry-run")
    assert r.returncode == 1 and "--algos sac is not one of capo, ppo, a2c, capo-adv-only," in r.stderr
    for flags, says in [
        (["--seeds", "-1"], "error: --seeds -1 is outside [0, 2^32 - 1], the seeds numpy takes."),
        (
            ["--total-timesteps", "0"],
            "error: --total-timesteps must be a positive number of steps (got 0); leave it "
            "out for the presets' budgets.",
        ),
    ]:
        r = run_benchmark(tmp_path, "--envs", "CartPole-v1", *flags, "--dry-run")
        assert r.returncode == 1 and r.stderr.strip() == says, r.stderr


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
    assert run_benchmark(tmp_path, *flags).returncode == 0
    path = tmp_path / "results/CartPole-v1/ppo/seed1.json"
    meta = json.loads(path.read_text())["meta"]
    assert meta["script_sha256"] == hashlib.sha256((ROOT / "ppo_discrete.py").read_bytes()).hexdigest()
    assert len(meta["script_code_sha256"]) == 64 and meta["script_code_sha256"] != meta["script_sha256"]
    assert meta["preset"]["ppo_capo"] == {"num_envs": 4, "num_steps": 128} and meta["args"]["total_timesteps"] == 1024
    assert meta["args"]["truncation"] == "bootstrap" and meta["arm_settings"] == {}
    model = [x.split(":", 1)[1].strip() for x in Path("/proc/cpuinfo").read_text().splitlines() if "model name" in x]
    assert meta["machine"] == {
        "cpu": model[0],
        "cpu_count": os.cpu_count(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
    }
    presets_copy(
        tmp_path,
        "[CartPole-v1.ppo_capo]\nnum_envs = 4\nnum_steps = 128",
        "[CartPole-v1.ppo_capo]\nnum_envs = 4\nnum_steps = 256",
    )
    r = run_benchmark(tmp_path, *flags)
    assert r.returncode == 1 and "CartPole-v1__ppo__seed1: settings differ: num_steps 128 -> 256" in r.stderr
    assert (
        r.stderr.splitlines()[-1]
        == f"error: 1 stale run(s) in {tmp_path / 'results'}; rerun them with --rerun-stale, or use another --results-dir."
    )
    assert json.loads(path.read_text())["meta"] == meta  # refused: nothing touched
    r = run_benchmark(tmp_path, *flags, "--rerun-stale")
    assert r.returncode == 0 and "1 runs, 0 already finished, 1 stale, 1 to do" in r.stdout
    assert json.loads(path.read_text())["meta"]["args"]["num_steps"] == 256
    data = json.loads(path.read_text())
    data["meta"]["script_code_sha256"] = "0" * 64  # as if made by another version of the script
    path.write_text(json.dumps(data))
    r = run_benchmark(tmp_path, *flags, "--dry-run")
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
    r = run_benchmark(tmp_path, *flags, "--dry-run")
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
        r = run_benchmark(
            tmp_path, *TINY, "--algos", "ppo", "--seeds", "1"
        )  # a whole sweep is refused, and trains nothing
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
    r = run_benchmark(tmp_path, *TINY, "--algos", "ppo", "--seeds", "1", "2", "--workers", "1")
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
    r = run_benchmark(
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
    r = run_benchmark(tmp_path, *TINY, "--presets", str(path), "--dry-run")
    assert r.returncode == 1 and r.stderr == f"error: {path} [CartPole-v1] must be a table, not int.\n"


def test_arms_compose_switches_and_refuse_unknown_ones(tmp_path):
    r = run_benchmark(
        tmp_path, "--envs", "CartPole-v1", "--seeds", "1", "--algos", "ppo+ref", "capo-batch-mean+term", "--dry-run"
    )
    lines = commands(r)
    assert "--truncation terminal --clip-vloss --vf-coef 0.25 --norm-adv-scope minibatch --num-threads" in lines[0]
    assert "ppo_discrete.py" in lines[0] and "--run-name CartPole-v1__ppo+ref__seed1" in lines[0]
    assert (
        "capo_discrete.py" in lines[1] and "--omega-source batch-mean --truncation terminal --num-threads" in lines[1]
    )
    r = run_benchmark(
        tmp_path, "--envs", "CartPole-v1", "--seeds", "1", "--algos", "ppo+lam85", "ppo+lam97+ref", "--dry-run"
    )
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
        r = run_benchmark(tmp_path, "--envs", "CartPole-v1", "--algos", arm, "--dry-run")
        assert r.returncode == 1 and r.stderr == f"error: {words}\n"


def one_cartpole_run(tmp_path: Path) -> tuple:
    """In-process arguments for a one-seed CartPole-v1 ppo sweep into tmp_path, and its one run."""
    args = benchmark.Args(
        envs=("CartPole-v1",),
        algos=("ppo",),
        seeds=(1,),
        total_timesteps=1024,
        results_dir=tmp_path / "results",
        run_dir=tmp_path / "runs",
    )
    return args, benchmark_plan.build_grid(args)[0]


def test_no_run_starts_once_the_sweep_is_stopping(tmp_path, monkeypatch):
    """The SIGTERM race: a worker that reaches the start of its next run after the stop must not start it."""
    args, run = one_cartpole_run(tmp_path)
    started = []
    monkeypatch.setattr(benchmark, "git_commit", lambda: "abc")  # read before the run, by git: not a run started
    monkeypatch.setattr(benchmark.subprocess, "Popen", lambda *a, **k: started.append(a))
    monkeypatch.setattr(benchmark, "STOPPING", benchmark.threading.Event())
    benchmark.STOPPING.set()
    assert benchmark.execute((run,), args) == ((run,), {run: "not started"}, tmp_path / "runs" / f"{run.name}.log")
    assert started == [] and not (tmp_path / "results").exists()


def test_a_result_records_the_commit_its_process_started_from_not_the_one_checked_out_when_it_ends(
    tmp_path, monkeypatch
):
    args, run = one_cartpole_run(tmp_path)
    head, popen = ["the commit it started from"], benchmark.subprocess.Popen

    def start(*a, **k):  # the checkout moves to another commit once training has started
        head[0] = "a commit checked out while it trained"
        return popen(*a, **k)

    monkeypatch.setattr(benchmark, "git_commit", lambda: head[0])
    monkeypatch.setattr(benchmark.subprocess, "Popen", start)
    assert benchmark.execute((run,), args)[1] == {}
    meta = json.loads((tmp_path / "results/CartPole-v1/ppo/seed1.json").read_text())["meta"]
    assert meta["git_commit"] == "the commit it started from"
