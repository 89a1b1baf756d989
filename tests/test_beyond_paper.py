"""Beyond the paper's grid: MuJoCo locomotion through the unchanged scripts, its presets (CleanRL's
ppo_continuous_action.py), and a user's own environment swept without a presets entry."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import needs_mujoco

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import benchmark  # noqa: E402
from sweep import plan as benchmark_plan  # noqa: E402
from sweep import settings as sweep_settings  # noqa: E402
from sweep import store as benchmark_store  # noqa: E402

MUJOCO = (
    "Hopper-v4",
    "Walker2d-v4",
    "HalfCheetah-v4",
    "InvertedPendulum-v4",
    "Humanoid-v4",
    "Pusher-v5",
    "Humanoid-v5",
    "Ant-v4",
)


def python(*argv, cwd=None, timeout=600):
    return subprocess.run([sys.executable, *map(str, argv)], capture_output=True, text=True, timeout=timeout, cwd=cwd)


@needs_mujoco
@pytest.mark.parametrize("script", ["ppo_continuous.py", "capo_continuous.py"])
def test_a_mujoco_env_trains_two_iterations_and_is_evaluated(script, tmp_path):
    r = python(
        ROOT / script,
        "--env-id",
        "Hopper-v4",
        "--num-steps",
        "512",
        "--total-timesteps",
        "1024",
        "--num-minibatches",
        "4",
        "--update-epochs",
        "2",
        "--save-model",
        "--run-dir",
        tmp_path / "runs",
        "--run-name",
        "hop",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1024/1024 steps" in r.stdout  # two iterations of 512
    model = tmp_path / "runs" / "hop" / f"{script[:-3]}.pt"
    r = python(ROOT / "scripts" / "evaluate.py", "--model", model, "--episodes", "2", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    ev = json.loads(model.with_suffix(".eval.json").read_text())
    assert (
        ev["env_id"] == "Hopper-v4" and ev["episodes"] == 2 and len(ev["returns"]) == 2 and ev["deterministic"] is True
    )
    assert all(0 < length <= 1000 for length in ev["lengths"])  # Hopper-v4's time limit is 1000 steps


def test_the_mujoco_presets_are_cleanrls_continuous_ppo():
    path = ROOT / "scripts" / "presets.toml"
    presets = benchmark_plan.read_presets(path)
    benchmark_plan.validate_presets(presets, MUJOCO, path)  # every key a setting of the scripts it reaches, of its type
    grid = benchmark_plan.build_grid(benchmark.Args(envs=MUJOCO, algos=("ppo+ref", "capo+ref"), seeds=(1,)))
    assert [(r.env_id, r.script) for r in grid] == [
        (e, s) for e in MUJOCO for s in ("ppo_continuous.py", "capo_continuous.py")
    ]
    # ppo_continuous_action.py's defaults (CleanRL): its vf_coef 0.5 on a halved loss is our 0.25 on the plain one
    cleanrl = dict(
        total_timesteps=1_000_000,
        learning_rate=3e-4,
        num_envs=1,
        num_steps=2048,
        anneal_lr=True,
        gamma=0.99,
        gae_lambda=0.95,
        num_minibatches=32,
        update_epochs=10,
        norm_adv=True,
        norm_adv_scope="minibatch",
        clip_coef=0.2,
        clip_vloss=True,
        ent_coef=0.0,
        vf_coef=0.25,
        max_grad_norm=0.5,
        target_kl=None,
        norm_obs=True,
        norm_reward=True,
        norm_stats="env",
        truncation="terminal",
    )
    for run in grid:
        args = benchmark_store.full_args(run)
        assert {k: args[k] for k in cleanrl} == cleanrl, run.name
        assert benchmark.checkpoint_every(run.env_id, benchmark.Args()) == (
            100_000 if run.env_id.startswith("Humanoid") else 200_000
        )
    assert sweep_settings.MUJOCO_ENVS == MUJOCO
    capo = benchmark_store.full_args(grid[1])
    assert (capo["lambda_s"], capo["lambda_l"], capo["eps_min"], capo["eps_max"]) == (0.85, 0.97, 0.08, 0.25)


def test_an_environment_without_presets_runs_at_the_scripts_defaults_into_the_users_store(tmp_path):
    flags = ["--envs", "Pendulum-v1", "--algos", "capo", "ppo", "--seeds", "1", "2", "--total-timesteps", "4096"]
    r = python(
        ROOT / "scripts" / "benchmark.py",
        *flags,
        "--results-dir",
        tmp_path / "results",
        "--run-dir",
        tmp_path / "runs",
        "--workers",
        "1",
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (
        "note: Pendulum-v1 has no entry in" in r.stdout
        and "its runs use the scripts' defaults (capo_continuous.py, ppo_continuous.py)" in r.stdout
    )
    for arm, script in (("capo", "capo_continuous.py"), ("ppo", "ppo_continuous.py")):
        for seed in (1, 2):
            meta = json.loads((tmp_path / "results" / "Pendulum-v1" / arm / f"seed{seed}.json").read_text())["meta"]
            assert meta["script"] == script and meta["preset"] is None and meta["args"]["total_timesteps"] == 4096
            assert meta["args"]["num_steps"] == 2048 and meta["args"]["ent_coef"] == 0.01  # the scripts' defaults
    r = python(
        ROOT / "scripts" / "benchmark.py",
        *flags,
        "--results-dir",
        tmp_path / "results",
        "--run-dir",
        tmp_path / "runs",
        "--dry-run",
    )
    assert "4 runs, 4 already finished, 0 stale, 0 to do" in r.stdout, r.stdout + r.stderr


def test_an_environment_without_presets_is_kept_out_of_the_committed_store_and_a_bad_id_is_one_sentence(tmp_path):
    r = python(ROOT / "scripts" / "benchmark.py", "--envs", "Pendulum-v1", "--algos", "capo", "--dry-run")
    assert r.returncode == 1 and r.stderr.strip() == (
        f"error: --envs Pendulum-v1 has no entry in {ROOT / 'scripts' / 'presets.toml'}, and the committed store takes only the "
        "presets' environments: give --results-dir for its runs (or --presets with an entry for it)."
    )
    r = python(
        ROOT / "scripts" / "benchmark.py", "--envs", "nosuchmodule:Thing-v0", "--results-dir", tmp_path, "--dry-run"
    )
    assert r.returncode == 1 and r.stderr.startswith(
        "error: --envs nosuchmodule:Thing-v0 cannot be made by gymnasium (ModuleNotFoundError"
    )
    assert "Traceback" not in r.stderr


def test_every_mujoco_environment_has_a_published_figure_or_says_why_not():
    sys.path.insert(0, str(ROOT / "scripts"))
    from reporting import beyond as report_beyond
    from reporting import store as report_store

    published, none = set(report_beyond.CLEANRL_MUJOCO), set(report_beyond.NONE_PUBLISHED)
    assert not published & none and published | none == set(report_store.BEYOND_ENVS) == set(MUJOCO)
