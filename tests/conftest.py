"""Shared helpers: the scripts as modules, small runs of them, the sweep runner run as a command, a tiny environment
with known rewards, TensorBoard readers."""

import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

CAPO = ["capo_discrete", "capo_continuous"]
PPO = ["ppo_discrete", "ppo_continuous"]
ALL = CAPO + PPO
SCRIPTS = ALL + ["a2c"]
# (script, action kind) pairs: a2c runs both kinds
KINDS = [(n, "Continuous" if n.endswith("continuous") else "Discrete") for n in ALL] + [
    ("a2c", "Discrete"),
    ("a2c", "Continuous"),
]
DISCRETE_ENVS = ["CartPole-v1", "Acrobot-v1", "LunarLander-v3"]
CONTINUOUS_ENVS = ["MountainCarContinuous-v0", "LunarLanderContinuous-v3", "BipedalWalker-v3"]
ROOT = Path(__file__).resolve().parent.parent
TINY = ["--envs", "CartPole-v1", "--total-timesteps", "1024"]  # sweep flags: one env, one short budget


# MuJoCo's tests run with the mujoco extra (CI installs it) and skip, saying why, without it
needs_mujoco = pytest.mark.skipif(
    importlib.util.find_spec("mujoco") is None, reason='needs the mujoco extra: pip install -e ".[mujoco]"'
)


# --capture-video's test runs with the video extra (moviepy) and skips, saying why, without it
needs_video = pytest.mark.skipif(
    importlib.util.find_spec("moviepy") is None, reason='needs the video extra: pip install -e ".[video]"'
)


def script(name):
    return importlib.import_module(name)


SMALL = dict(env_id="CartPole-v1", num_envs=2, num_steps=32, total_timesteps=256, num_minibatches=2, update_epochs=2)


def args_for(name, tmp_path, **overrides):
    m = script(name)
    small = dict(SMALL) if name != "a2c" else dict(env_id="CartPole-v1", num_envs=2, num_steps=5, total_timesteps=50)
    return m, m.Args(run_dir=str(tmp_path), run_name="run{seed}", **{**small, **overrides})


def run_benchmark(tmp_path, *flags, wait=True, runner=None):
    """scripts/benchmark.py (or the copy `runner`) with its store and runs under tmp_path: finished, or running."""
    cmd = [
        sys.executable,
        str(runner or ROOT / "scripts" / "benchmark.py"),
        "--results-dir",
        str(tmp_path / "results"),
        "--run-dir",
        str(tmp_path / "runs"),
        *flags,
    ]
    if not wait:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


class CountingEnv(gym.Env):
    """Observation = steps taken in this episode; reward 1 on every real step; terminates after `terminate_at` steps
    if given. An ignored autoreset step would show up as a reward of 0 or an observation equal to the episode length."""

    def __init__(self, terminate_at=None, continuous=False):
        self.terminate_at = terminate_at
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if continuous else gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t], np.float32), 1.0, self.t == self.terminate_at, False, {}


for _kind in ("Discrete", "Continuous"):
    gym.register(
        f"CountTrunc{_kind}-v0",
        entry_point=CountingEnv,
        max_episode_steps=3,
        kwargs=dict(continuous=_kind == "Continuous"),
    )
    gym.register(
        f"CountTerm{_kind}-v0",
        entry_point=CountingEnv,
        max_episode_steps=100,
        kwargs=dict(terminate_at=3, continuous=_kind == "Continuous"),
    )
    gym.register(
        f"CountLong{_kind}-v0",
        entry_point=CountingEnv,
        max_episode_steps=100,
        kwargs=dict(continuous=_kind == "Continuous"),
    )
    # every episode ends at the boundary of an 8-step rollout: a run resumed there meets environments in the state a reset gives
    gym.register(
        f"CountEight{_kind}-v0",
        entry_point=CountingEnv,
        max_episode_steps=8,
        kwargs=dict(continuous=_kind == "Continuous"),
    )


class StubAgent:
    """Acts 0 always; V(s) = 10 * obs + 1, so each value says which observation it saw."""

    def __init__(self, continuous):
        self.continuous = continuous

    def get_value(self, x, seed=None):
        return 10 * x[:, 0] + 1

    def act(self, x):
        n = x.shape[0]
        action = torch.zeros(n, 1) if self.continuous else torch.zeros(n, dtype=torch.long)
        return action, torch.zeros(n), self.get_value(x)


def read_scalars(run_dir):
    """All TensorBoard scalars under run_dir: {tag: [(step, value), ...]}."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(params=ALL)
def module(request):
    return script(request.param)


@pytest.fixture(params=CAPO)
def capo(request):
    return script(request.param)


def pytest_terminal_summary(terminalreporter):
    """Say which interpreters tests/test_code_hash.py compared the code fingerprint under (CI has what it has)."""
    import sys

    found = getattr(sys.modules.get("test_code_hash"), "INTERPRETERS", None)
    if found:
        terminalreporter.write_line(f"code fingerprint compared under Python {', '.join(sorted(found))}")
