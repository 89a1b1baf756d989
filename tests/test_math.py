"""Every script's copy of the advantage and loss math against hand-computed values (SPEC, Eq. 9-19)."""

import numpy as np
import pytest
import torch
from conftest import CAPO, SCRIPTS, script

EPS = 1e-8
T = torch.tensor


def col(*xs):
    """A (T, 1) tensor: one environment."""
    return T(xs, dtype=torch.float32)[:, None]


@pytest.fixture(params=SCRIPTS)
def any_script(request):
    return script(request.param)


# --- Eq. 9: TD residuals -----------------------------------------------------------------------------
def test_td_residuals_bootstraps_truncation_not_termination(any_script):
    rewards, values = col(1, 1, 1), col(0.5, 0.5, 0.5)
    next_values = col(0.5, 2.0, 0.25)  # step 1 ends; 2.0 is V(final_obs)
    truncated_case = any_script.td_residuals(rewards, values, next_values, col(0, 0, 0), 0.9)
    assert torch.allclose(truncated_case, col(0.95, 2.3, 0.725))
    terminated_case = any_script.td_residuals(rewards, values, next_values, col(0, 1, 0), 0.9)
    assert torch.allclose(terminated_case, col(0.95, 0.5, 0.725))


# --- GAE ---------------------------------------------------------------------------------------------
def test_gae_by_hand_with_truncation_bootstrap(any_script):
    # deltas from the truncation case above; the episode ends at step 1, so A_1 does not see A_2
    adv = any_script.gae(col(0.95, 2.3, 0.725), col(0, 1, 0), 0.9, 0.8)
    assert torch.allclose(adv, col(0.95 + 0.72 * 2.3, 2.3, 0.725))


def test_gae_without_episode_end_is_discounted_sum(any_script):
    adv = any_script.gae(col(1, 2, 3), col(0, 0, 0), 0.5, 1.0)
    assert torch.allclose(adv, col(1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3))


def test_gae_lambda_zero_is_td_residual(any_script):
    deltas = torch.randn(6, 3)
    assert torch.equal(any_script.gae(deltas, torch.zeros(6, 3), 0.99, 0.0), deltas)


def test_n_step_returns_by_hand_a2c_rollout(any_script):
    """A2C's 5-step rollout with lambda = 1: returns are n-step returns. Truncated at t=1 (V(final) = 2.0),
    terminated at t=3, bootstrapped from V = 0.5 at the rollout end; rewards 1, values 0, gamma 0.9."""
    values, next_values = col(0, 0, 0, 0, 0), col(0, 2.0, 0, 7.0, 0.5)  # 7.0 after the termination must not count
    deltas = any_script.td_residuals(col(1, 1, 1, 1, 1), values, next_values, col(0, 0, 0, 1, 0), 0.9)
    returns = any_script.gae(deltas, col(0, 1, 0, 1, 0), 0.9, 1.0) + values
    expected = col(1 + 0.9 * (1 + 0.9 * 2.0), 1 + 0.9 * 2.0, 1 + 0.9 * 1, 1, 1 + 0.9 * 0.5)
    assert torch.allclose(returns, expected)


# --- Eq. 19: clipped surrogate -----------------------------------------------------------------------
def test_clipped_surrogate_by_hand_and_zero_gradient_when_clipped(module):
    ratio = T([1.5, 0.5, 1.1, 0.7], requires_grad=True)
    adv = T([1.0, -1.0, -2.0, 2.0])
    # terms: min(1.5, 1.2) = 1.2 (clipped), min(-0.5, -0.8) = -0.8 (clipped), -2.2, min(1.4, 1.6) = 1.4
    loss = module.clipped_surrogate_loss(ratio, adv, 0.2)
    assert loss.item() == pytest.approx(-(1.2 - 0.8 - 2.2 + 1.4) / 4)
    loss.backward()
    assert ratio.grad.tolist() == pytest.approx([0.0, 0.0, 0.5, -0.5])
    assert ratio.grad[0].item() == 0.0 and ratio.grad[1].item() == 0.0  # exactly zero, not just small


