"""machinery.py, tested once for all five scripts: the checks every script shares, environments gymnasium refuses,
normalisation statistics updated in place, one script with the module training alone in an empty folder, and the
eager fallback where tracing is unavailable, which trains to the parameters of the traced run."""

import dataclasses
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import args_for

import harness
import machinery

ROOT = Path(__file__).resolve().parent.parent


def run_script(*argv, cwd=None):
    return subprocess.run([sys.executable, *map(str, argv)], capture_output=True, text=True, timeout=300, cwd=cwd)


def shared_args(**overrides):
    """The fields common_rules reads, at the scripts' CartPole defaults."""
    fields = dict(
        num_envs=4,
        num_steps=128,
        num_threads=1,
        num_seeds=1,
        seed=1,
        checkpoint_every=0,
        resume=False,
        run_name=None,
        capture_video=False,
        total_timesteps=500_000,
        learning_rate=2.5e-4,
        max_grad_norm=0.5,
        vf_coef=0.5,
        ent_coef=0.01,
        gamma=0.99,
    )
    return SimpleNamespace(**{**fields, **overrides})


def first_failure(args) -> str | None:
    return next((message for ok, message in machinery.common_rules(args) if not ok), None)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(seed=-1), "--seed must lie in [0, 2^32 - 1], as numpy's seeds do (got -1)."),
        (dict(seed=2**32), "--seed must lie in [0, 2^32 - 1], as numpy's seeds do (got 4294967296)."),
        (
            dict(seed=2**32 - 2, num_seeds=3),
            "--seed must lie in [0, 2^32 - 1], as numpy's seeds do (got 4294967294, and --num-seeds 3 "
            "runs up to seed 4294967296).",
        ),
        (
            dict(num_seeds=100_000),
            "--num-seeds must be at most 256 (got 100000): each seed builds its own environments and agent in "
            "this process.",
        ),
        (dict(total_timesteps=100), "--total-timesteps 100 is smaller than one batch of 512 steps."),
    ],
)
def test_the_shared_checks_name_the_flag_in_one_sentence(overrides, message):
    assert first_failure(shared_args()) is None
    assert first_failure(shared_args(**overrides)) == message
    assert (
        first_failure(shared_args(seed=2**32 - 1)) is None and first_failure(shared_args(seed=0, num_seeds=256)) is None
    )


@pytest.mark.parametrize("script", ["capo_discrete.py", "a2c.py"])
def test_a_seed_out_of_numpys_range_stops_the_script_in_one_sentence(script, tmp_path):
    r = run_script(ROOT / script, "--seed", "4294967295", "--num-seeds", "2", cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip() == (
        "error: --seed must lie in [0, 2^32 - 1], as numpy's seeds do (got 4294967295, and --num-seeds 2 "
        "runs up to seed 4294967296)."
    )


def test_an_environment_gymnasium_refuses_to_build_is_one_sentence(tmp_path):
    pytest.importorskip("mujoco")
    r = run_script(ROOT / "capo_continuous.py", "--env-id", "Pusher-v4", cwd=tmp_path)
    if r.returncode == 0:
        pytest.skip("this mujoco still runs Pusher-v4")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert (
        r.stderr.strip()
        .splitlines()[-1]
        .startswith("error: --env-id Pusher-v4 cannot be made: `Pusher-v4` is only supported on `mujoco<3`")
    )


def test_running_statistics_update_in_place_to_the_parallel_formula_and_checkpoints_copy_them():
    rms = machinery.RunningMeanStd((2,), groups=2)
    mean, var = rms.mean, rms.var
    rms.update(np.array([[1.0, 2.0], [3.0, 6.0], [10.0, 0.0], [20.0, 0.0]]))  # two rows for each group
    assert rms.mean is mean and rms.var is var  # the same arrays, updated in place
    count = 1e-4 + 2
    np.testing.assert_allclose(rms.mean, [[2.0 * 2 / count, 4.0 * 2 / count], [15.0 * 2 / count, 0.0]])
    # Chan et al.: var = (var_a n_a + var_b n_b + delta^2 n_a n_b / n) / n, with the prior (0, 1, 1e-4)
    expected = (
        1.0 * 1e-4 + np.array([[1.0, 4.0], [25.0, 0.0]]) * 2 + np.array([[4.0, 16.0], [225.0, 0.0]]) * 1e-4 * 2 / count
    ) / count
    np.testing.assert_allclose(rms.var, expected)
    rms.update(np.array([[5.0, 5.0]]), np.array([1]))  # one row to group 1 (a final observation, --norm-stats env)
    assert rms.count.tolist() == pytest.approx([count, count + 1])
    rollout = SimpleNamespace(obs_rms=rms, return_rms=None, discounted_return=np.zeros(2))
    state = machinery.Rollout.state_dict(rollout)
    saved = state["obs_rms"]["mean"].clone()
    rms.update(np.ones((2, 2)))
    assert (state["obs_rms"]["mean"] == saved).all()  # a checkpoint's statistics do not follow later updates


def test_one_script_and_the_module_train_alone_in_an_empty_folder(tmp_path):
    for name in ("ppo_discrete.py", "machinery.py", "harness.py"):
        shutil.copy(ROOT / name, tmp_path / name)
    r = run_script(tmp_path / "ppo_discrete.py", "--total-timesteps", "512", "--run-name", "alone", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "512/512 steps" in r.stdout and (tmp_path / "runs" / "alone").is_dir()
    # the tests' own is the repository's
    assert importlib.util.find_spec("machinery").origin == str(ROOT / "machinery.py")


@pytest.mark.parametrize("name", ["capo_discrete", "a2c"])
def test_eager_fallback_gives_the_parameters_of_the_recorded_run(name, tmp_path, monkeypatch, capsys):
    m, args = args_for(name, tmp_path / "traced", num_seeds=3)
    traced = m.main(args)
    assert "run eagerly" not in capsys.readouterr().out

    def no_trace(*a, **k):
        raise RuntimeError("tracing is unavailable")

    monkeypatch.setattr(torch.jit, "trace", no_trace)
    monkeypatch.setattr(harness, "NOTED_EAGER", [])
    eager = m.main(dataclasses.replace(args, run_dir=str(tmp_path / "eager")))
    assert capsys.readouterr().out.count("run eagerly") == 1  # one note, however many functions fall back
    for a, b in zip(traced, eager):
        for (key, p), q in zip(a.state_dict().items(), b.state_dict().values()):
            torch.testing.assert_close(q, p, rtol=0, atol=1e-6, msg=key)
