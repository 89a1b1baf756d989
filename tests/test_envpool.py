"""--env-backend envpool gives the same rollout semantics as gymnasium: every step is a real step, time limits
bootstrap from the final observation, returns are raw, and a resume's seeds give other start states than the first
run's. Skipped where envpool is not installed."""

import functools
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import StubAgent, script

import machinery

envpool = pytest.importorskip("envpool")
gym.register("CartPole3-v1", entry_point="gymnasium.envs.classic_control:CartPoleEnv", max_episode_steps=3)


@pytest.fixture
def short_envpool(monkeypatch):
    """envpool's CartPole-v1 with a time limit of 3 steps, as CartPole3-v1 is for gymnasium."""
    monkeypatch.setattr(envpool, "make", functools.partial(envpool.make, max_episode_steps=3))


@pytest.mark.parametrize("name", ["capo_discrete", "ppo_discrete", "a2c"])
@pytest.mark.parametrize("backend", ["gymnasium", "envpool"])
def test_same_rollout_checks_on_both_backends(name, backend, short_envpool):
    m = script(name)
    envs = m.make_envs("CartPole3-v1" if backend == "gymnasium" else "CartPole-v1", 2, backend=backend, seeds=[0])
    finals, step = [], envs.step

    def recording_step(actions):  # keep each step's final observations, to check the bootstrap value against
        out = step(actions)
        if "final_obs" in out[4]:
            finals.append(np.stack(out[4]["final_obs"][out[4]["_final_obs"]]))
        return out

    envs.step = recording_step
    batch, episodes = m.collect(
        m.Rollout(envs, seeds=[0], num_steps=8, gamma=0.9, norm_obs=False, norm_reward=False), StubAgent(False)
    )
    assert batch["rewards"].eq(1).all()  # no ignored-action (reward 0) step
    assert batch["episode_ends"][:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0, 0] and batch["terminated"].eq(0).all()
    inside = batch["episode_ends"] == 0
    assert torch.equal(batch["next_values"][:-1][inside[:-1]], batch["values"][1:][inside[:-1]])
    # at the time limit the bootstrap value is V(final obs) = 10 x + 1 of the final observation, not V(the reset obs)
    assert len(finals) == 2 and all(f.shape == (2, 4) for f in finals)
    for t, final in zip((2, 5), finals):
        assert batch["next_values"][t].tolist() == pytest.approx((10 * final[:, 0] + 1).tolist())
        assert not torch.allclose(batch["next_values"][t], batch["values"][t + 1])
    assert batch["obs"][3].abs().max() <= 0.05  # CartPole's reset state
    assert [(t, r, n) for _, t, r, n in episodes] == [(2, 3.0, 3)] * 2 + [(5, 3.0, 3)] * 2


def test_envpool_training_run_and_errors(tmp_path):
    run = [sys.executable, "capo_continuous.py", "--env-backend", "envpool", "--run-dir", str(tmp_path)]
    r = subprocess.run(
        run
        + [
            "--env-id",
            "BipedalWalker-v3",
            "--total-timesteps",
            "512",
            "--num-steps",
            "256",
            "--num-minibatches",
            "4",
            "--update-epochs",
            "1",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and "512/512 steps" in r.stdout, r.stderr
    r = subprocess.run(run + ["--capture-video"], capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr == "error: --capture-video needs --env-backend gymnasium.\n"


def test_envpool_unknown_env():
    m = script("ppo_discrete")
    with pytest.raises(SystemExit, match="--env-id CountTruncDiscrete-v0 is not provided by envpool"):
        m.make_envs("CountTruncDiscrete-v0", 1, backend="envpool")


def test_envpool_resume_starts_from_other_states_and_a_seed_gives_back_its_states():
    pytest.importorskip("envpool")
    envs = machinery.EnvpoolVecEnv("CartPole-v1", 2, [machinery.env_seeds(s, 2)[0] for s in (1, 2)])
    first = envs.reset(seed=[e for s in (1, 2) for e in machinery.env_seeds(s, 2)])[0]
    resumed = envs.reset(seed=[e for s in (1, 2) for e in machinery.env_seeds(s, 2, 1024)])[0]
    again = envs.reset(seed=[e for s in (1, 2) for e in machinery.env_seeds(s, 2)])[0]
    assert not np.array_equal(first, resumed) and np.array_equal(first, again)
    envs.close()


def test_envpool_reset_accepts_an_int_and_replays_the_same_seeds():
    pytest.importorskip("envpool")
    envs = machinery.EnvpoolVecEnv("CartPole-v1", 2, [machinery.env_seeds(1, 2)[0]])
    seeds = machinery.env_seeds(1, 2)
    a, b = envs.reset(seed=seeds)[0], envs.reset(seed=seeds)[0]
    assert np.array_equal(a, b) and envs.reset(seed=0)[0].shape == (2, 4)
    envs.close()