def test_clipped_surrogate_per_sample_eps(module):
    ratio = T([1.5, 0.5, 1.1, 0.7])
    eps = T([0.6, 0.2, 0.2, 0.2])  # sample 0 is inside its wider range now
    loss = module.clipped_surrogate_loss(ratio, T([1.0, -1.0, -2.0, 2.0]), eps)
    assert loss.item() == pytest.approx(-(1.5 - 0.8 - 2.2 + 1.4) / 4)


# --- Eq. 10-11: temporal coherence -------------------------------------------------------------------
WORKED = [1, 2, -1, 0.5, -3]


def test_coherence_worked_example_from_spec(capo):
    omega = capo.temporal_coherence(col(*WORKED), col(0, 0, 0, 0, 0), 4)
    expected = col(2.5 / 4.5, 1.5 / 6.5, 3.5 / 4.5, 2.5 / 3.5, 3 / (3 + EPS))
    assert torch.allclose(omega, expected, atol=1e-7)


def test_coherence_window_stops_after_episode_end(capo):
    # end at t=2 (terminated or truncated alike): t=0 sees 0..2, t=1 sees 1..2, t=2 only itself
    omega = capo.temporal_coherence(col(*WORKED), col(0, 0, 1, 0, 0), 4)
    assert torch.allclose(omega, col(2 / 4, 1 / 3, 1.0, 2.5 / 3.5, 1.0), atol=1e-7)
    omega = capo.temporal_coherence(col(*WORKED), col(0, 1, 0, 0, 0), 4)
    assert torch.allclose(omega, col(1.0, 1.0, 3.5 / 4.5, 2.5 / 3.5, 1.0), atol=1e-7)


def test_coherence_window_sizes(capo):
    omega = capo.temporal_coherence(col(*WORKED), col(0, 0, 0, 0, 0), 2)
    assert torch.allclose(omega, col(3 / 3, 1 / 3, 0.5 / 1.5, 2.5 / 3.5, 1.0), atol=1e-7)
    ones = capo.temporal_coherence(col(*WORKED), col(0, 0, 0, 0, 0), 1)
    assert torch.allclose(ones, torch.ones(5, 1), atol=1e-7)
    full = capo.temporal_coherence(col(*WORKED), col(0, 0, 0, 0, 0), 10)  # window longer than the rollout
    assert full[0, 0].item() == pytest.approx(0.5 / 7.5)
    assert capo.temporal_coherence(col(0, 0), col(0, 0), 4).tolist() == [[0.0], [0.0]]  # 0 / (0 + eta)


def test_coherence_several_envs_are_independent_columns(capo):
    deltas = torch.cat([col(*WORKED), col(*WORKED), col(-1, 1, 1, 1, -1)], dim=1)
    ends = torch.cat([col(0, 0, 0, 0, 0), col(0, 0, 1, 0, 0), col(0, 0, 0, 1, 0)], dim=1)
    omega = capo.temporal_coherence(deltas, ends, 4)
    for j in range(3):
        assert torch.equal(omega[:, j : j + 1], capo.temporal_coherence(deltas[:, j : j + 1], ends[:, j : j + 1], 4))
    assert torch.allclose(omega[:, 2], T([2 / 4, 3 / 3, 2 / 2, 1.0, 1.0]), atol=1e-7)


def test_coherence_is_in_unit_interval(capo):
    torch.manual_seed(0)
    omega = capo.temporal_coherence(torch.randn(64, 8), (torch.rand(64, 8) < 0.1).float(), 4)
    assert omega.shape == (64, 8) and omega.min() >= 0 and omega.max() <= 1


