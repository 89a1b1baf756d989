"""Rollout semantics on a purpose-built env: every batch step is a real step, truncation bootstraps from the final
observation, termination does not bootstrap, both kinds of end cut GAE and the coherence window."""
import pytest
import torch
from conftest import StubAgent, KINDS, script


def collect(name, env_id, num_steps=8, num_envs=2):
    m = script(name)
    envs = m.make_envs(env_id, num_envs)
    rollout = m.Rollout(envs, num_steps, 0.9, norm_obs=False, norm_reward=False, seed=0)
    batch, episodes = rollout.collect(StubAgent(env_id.endswith("Continuous-v0")))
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
    assert [(t, r, n) for t, r, n in episodes if t < 3] == [(2, 3.0, 3), (2, 3.0, 3)]  # both envs, raw return 3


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
    assert len(episodes) == 4 and all(r == 3.0 and n == 3 for _, r, n in episodes)


@pytest.mark.parametrize("name,kind", KINDS[:2])
def test_truncation_cuts_the_coherence_window(name, kind):
    m, batch, _ = collect(name, f"CountTrunc{kind}-v0")
    deltas = torch.tensor([1.0, 1.0, 1.0, -5.0, 1.0, 1.0, 1.0, 1.0])[:, None]
    omega = m.temporal_coherence(deltas, batch["episode_ends"][:, :1], 4)
    assert omega[0, 0].item() == pytest.approx(1.0)  # the -5 of the next episode is outside t=0's window
    assert omega[1, 0].item() == pytest.approx(1.0)


@pytest.mark.parametrize("name,kind", KINDS)
def test_reward_normalisation_logs_raw_returns(name, kind):
    m = script(name)
    rollout = m.Rollout(m.make_envs(f"CountTrunc{kind}-v0", 2), 8, 0.9, norm_obs=True, norm_reward=True, seed=0)
    batch, episodes = rollout.collect(StubAgent(kind == "Continuous"))
    assert not batch["rewards"].eq(1).all()  # the batch holds scaled rewards ...
    assert all(r == 3.0 for _, r, _ in episodes)  # ... the logged returns stay raw
    assert rollout.obs_rms.count > 16 and batch["obs"].abs().max() <= 10
