"""Rollout semantics on a purpose-built env: every batch step is a real step, truncation bootstraps from the final
observation, termination does not bootstrap, both kinds of end cut GAE and the coherence window; per-env observation
statistics (CleanRL's) see the final observations."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import StubAgent, script
from gymnasium.wrappers.utils import RunningMeanStd

import machinery

# collect is the same source in every script (tests/test_math.py) and Rollout is machinery.py's: one script per action kind
KINDS = [("capo_discrete", "Discrete"), ("a2c", "Continuous")]


def collect(name, env_id, num_steps=8, num_envs=2):
    m = script(name)
    envs = m.make_envs(env_id, num_envs)
    rollout = m.Rollout(envs, seeds=[0], num_steps=num_steps, gamma=0.9, norm_obs=False, norm_reward=False)
    batch, episodes = m.collect(rollout, StubAgent(env_id.endswith("Continuous-v0")))
    return m, batch, episodes


@pytest.mark.parametrize("name,kind", KINDS)
def test_truncation_bootstraps_from_final_observation(name, kind):
    m, batch, episodes = collect(name, f"CountTrunc{kind}-v0")
    # time limit 3: observations 0,1,2 | 0,1,2 | 0,1 — no step with the terminal observation 3 and no reward-0 step
    assert batch["obs"][:, 0, 0].tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    assert batch["rewards"].eq(1).all()
    assert batch["episode_ends"][:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    assert batch["terminated"].eq(0).all()
    # V(s) = 10 s + 1: inside an episode V(s_{t+1}); at the time limit V(final obs 3) = 31, not V(reset obs 0) = 1
    assert batch["next_values"][:, 0].tolist() == [11, 21, 31, 11, 21, 31, 11, 21]
    deltas = m.td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], 0.9)
    assert deltas[2, 0].item() == pytest.approx(1 + 0.9 * 31 - 21)
    assert [(t, r, n) for _, t, r, n in episodes if t < 3] == [(2, 3.0, 3), (2, 3.0, 3)]  # both envs, raw return 3


@pytest.mark.parametrize("name,kind", KINDS)
def test_termination_does_not_bootstrap(name, kind):
    m, batch, episodes = collect(name, f"CountTerm{kind}-v0")
    assert batch["obs"][:, 1, 0].tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    assert batch["rewards"].eq(1).all()
    assert batch["terminated"][:, 1].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    assert torch.equal(batch["episode_ends"], batch["terminated"])
    deltas = m.td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], 0.9)
    assert deltas[2, 1].item() == pytest.approx(1 - 21)  # r - V(s): no bootstrap at all
    assert deltas[7, 1].item() == pytest.approx(1 + 0.9 * 21 - 11)  # rollout end: bootstrap from next_obs
    adv = m.gae(deltas, batch["episode_ends"], 0.9, 1.0)
    assert adv[2, 1].item() == pytest.approx(deltas[2, 1].item())  # the end cuts GAE
    assert len(episodes) == 4 and all(r == 3.0 and n == 3 for _, _, r, n in episodes)


@pytest.mark.parametrize("name,kind", [("capo_discrete", "Discrete"), ("capo_continuous", "Continuous")])
def test_truncation_cuts_the_coherence_window(name, kind):
    m, batch, _ = collect(name, f"CountTrunc{kind}-v0")
    deltas = torch.tensor([1.0, 1.0, 1.0, -5.0, 1.0, 1.0, 1.0, 1.0])[:, None]
    omega = m.temporal_coherence(deltas, batch["episode_ends"][:, :1], 4)
    assert omega[0, 0].item() == pytest.approx(1.0)  # the -5 of the next episode is outside t=0's window
    assert omega[1, 0].item() == pytest.approx(1.0)


@pytest.mark.parametrize("name,kind", KINDS)
def test_truncation_as_terminal_does_not_bootstrap(name, kind):
    """--truncation terminal (CleanRL, the paper's d_t): the time limit ends the episode as a termination does."""
    m = script(name)
    rollout = m.Rollout(
        m.make_envs(f"CountTrunc{kind}-v0", 2),
        seeds=[0],
        num_steps=8,
        gamma=0.9,
        norm_obs=False,
        norm_reward=False,
        bootstrap_truncation=False,
    )
    batch, episodes = m.collect(rollout, StubAgent(kind == "Continuous"))
    assert batch["terminated"][:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    assert torch.equal(batch["episode_ends"], batch["terminated"])
    deltas = m.td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], 0.9)
    assert deltas[2, 0].item() == pytest.approx(1 - 21)  # r - V(s): the final observation's value 31 is not used
    assert deltas[1, 0].item() == pytest.approx(1 + 0.9 * 21 - 11)
    assert len(episodes) == 4 and all(r == 3.0 for _, _, r, _ in episodes)


def gymnasium_normalized_stream(env_id, num_envs, steps, gamma, continuous):
    """The same action stream (all zeros) through gymnasium's own vector NormalizeObservation and NormalizeReward,
    clipped to 10 as CleanRL's TransformObservation / TransformReward do."""
    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make(env_id) for _ in range(num_envs)], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP
    )
    envs = gym.wrappers.vector.NormalizeReward(gym.wrappers.vector.NormalizeObservation(envs), gamma=gamma)
    obs, _ = envs.reset(seed=0)
    all_obs, all_rewards = [], []
    action = np.zeros((num_envs, 1), np.float32) if continuous else np.zeros(num_envs, np.int64)
    for _ in range(steps):
        all_obs.append(np.clip(obs, -10, 10))
        obs, reward, *_ = envs.step(action)
        all_rewards.append(np.clip(reward, -10, 10))
    return np.array(all_obs), np.array(all_rewards)