# --- Eq. 12-14: fusion; Eq. 17: clip range -----------------------------------------------------------
def capo_advantages(capo, deltas, ends, gamma, lambda_s, lambda_l, window):
    """Eq. 10-14 as main composes them: omega, the two GAEs, their fusion. Returns (advantages, omega)."""
    omega = capo.temporal_coherence(deltas, ends, window)
    adv_s, adv_l = capo.gae(deltas, ends, gamma, lambda_s), capo.gae(deltas, ends, gamma, lambda_l)
    return capo.fuse_advantages(adv_s, adv_l, omega), omega


def test_capo_advantages_by_hand(capo):
    # H=2, gamma=1, lambda_s=0.5, lambda_l=1. deltas [1,-1,1,-1] cancel pairwise: omega = [0,0,0,1]
    adv, omega = capo_advantages(capo, col(1, -1, 1, -1), col(0, 0, 0, 0), 1.0, 0.5, 1.0, 2)
    assert torch.allclose(omega, col(0, 0, 0, 1), atol=1e-7)
    # A_s = [0.625, -0.75, 0.5, -1], A_l = [0, -1, 0, -1]: omega = 0 gives A_s, omega = 1 gives A_l
    assert torch.allclose(adv, col(0.625, -0.75, 0.5, -1.0), atol=1e-6)
    # same-sign deltas: omega = 1 everywhere, A = A_l = [6, 5, 3] (A_s would be [2.75, 3.5, 3])
    adv, omega = capo_advantages(capo, col(1, 2, 3), col(0, 0, 0), 1.0, 0.5, 1.0, 4)
    assert torch.allclose(omega, torch.ones(3, 1)) and torch.allclose(adv, col(6, 5, 3), atol=1e-6)


def test_capo_advantages_is_the_fusion_of_two_gaes(capo):
    torch.manual_seed(1)
    deltas, ends = torch.randn(50, 4), (torch.rand(50, 4) < 0.1).float()
    adv, omega = capo_advantages(capo, deltas, ends, 0.99, 0.85, 0.97, 4)
    a_s, a_l = capo.gae(deltas, ends, 0.99, 0.85), capo.gae(deltas, ends, 0.99, 0.97)
    assert torch.equal(omega, capo.temporal_coherence(deltas, ends, 4))
    assert torch.allclose(adv, omega * a_l + (1 - omega) * a_s, atol=1e-5)


def test_capo_advantages_equal_lambdas_is_gae_exactly(capo):
    torch.manual_seed(2)
    deltas, ends = torch.randn(30, 3), (torch.rand(30, 3) < 0.2).float()
    adv, _ = capo_advantages(capo, deltas, ends, 0.99, 0.95, 0.95, 4)
    assert torch.equal(adv, capo.gae(deltas, ends, 0.99, 0.95))


def test_clip_range(capo):
    assert torch.equal(capo.clip_range(T([0.0, 1.0]), 0.08, 0.25), T([0.08, 0.25]))
    assert capo.clip_range(T([0.5]), 0.08, 0.25).item() == pytest.approx(0.165)
    assert torch.equal(capo.clip_range(torch.rand(10), 0.2, 0.2), torch.full((10,), 0.2))


def test_every_script_has_the_same_signatures():
    import inspect

    names = ["td_residuals", "gae", "clipped_surrogate_loss"]
    capo_names = names + ["temporal_coherence", "fuse_advantages", "clip_range"]
    for name in SCRIPTS:
        m = script(name)
        for fn in capo_names if name in CAPO else names[:2] if name == "a2c" else names:
            assert str(inspect.signature(getattr(m, fn))) == str(inspect.signature(getattr(script(CAPO[0]), fn))), (
                name,
                fn,
            )


