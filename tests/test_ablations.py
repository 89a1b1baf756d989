"""CAPO's ablation switches: which half matters, and is it the per-sample coherence signal itself; without the
adaptive advantage no dual GAE is computed."""

import dataclasses
import subprocess
import sys

import pytest
import torch
from conftest import CAPO, args_for, read_scalars, script

SHORT = dict(total_timesteps=512, num_envs=2, num_steps=128, num_minibatches=4, update_epochs=2)
ENV = {"discrete": "CartPole-v1", "continuous": "Pendulum-v1"}


def run(name, tmp_path, **overrides):
    m = script(name)
    args = m.Args(env_id=ENV[name.split("_")[1]], run_dir=str(tmp_path), run_name="run", **SHORT)
    return m.main(dataclasses.replace(args, **overrides))[0]


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
@pytest.mark.parametrize("source", ["sample", "shuffled"])
def test_both_switches_off_is_ppo(kind, source, tmp_path):
    capo = run(f"capo_{kind}", tmp_path / "capo", adaptive_advantage=False, adaptive_clip=False, omega_source=source)
    ppo = run(f"ppo_{kind}", tmp_path / "ppo")
    for (key, a), b in zip(capo.state_dict().items(), ppo.state_dict().values()):
        assert torch.equal(a, b), key


@pytest.mark.parametrize(
    "flags", [dict(adaptive_advantage=False), dict(adaptive_clip=False), dict(omega_source="batch-mean")]
)
def test_each_single_ablation_changes_training(flags, tmp_path):
    big_steps = dict(learning_rate=1e-2, update_epochs=8)  # so that some ratios leave the clip ranges
    full = run("capo_discrete", tmp_path / "full", **big_steps)
    ablated = run("capo_discrete", tmp_path / "ablated", **big_steps, **flags)
    assert any(not torch.equal(a, b) for a, b in zip(full.state_dict().values(), ablated.state_dict().values()))


def test_batch_mean_and_shuffled_omega(capo):
    omega = torch.rand(16, 4)
    mean = capo.ablate_omega(omega, "batch-mean", None)
    assert torch.equal(mean, torch.full_like(omega, omega.mean().item()))
    shuffled = [capo.ablate_omega(omega, "shuffled", torch.Generator().manual_seed(s)) for s in (1, 1, 2)]
    assert torch.equal(shuffled[0].flatten().sort().values, omega.flatten().sort().values)  # a permutation
    assert torch.equal(shuffled[0], shuffled[1])  # reproducible under the seed
    assert not torch.equal(shuffled[0], shuffled[2]) and not torch.equal(shuffled[0], omega)  # differs between seeds
    assert capo.ablate_omega(omega, "sample", None) is omega


def test_logged_mechanism_shows_what_was_used(tmp_path):
    run("capo_discrete", tmp_path / "m", omega_source="batch-mean", adaptive_clip=False)
    scalars = read_scalars(tmp_path / "m" / "run")
    assert all(v == 0.0 for _, v in scalars["capo/omega_std"])  # one omega for the whole batch
    assert all(v == pytest.approx(0.2) for _, v in scalars["capo/eps_mean"])  # the fixed --clip-coef


@pytest.mark.parametrize("name", CAPO)
def test_bad_omega_source(name, tmp_path):
    m = script(name)
    with pytest.raises(SystemExit, match="--omega-source must be sample, batch-mean or shuffled"):
        m.main(m.Args(omega_source="bogus", run_dir=str(tmp_path)))
    result = subprocess.run(
        [sys.executable, f"{name}.py", "--omega-source", "bogus", "--run-dir", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0 and "--omega-source" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("adaptive", [True, False])
def test_one_gae_per_iteration_without_the_adaptive_advantage(tmp_path, monkeypatch, adaptive):
    """CAPO computes GAE at lambda_s and lambda_l (Eq. 12-13); --no-adaptive-advantage only at --gae-lambda."""
    m, args = args_for("capo_discrete", tmp_path, adaptive_advantage=adaptive)  # 4 iterations
    lambdas, gae = [], m.gae
    monkeypatch.setattr(m, "gae", lambda d, e, g, lam: lambdas.append(lam) or gae(d, e, g, lam))
    assert len(m.main(args)) == 1
    assert lambdas == ([args.lambda_s, args.lambda_l] if adaptive else [args.gae_lambda]) * 4
