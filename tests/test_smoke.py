"""Smoke tests: each script runs a few iterations on each paper environment of its kind (a2c on all six) and writes its
scalars. They prove the scripts run end to end from the command line; the numbers are checked elsewhere."""

import math
import subprocess
import sys

import pytest
from conftest import CONTINUOUS_ENVS, DISCRETE_ENVS, read_scalars

CASES = [(s, e) for s in ("capo_discrete", "ppo_discrete") for e in DISCRETE_ENVS] + [
    (s, e) for s in ("capo_continuous", "ppo_continuous") for e in CONTINUOUS_ENVS
]


@pytest.mark.parametrize("name,env_id", CASES)
def test_smoke_two_iterations(name, env_id, tmp_path):
    flags = [
        "--env-id",
        env_id,
        "--total-timesteps",
        "256",
        "--num-envs",
        "2",
        "--num-steps",
        "64",
        "--num-minibatches",
        "2",
        "--update-epochs",
        "1",
        "--run-dir",
        str(tmp_path),
        "--run-name",
        "smoke",
    ]
    result = subprocess.run([sys.executable, f"{name}.py", *flags], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "256/256 steps" in result.stdout
    scalars = read_scalars(tmp_path / "smoke")
    assert [step for step, _ in scalars["losses/value_loss"]] == [128, 256]
    assert all(math.isfinite(v) for _, v in scalars["losses/policy_loss"])
    if name.startswith("capo"):
        assert all(0 <= v <= 1 for _, v in scalars["capo/omega_mean"])


@pytest.mark.parametrize("env_id", DISCRETE_ENVS + CONTINUOUS_ENVS)
def test_smoke_a2c_each_paper_env(env_id, tmp_path):
    """Smoke test: a few hundred steps from the command line on each paper environment; scalars written."""
    flags = [
        "--env-id",
        env_id,
        "--total-timesteps",
        "200",
        "--num-envs",
        "4",
        "--run-dir",
        str(tmp_path),
        "--run-name",
        "smoke",
    ]
    result = subprocess.run([sys.executable, "a2c.py", *flags], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    values = read_scalars(tmp_path / "smoke")["losses/value_loss"]
    assert len(values) == 10 and all(math.isfinite(v) for _, v in values)