# --- Eq. 21 and CleanRL's clipped value loss; Eq. 15 ------------------------------------------------
def test_value_loss_unclipped_and_clipped_by_hand(module):
    values = T([1.0, 2.0, 0.0], requires_grad=True)
    old, returns = T([0.5, 0.5, 0.5]), T([2.0, 0.0, 1.0])
    assert module.value_loss(values, old, returns).item() == pytest.approx((1 + 4 + 1) / 3)
    # clip 0.2: V_c = [0.7, 0.7, 0.3]; (V_c - R)^2 = [1.69, 0.49, 0.49]; max with [1, 4, 1] = [1.69, 4, 1]
    loss = module.value_loss(values, old, returns, 0.2)
    assert loss.item() == pytest.approx((1.69 + 4 + 1) / 3)
    loss.backward()
    # sample 0 takes the clipped branch, whose V_c does not move with V: exactly zero gradient there
    assert values.grad.tolist() == pytest.approx([0.0, 2 * 2 / 3, 2 * -1 / 3])
    assert values.grad[0].item() == 0.0


def test_normalize_advantages_by_hand(module):
    adv = T([1.0, 2.0, 3.0, 4.0])
    std = (5 / 3) ** 0.5  # sample std (ddof 1), as torch.std
    assert module.normalize_advantages(adv).tolist() == pytest.approx([(x - 2.5) / (std + EPS) for x in (1, 2, 3, 4)])
    assert module.normalize_advantages(adv, clip=1.0).tolist() == pytest.approx([-1.0, -0.5 / std, 0.5 / std, 1.0])


def test_shared_code_is_the_same_source_in_every_copy():
    """What each script still holds a copy of (the algorithm's shared math, the rollout loop, its constants) is the
    same source in every copy, and what it imports from machinery.py is machinery's own object, not a copy."""
    import inspect

    import machinery

    shared = [
        "td_residuals",
        "gae",
        "clipped_surrogate_loss",
        "normalize_advantages",
        "value_loss",
        "layer_init",
        "collect",
    ]
    capo_only = ["temporal_coherence", "fuse_advantages", "ablate_omega", "clip_range"]
    modules = {name: script(name) for name in SCRIPTS}
    checked = 0
    for fn in shared + capo_only:
        sources = {name: inspect.getsource(getattr(m, fn)) for name, m in modules.items() if hasattr(m, fn)}
        assert len(sources) >= 2, fn
        reference = next(iter(sources.values()))
        assert all(s == reference for s in sources.values()), (fn, [n for n, s in sources.items() if s != reference])
        checked += len(sources)
    # a2c: no clipped loss, normalisation, value clip
    assert checked == 4 * len(shared) + (len(shared) - 3) + 2 * len(capo_only)
    for constant in ("ETA", "LOG_SQRT_2PI"):
        assert {getattr(m, constant) for m in modules.values() if hasattr(m, constant)} == {
            getattr(machinery, constant, 0.5 * np.log(2 * np.pi))
        }
    for name, m in modules.items():
        imported = [
            n
            for n in vars(machinery)
            if not n.startswith("_") and n in vars(m) and n not in ("ETA", "np", "torch", "nn", "gym", "os", "random")
        ]
        assert {"Experiment", "Rollout", "Seeds", "Stats", "make_envs", "common_rules"} <= set(imported), name
        assert all(getattr(m, n) is getattr(machinery, n) for n in imported), name


@pytest.mark.parametrize("name", ["capo_continuous", "ppo_continuous", "a2c"])
def test_the_written_out_gaussian_is_torch_normals(name):
    """The continuous agents' log-density and entropy, written out, are torch.distributions.Normal's."""
    m = script(name)
    torch.manual_seed(0)
    agent = (m.ContinuousAgent if name == "a2c" else m.Agent)(3, 2)
    with torch.no_grad():
        agent.actor_logstd.copy_(T([[0.3, -0.7]]))
        x, action = torch.randn(5, 3), torch.randn(5, 2)
        logprob, entropy, _ = agent.evaluate(x, action)
        normal = torch.distributions.Normal(agent.actor_mean(x), agent.actor_logstd.exp())
    assert torch.allclose(logprob, normal.log_prob(action).sum(-1), atol=1e-6)
    assert torch.allclose(entropy, normal.entropy().sum(-1), atol=1e-6)
    assert logprob.shape == entropy.shape == (5,)