@pytest.mark.parametrize("name,kind", KINDS)
def test_normalisation_equals_gymnasiums_wrappers(name, kind):
    """No episode ends in these 8 steps (time limit 100), so the vector stream is the same under both autoreset modes
    and gymnasium's vector wrappers (one set of statistics for all envs, as ours) must give the same numbers."""
    m = script(name)
    rollout = m.Rollout(
        m.make_envs(f"CountLong{kind}-v0", 2), seeds=[0], num_steps=8, gamma=0.9, norm_obs=True, norm_reward=True
    )
    batch, episodes = m.collect(rollout, StubAgent(kind == "Continuous"))
    obs, rewards = gymnasium_normalized_stream(f"CountLong{kind}-v0", 2, 8, 0.9, kind == "Continuous")
    np.testing.assert_allclose(batch["obs"].numpy(), obs, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batch["rewards"].numpy(), rewards, rtol=1e-5, atol=1e-6)
    assert rewards[0, 0] == 10 and 0 < rewards[-1, 0] < 1  # the first step saturates the clip, later ones do not
    assert episodes == []


@pytest.mark.parametrize("name,kind", KINDS)
def test_reward_scaling_across_terminations_equals_gymnasiums_wrapper(name, kind):
    """Terminations every 3 steps, one env: gymnasium's single-env NormalizeReward (the wrapper CleanRL puts inside each
    env) sees exactly our stream; the logged returns stay raw."""
    m = script(name)
    rollout = m.Rollout(
        m.make_envs(f"CountTerm{kind}-v0", 1), seeds=[0], num_steps=8, gamma=0.9, norm_obs=False, norm_reward=True
    )
    batch, episodes = m.collect(rollout, StubAgent(kind == "Continuous"))
    env = gym.wrappers.NormalizeReward(gym.make(f"CountTerm{kind}-v0"), gamma=0.9)
    env.reset(seed=0)
    expected = []
    for _ in range(8):
        _, reward, term, trunc, _ = env.step(np.zeros(1, np.float32) if kind == "Continuous" else 0)
        expected.append(min(reward, 10))
        if term or trunc:
            env.reset()
    np.testing.assert_allclose(batch["rewards"][:, 0].numpy(), expected, rtol=1e-6)
    assert [r for _, _, r, _ in episodes] == [3.0, 3.0]  # raw


@pytest.mark.parametrize("name,kind", KINDS)
def test_truncation_bootstraps_from_the_normalised_final_observation(name, kind):
    """With --norm-obs the final observation is normalised by the statistics of the observations seen so far (not
    updated with it): at the time limit, next value = V(normalise(3)) with the statistics of [0, 0], [1, 1], [2, 2]."""
    m = script(name)
    rollout = m.Rollout(
        m.make_envs(f"CountTrunc{kind}-v0", 2), seeds=[0], num_steps=8, gamma=0.9, norm_obs=True, norm_reward=False
    )
    batch, _ = m.collect(rollout, StubAgent(kind == "Continuous"))
    rms = RunningMeanStd(shape=(1,))
    for x in ([0.0, 0.0], [1.0, 1.0], [2.0, 2.0]):
        rms.update(np.array(x)[:, None])
    final = (3.0 - rms.mean.item()) / np.sqrt(rms.var.item() + 1e-8)
    assert batch["next_values"][2].tolist() == pytest.approx([10 * final + 1] * 2, rel=1e-5)
    assert batch["next_values"][2, 0].item() != pytest.approx(batch["values"][3, 0].item())  # not the reset obs's value


@pytest.mark.parametrize("name", ["ppo_continuous", "capo_discrete"])
def test_norm_stats_env_keeps_one_set_per_env_that_sees_final_observations(name, tmp_path):
    """CountTerm: observations 0 (reset), 1, 2, and 3 at the termination, which resets to 0. Over 8 steps each env's
    statistics see the reset 0, the 8 next observations 1,2,0,1,2,0,1,2 and the two final 3s: 11 rows, mean 15/11;
    the shared statistics see 2 x 9 rows without the final observations, mean 9/9 (the 1e-4 prior count aside)."""
    m = script(name)
    kind = "Continuous" if name.endswith("continuous") else "Discrete"
    from conftest import StubAgent

    for stats, count, mean in (("env", 11, 15 / 11), ("run", 18, 9 / 9)):
        envs = (
            m.make_envs(f"CountTerm{kind}-v0", 2)
            if kind == "Discrete"
            else m.gym.vector.SyncVectorEnv(
                [machinery.make_env(f"CountTerm{kind}-v0") for _ in range(2)],
                autoreset_mode=m.gym.vector.AutoresetMode.SAME_STEP,
            )
        )
        rollout = m.Rollout(
            envs, seeds=[1], num_steps=8, gamma=0.99, norm_obs=True, norm_reward=False, norm_stats=stats
        )
        m.collect(rollout, StubAgent(kind == "Continuous"))
        assert rollout.obs_rms.count == pytest.approx([1e-4 + count] * (2 if stats == "env" else 1))
        assert rollout.obs_rms.mean[:, 0] == pytest.approx([mean] * (2 if stats == "env" else 1), rel=1e-4)
        saved = rollout.saved_obs_stats(0)  # one set for the saved model: both envs' pooled
        assert saved["count"] == pytest.approx(2 * (1e-4 + count) if stats == "env" else 1e-4 + count)
        assert saved["mean"].item() == pytest.approx(mean, rel=1e-4)
