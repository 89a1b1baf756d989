"""a2c.py end to end: the policy head follows the action space, seeded runs repeat, models round-trip, bad input
stops with a sentence. Its td_residuals / gae and rollout are checked with the others in test_math / test_rollout."""

import subprocess
import sys

import pytest
import torch
from conftest import read_scalars, script

a2c = script("a2c")


def run(tmp_path, env_id, run_name="run", **overrides):
    args = a2c.Args(env_id=env_id, run_dir=str(tmp_path), run_name=run_name, total_timesteps=400, **overrides)
    return a2c.main(args)[0]


def test_defaults_are_sb3_a2c_with_rl_zoo_envs():
    args = a2c.Args()
    assert (args.num_steps, args.gamma, args.gae_lambda, args.learning_rate, args.vf_coef, args.ent_coef) == (
        5,
        0.99,
        1.0,
        7e-4,
        0.5,
        0.0,
    )
    assert (args.max_grad_norm, args.rms_prop_alpha, args.rms_prop_eps, args.norm_adv, args.num_envs) == (
        0.5,
        0.99,
        1e-5,
        False,
        8,
    )


@pytest.mark.parametrize("env_id,agent_type", [("CartPole-v1", "DiscreteAgent"), ("Pendulum-v1", "ContinuousAgent")])
def test_head_follows_action_space_and_runs_repeat(env_id, agent_type, tmp_path):
    agents = [run(tmp_path, env_id, run_name=r, seed=s) for r, s in (("a", 3), ("b", 3), ("c", 4))]
    assert type(agents[0]).__name__ == agent_type
    a, b, c = (read_scalars(tmp_path / r) for r in "abc")
    for s in (a, b, c):
        s.pop("charts/SPS")
    assert a == b and a["losses/value_loss"] != c["losses/value_loss"]
    assert [step for step, _ in a["losses/value_loss"]][:3] == [40, 80, 120]  # one update per 8 envs x 5 steps
    assert all(torch.equal(x, y) for x, y in zip(agents[0].state_dict().values(), agents[1].state_dict().values()))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_save_and_load_round_trip(env_id, tmp_path):
    agent = run(tmp_path, env_id, save_model=True, norm_obs=True)
    saved = torch.load(tmp_path / "run" / "a2c.pt", weights_only=True)
    fresh = type(agent)(
        agent.critic[0].in_features,
        agent.actor_logstd.shape[1] if hasattr(agent, "actor_logstd") else agent.actor[-1].out_features,
    )
    fresh.load_state_dict(saved["model"])
    x = torch.randn(5, agent.critic[0].in_features)
    assert torch.equal(fresh.get_value(x), agent.get_value(x))
    assert saved["env_id"] == env_id and saved["obs_rms"]["count"] > 400


def test_bad_input(tmp_path):
    for flags, words in [
        (dict(learning_rate=0.0), "--learning-rate must be positive"),
        (dict(total_timesteps=10), "--total-timesteps 10 is smaller than one batch of 40 steps"),
        (dict(gae_lambda=1.5), "--gae-lambda must lie in [0, 1]"),
        (dict(env_id="NoSuchEnv-v9"), "--env-id NoSuchEnv-v9 is not a registered"),
        (dict(num_seeds=0), "--num-seeds must be at least 1 (got 0)."),
        (dict(num_seeds=3, capture_video=True), "--capture-video films a single run; it needs --num-seeds 1."),
        (dict(num_seeds=3, run_name="x"), "--run-name names one run; with --num-seeds it needs a {seed} placeholder"),
    ]:
        with pytest.raises(SystemExit) as err:
            a2c.main(a2c.Args(run_dir=str(tmp_path), **flags))
        assert words in str(err.value.code), flags
    result = subprocess.run(
        [sys.executable, "a2c.py", "--learning-rate", "-1", "--run-dir", str(tmp_path)], capture_output=True, text=True
    )
    assert (
        result.returncode == 1 and result.stderr == "error: --learning-rate must be positive and finite (got -1.0).\n"
    )
    assert not any(tmp_path.iterdir())
