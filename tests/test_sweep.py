"""The sweep runner's store and processes: code hashes that ignore comments, checkpoints kept on an unexpected error,
one failed seed of a process, the final evaluation, wall-time estimates."""

import ast
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import benchmark_estimate  # noqa: E402
import benchmark_plan  # noqa: E402
import benchmark_store  # noqa: E402
import code_hash  # noqa: E402
import evaluate  # noqa: E402

import benchmark  # noqa: E402

TINY = ["--envs", "CartPole-v1", "--total-timesteps", "1024"]


def sweep(script: Path, tmp_path, *flags):
    return subprocess.run(
        [
            sys.executable,
            str(script),
            "--results-dir",
            str(tmp_path / "results"),
            "--run-dir",
            str(tmp_path / "runs"),
            *flags,
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )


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
    ):
        shutil.copy(ROOT / name, root / name)
    for name in (
        "benchmark.py",
        "benchmark_estimate.py",
        "benchmark_plan.py",
        "benchmark_slurm.py",
        "benchmark_store.py",
        "code_hash.py",
        "evaluate.py",
        "presets.toml",
    ):
        shutil.copy(ROOT / "scripts" / name, root / "scripts" / name)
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
    r = sweep(runner, tmp_path, *flags)
    assert r.returncode == 0, r.stdout + r.stderr
    meta = json.loads((tmp_path / "results/CartPole-v1/ppo/seed1.json").read_text())["meta"]
    source = script.read_text()
    edited = swap_two_functions("# a comment the code does not see\n" + source)
    script.write_text(edited)
    assert code_hash.normalised_code(edited) == code_hash.normalised_code(source) and edited != source
    r = sweep(runner, tmp_path, *flags, "--dry-run")
    assert r.returncode == 0 and "1 runs, 1 already finished, 0 stale, 0 to do" in r.stdout, r.stdout + r.stderr
    old = re.search(r"ent_coef: float = ([0-9.e-]+)", source).group(1)
    new = repr(float(old) * 2)
    script.write_text(edited.replace(f"ent_coef: float = {old}", f"ent_coef: float = {new}", 1))
    r = sweep(runner, tmp_path, *flags, "--dry-run")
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
    r = sweep(runner, tmp_path, *flags, "--dry-run")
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
    r = sweep(ROOT / "scripts/benchmark.py", tmp_path, *TINY, "--algos", "ppo", "--seeds", "1")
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
