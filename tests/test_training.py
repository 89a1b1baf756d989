"""Whole runs in-process: CAPO reduces to PPO, seeded runs repeat exactly, models save and load."""

import dataclasses
import json

import pytest
import torch
from conftest import read_scalars, script

SHORT = dict(total_timesteps=512, num_envs=2, num_steps=128, num_minibatches=4, update_epochs=2)
ENV = {"discrete": "CartPole-v1", "continuous": "Pendulum-v1"}


def run(name, tmp_path, **overrides):
    m = script(name)
    kind = name.split("_")[1]
    args = m.Args(env_id=ENV[kind], run_dir=str(tmp_path), run_name=overrides.pop("run_name", "run"), **SHORT)
    return m.main(dataclasses.replace(args, **overrides))[0]


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
def test_capo_with_equal_lambdas_and_clips_is_ppo(kind, tmp_path):
    """SPEC, Eq. 23-24: lambda_s = lambda_l and eps_min = eps_max make CAPO exactly PPO, whatever omega is."""
    capo = run(f"capo_{kind}", tmp_path / "capo", lambda_s=0.95, lambda_l=0.95, eps_min=0.2, eps_max=0.2)
    ppo = run(f"ppo_{kind}", tmp_path / "ppo", gae_lambda=0.95, clip_coef=0.2)
    for (key, a), b in zip(capo.state_dict().items(), ppo.state_dict().values()):
        assert torch.equal(a, b), key


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
def test_capo_defaults_differ_from_ppo(kind, tmp_path):
    """The counterpart of the test above: with Table 1's values the parameters do move apart."""
    capo = run(f"capo_{kind}", tmp_path / "capo")
    ppo = run(f"ppo_{kind}", tmp_path / "ppo")
    assert any(not torch.equal(a, b) for a, b in zip(capo.state_dict().values(), ppo.state_dict().values()))


@pytest.mark.parametrize("name", ["capo_discrete", "capo_continuous", "ppo_discrete", "ppo_continuous"])
def test_same_seed_same_logged_scalars(name, tmp_path):
    for run_name in ("a", "b", "other_seed"):
        run(name, tmp_path, run_name=run_name, seed=7 if run_name != "other_seed" else 8)
    a, b, c = (read_scalars(tmp_path / r) for r in ("a", "b", "other_seed"))
    a.pop("charts/SPS"), b.pop("charts/SPS"), c.pop("charts/SPS")  # wall-clock speed is the one thing allowed to differ
    assert a == b
    assert a["losses/value_loss"] != c["losses/value_loss"]
    if name.startswith("capo"):
        assert {"capo/omega_mean", "capo/omega_std", "capo/eps_mean"} <= a.keys()
        assert all(0.08 <= v <= 0.25 for _, v in a["capo/eps_mean"])


@pytest.mark.parametrize("name", ["capo_discrete", "capo_continuous", "ppo_discrete", "ppo_continuous"])
def test_save_and_load_round_trip(name, tmp_path):
    m = script(name)
    agent = run(name, tmp_path, save_model=True)
    saved = torch.load(tmp_path / "run" / f"{name}.pt", weights_only=True)
    obs_dim = agent.critic[0].in_features
    action_dim = agent.actor_logstd.shape[1] if hasattr(agent, "actor_logstd") else agent.actor[-1].out_features
    loaded = m.Agent(obs_dim, action_dim)
    loaded.load_state_dict(saved["model"])
    x = torch.randn(16, obs_dim)
    assert torch.equal(loaded.get_value(x), agent.get_value(x))
    if name.endswith("continuous"):
        assert torch.equal(loaded.actor_mean(x), agent.actor_mean(x))
        assert saved["obs_rms"]["mean"].shape == (obs_dim,) and saved["obs_rms"]["count"] > 512
    else:
        assert torch.equal(loaded.actor(x), agent.actor(x)) and saved["obs_rms"] is None
    assert saved["env_id"] == ENV[name.split("_")[1]] and saved["args"]["total_timesteps"] == 512


def test_non_finite_loss_stops_with_iteration(tmp_path, monkeypatch, capsys):
    m = script("capo_discrete")
    collect = m.collect

    def nan_rewards(self, agent):  # a broken environment: every reward NaN
        batch, episodes = collect(self, agent)
        return dict(batch, rewards=torch.full_like(batch["rewards"], float("nan"))), episodes

    monkeypatch.setattr(m, "collect", nan_rewards)
    with pytest.raises(SystemExit) as stop:
        run("capo_discrete", tmp_path)
    assert stop.value.code == 3  # a seed failed
    assert "the loss became non-finite at iteration 1 (step" in capsys.readouterr().err
    [failed] = [json.loads(p.read_text()) for p in tmp_path.rglob("failed.json")]
    assert failed["seed"] == 1 and failed["iteration"] == 1 and failed["reason"] == "the loss became non-finite"
