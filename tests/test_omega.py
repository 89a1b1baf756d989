"""scripts/omega_mc.py and the modules beside it (the omega package: estimator, sim, measures, report): the Monte
Carlo advantage against known answers, the estimators against the training scripts' own functions on the same batch,
the batch's bookkeeping, and the refusal of an environment whose state cannot be restored."""

import math
import re
import sys
import zlib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import StubAgent, needs_mujoco, script

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import omega_mc  # noqa: E402

from omega import estimator as omega_estimator  # noqa: E402
from omega import sim as omega_sim  # noqa: E402


# --- environments with known answers ------------------------------------------------------------------------------
class ActionBlindReward(gym.Env):
    """The action moves the observation, but the reward is noise that ignores the state and the action: Q(s, a) = V(s),
    so A* = 0. The action also changes how many random numbers a step draws, so the paired rollouts of the estimator
    do not simply share their rewards. The episode terminates after 6 steps (no critic bootstrap)."""

    def __init__(self, continuous=False):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if continuous else gym.spaces.Discrete(2)
        self.continuous = continuous

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return np.array([self.x, self.t], np.float32), {}

    def step(self, action):
        push = float(np.asarray(action).reshape(-1)[0]) if self.continuous else float(action) - 0.5
        self.x += push
        self.t += 1
        if push > 0:
            self.np_random.random()  # one more draw: the random stream now depends on the actions taken
        reward = 1.0 + self.np_random.normal()
        return np.array([self.x, self.t], np.float32), reward, self.t >= 6, False, {}


class TwoStep(gym.Env):
    """s0 = (0, 0); action a gives reward R0[a] and s1 = (1, a); action b there gives R1[a][b] and ends the episode."""

    R0 = (1.0, 0.0)
    R1 = ((0.0, 2.0), (3.0, -1.0))
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.s = None
        return np.zeros(2, np.float32), {}

    def step(self, action):
        a = int(action)
        if self.s is None:
            self.s = a
            return np.array([1.0, a], np.float32), self.R0[a], False, False, {}
        return np.array([-1.0, 0.0], np.float32), self.R1[self.s][a], True, False, {}


class GlobalRandom(ActionBlindReward):
    """Draws from numpy's global generator, which a copy of the env does not carry: copies do not repeat its steps."""

    def step(self, action):
        obs, _, term, trunc, info = super().step(action)
        return obs, float(np.random.random()), term, trunc, info


class Unpicklable(ActionBlindReward):
    """Holds a generator object, which copy.deepcopy cannot copy."""

    def reset(self, seed=None, options=None):
        self.ticks = (i for i in range(10**9))
        return super().reset(seed=seed)


gym.register("OmegaBlindDiscrete-v0", entry_point=ActionBlindReward, max_episode_steps=100)
gym.register(
    "OmegaBlindContinuous-v0", entry_point=ActionBlindReward, max_episode_steps=100, kwargs=dict(continuous=True)
)
gym.register("OmegaTwoStep-v0", entry_point=TwoStep, max_episode_steps=10)
gym.register("OmegaTwoStepLimit-v0", entry_point=TwoStep, max_episode_steps=1)  # the time limit cuts after one step
gym.register("OmegaGlobalRandom-v0", entry_point=GlobalRandom, max_episode_steps=100)
gym.register("OmegaUnpicklable-v0", entry_point=Unpicklable, max_episode_steps=100)


def fresh_policy(module, env_id, seed=0):
    sim = omega_sim.make_sim(env_id)
    space = sim.core.action_space
    torch.manual_seed(seed)
    agent = module.Agent(
        int(np.prod(sim.core.observation_space.shape)), int(space.n) if sim.discrete else int(np.prod(space.shape))
    )
    return omega_estimator.Policy(agent, None, None, sim.core.observation_space.shape)


def snapshots_of(policy, env_id, num_envs=4, num_steps=6, seed=0):
    """Every sample of one batch of env_id, as the tool collects it (no burn-in)."""
    sims = [omega_sim.make_sim(env_id) for _ in range(num_envs)]
    picks = {(t, i) for t in range(num_steps) for i in range(num_envs)}
    batch, snaps, _ = omega_estimator.collect(policy, sims, num_steps, [0] * num_envs, picks, seed)
    return batch, [snaps[p] for p in sorted(picks)]


# --- the Monte Carlo estimator ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["Discrete", "Continuous"])
def test_mc_advantage_is_zero_when_the_reward_ignores_the_action(kind):
    module = script("capo_discrete" if kind == "Discrete" else "capo_continuous")
    env_id = f"OmegaBlind{kind}-v0"
    policy = fresh_policy(module, env_id)
    _, snaps = snapshots_of(policy, env_id)
    omega_estimator.verify(snaps, env_id)
    a_star, se, q, v = omega_estimator.mc_advantages(
        policy, snaps, gamma=0.9, h=omega_mc.horizon(0.9, 0.05), rollouts=64, seed=3
    )
    assert (se > 0).mean() > 0.9  # a real estimate with noise, not pairs that cancel by construction
    assert np.all(np.abs(a_star) <= 3 * se), np.abs(a_star / se).max()
    assert abs(np.mean(a_star / se)) < 3 / math.sqrt(len(a_star))  # no common bias either
    # and Q and V themselves are the expected discounted reward left, 1 per step: sum_{k < 6 - t} 0.9^k
    left = np.array([6 - int(s.raw_obs[1]) for s in snaps])
    expected = (1 - 0.9**left) / (1 - 0.9)
    assert np.all(np.abs(q.mean(1) - expected) <= 4 * q.std(1, ddof=1) / 8)


@pytest.mark.parametrize("env_id", ["CartPole-v1", pytest.param("Hopper-v4", marks=needs_mujoco)])
def test_mc_in_chunks_draws_what_one_pass_draws(env_id):
    # MuJoCo's copies are too big to hold all at once: split into chunks, the same rollouts must come out
    module = script("capo_discrete" if env_id == "CartPole-v1" else "capo_continuous")
    policy = fresh_policy(module, env_id)
    _, snaps = snapshots_of(policy, env_id, num_envs=2, num_steps=3)
    whole = omega_estimator.mc_advantages(policy, snaps, gamma=0.99, h=40, rollouts=4, seed=7)
    for cap in (8, 20):  # one sample a chunk; two a chunk, the last chunk short (6 samples)
        split = omega_estimator.mc_advantages(policy, snaps, gamma=0.99, h=40, rollouts=4, seed=7, max_copies=cap)
        for a, b in zip(whole, split):
            np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-6)
    other = omega_estimator.mc_advantages(policy, snaps, gamma=0.99, h=40, rollouts=4, seed=8, max_copies=8)
    assert not np.allclose(other[2], whole[2])  # the returns do depend on the random numbers drawn
    assert whole[2].shape == (6, 4) and np.ptp(whole[2]) > 0


def two_step_truth(pi, gamma, value=None):
    """A*(s0, a) and A*(s1_a, b) of TwoStep under the state-independent policy pi; with `value` the critic V(s1) is
    bootstrapped after the first step instead of playing it (a cut at h = 1, or a time limit of 1)."""
    R0, R1 = TwoStep.R0, TwoStep.R1
    v1 = [value(a) if value else sum(pi[b] * R1[a][b] for b in range(2)) for a in range(2)]
    q0 = [R0[a] + gamma * v1[a] for a in range(2)]
    v0 = sum(pi[a] * q0[a] for a in range(2))
    first = {a: q0[a] - v0 for a in range(2)}
    second = {(a, b): R1[a][b] - sum(pi[c] * R1[a][c] for c in range(2)) for a in range(2) for b in range(2)}
    return first, second


def biased_policy(module, env_id, logits=(0.0, math.log(3.0))):  # noqa: B008 (a constant)
    """A fresh Agent whose policy is softmax(logits) in every state: pi = (0.25, 0.75)."""
    policy = fresh_policy(module, env_id)
    with torch.no_grad():
        policy.agent.actor[-1].weight.zero_()
        policy.agent.actor[-1].bias.copy_(torch.tensor(logits))
    return policy


@pytest.mark.parametrize("case", ["played", "cut", "time limit"])
def test_mc_advantage_matches_the_analytic_two_step_mdp(case):
    module = script("capo_discrete")
    env_id = "OmegaTwoStepLimit-v0" if case == "time limit" else "OmegaTwoStep-v0"
    gamma, pi = 0.9, (0.25, 0.75)
    policy = biased_policy(module, env_id)
    critic = None
    if case != "played":  # a critic that says which state it saw: V(s) = 10 s[1] + 1 (and 1 at s0)
        policy.value = lambda raw, groups=None: 10.0 * raw[:, 1].astype(np.float64) + 1.0
        critic = lambda a: 10.0 * a + 1.0  # noqa: E731
    batch, snaps = snapshots_of(policy, env_id, num_envs=8, num_steps=2)
    snaps = [s for s in snaps if case == "played" or s.raw_obs[0] == 0]  # after a time limit of 1 there is no s1
    a_star, se, _, _ = omega_estimator.mc_advantages(
        policy, snaps, gamma, h=1 if case == "cut" else 50, rollouts=2000, seed=5
    )
    first, second = two_step_truth(pi, gamma, critic)
    for snap, a, s in zip(snaps, a_star, se):
        act = int(snap.action)
        truth = first[act] if snap.raw_obs[0] == 0 else second[(int(snap.raw_obs[1]), act)]
        assert abs(a - truth) <= max(3 * s, 1e-9), (snap.raw_obs, act, a, truth, s)
        assert s < 0.1
    assert {int(s.action) for s in snaps if s.raw_obs[0] == 0} == {0, 1}  # both actions were tested


def test_horizon_is_the_first_step_with_gamma_power_at_most_the_cut():
    for gamma in (0.9, 0.99, 0.999, 0.9999):
        h = omega_mc.horizon(gamma, 0.05)
        assert gamma**h <= 0.05 < gamma ** (h - 1)
    assert omega_mc.horizon(0.99, 0.05) == 299


def test_a_points_random_seed_follows_the_environments_name_not_its_place_in_envs():
    def first(seed, stream, k):
        return int(np.random.SeedSequence([seed, stream, k]).generate_state(1)[0]) % 2**31

    # the classic environments keep the seeds of the first OMEGA.md, which numbered them by their place in ENVS
    assert [omega_mc.point_seed(2, e, 3) for e in ("CartPole-v1", "Acrobot-v1", "MountainCarContinuous-v0")] == [
        first(2, i, 3) for i in range(3)
    ]
    # a MuJoCo environment draws the same whether it is studied alone or fourth of five (scripts/beyond_paper.sh)
    # (by place it would draw first(1, 0, 0) alone and first(1, 3, 0) fourth, and share CartPole-v1's stream alone)
    hopper = omega_mc.point_seed(1, "Hopper-v4", 0)
    assert hopper == first(1, zlib.crc32(b"Hopper-v4"), 0) and hopper not in (first(1, 0, 0), first(1, 3, 0))
    assert (
        len({omega_mc.point_seed(1, e, 0) for e in ("CartPole-v1", "Hopper-v4", "HalfCheetah-v4", "Walker2d-v4")}) == 4
    )


# --- the batch and the estimators, as training computes them -----------------------------------------------------
@pytest.mark.parametrize(
    "name,env_id", [("capo_discrete", "CartPole-v1"), ("capo_continuous", "MountainCarContinuous-v0")]
)
def test_estimators_equal_the_training_scripts_bit_for_bit(name, env_id):
    module, ppo = script(name), script(name.replace("capo", "ppo"))
    policy = fresh_policy(module, env_id, seed=1)
    sims = [omega_sim.make_sim(env_id) for _ in range(4)]
    # two columns meet the time limit of 999
    batch, _, _ = omega_estimator.collect(policy, sims, 64, [0, 30, 960, 990], set(), seed=2)
    args = module.Args()
    est = omega_estimator.estimators(
        omega_mc.load_script(f"{name}.py"), batch, args.gamma, args.lambda_s, args.lambda_l, args.window
    )
    # main()'s lines, on the same batch
    deltas = module.td_residuals(
        batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], args.gamma
    )
    adv_s = module.gae(deltas, batch["episode_ends"], args.gamma, args.lambda_s)
    adv_l = module.gae(deltas, batch["episode_ends"], args.gamma, args.lambda_l)
    omega = module.temporal_coherence(deltas, batch["episode_ends"], args.window)
    fused = module.fuse_advantages(adv_s, adv_l, omega)
    ppo_gae = ppo.gae(deltas, batch["episode_ends"], ppo.Args().gamma, ppo.Args().gae_lambda)
    assert ppo.Args().gae_lambda == 0.95
    for key, theirs in [
        ("delta", deltas),
        ("omega", omega),
        ("A_s", adv_s),
        ("A_l", adv_l),
        ("A", fused),
        ("GAE(0.95)", ppo_gae),
    ]:
        assert est[key].dtype == theirs.dtype and torch.equal(est[key], theirs), key
    assert batch["episode_ends"].sum() > 0  # the batch crosses episode ends, so the cuts are exercised
    # and the SPEC's equations written out in float64, as an independent check of the wiring
    d = (
        batch["rewards"].double()
        + args.gamma * (1 - batch["terminated"].double()) * batch["next_values"].double()
        - batch["values"].double()
    )
    ends = batch["episode_ends"].double()
    T = d.shape[0]
    ref_s, ref_l, ref_w = torch.zeros_like(d), torch.zeros_like(d), torch.zeros_like(d)
    last_s = last_l = torch.zeros_like(d[0])
    for t in reversed(range(T)):
        last_s = ref_s[t] = d[t] + args.gamma * args.lambda_s * (1 - ends[t]) * last_s
        last_l = ref_l[t] = d[t] + args.gamma * args.lambda_l * (1 - ends[t]) * last_l
    for t in range(T):
        for i in range(d.shape[1]):
            window = []
            for k in range(t, min(t + args.window, T)):
                window.append(d[k, i])
                if ends[k, i]:
                    break
            ref_w[t, i] = min(abs(sum(window)) / (sum(abs(x) for x in window) + 1e-8), 1.0)
    assert torch.allclose(est["delta"].double(), d, atol=1e-5)
    assert torch.allclose(est["A_s"].double(), ref_s, atol=1e-4) and torch.allclose(
        est["A_l"].double(), ref_l, atol=1e-4
    )
    assert torch.allclose(est["omega"].double(), ref_w, atol=1e-4)


@pytest.mark.parametrize("kind", ["Discrete", "Continuous"])
def test_batch_bootstraps_a_time_limit_from_the_final_observation(kind):
    policy = omega_estimator.Policy(StubAgent(kind == "Continuous"), None, None, (1,))  # acts 0; V(s) = 10 s + 1
    sims = [omega_sim.make_sim(f"CountTrunc{kind}-v0") for _ in range(2)]
    batch, _, returns = omega_estimator.collect(policy, sims, 8, [0, 0], set(), seed=0)
    assert batch["obs"][:, 0, 0].tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    assert batch["episode_ends"][:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    assert batch["terminated"].eq(0).all() and batch["rewards"].eq(1).all()
    assert batch["next_values"][:, 0].tolist() == [11, 21, 31, 11, 21, 31, 11, 21]  # V(final obs 3), not V(reset obs 0)
    assert returns == [3.0] * 4


@pytest.mark.parametrize("kind", ["Discrete", "Continuous"])
def test_batch_does_not_bootstrap_a_termination(kind):
    policy = omega_estimator.Policy(StubAgent(kind == "Continuous"), None, None, (1,))
    sims = [omega_sim.make_sim(f"CountTerm{kind}-v0") for _ in range(2)]
    batch, _, _ = omega_estimator.collect(policy, sims, 8, [0, 0], set(), seed=0)
    assert batch["terminated"][:, 1].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    assert torch.equal(batch["episode_ends"], batch["terminated"])
    module = script("capo_discrete")
    deltas = module.td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], 0.9)
    assert deltas[2, 1].item() == pytest.approx(1 - 21)
    assert deltas[7, 1].item() == pytest.approx(1 + 0.9 * 21 - 11)  # the rollout's end bootstraps from the next obs


def test_snapshots_repeat_the_batch_step_and_mc_uses_the_batch_action():
    module = script("capo_discrete")
    policy = fresh_policy(module, "CartPole-v1")
    sims = [omega_sim.make_sim("CartPole-v1") for _ in range(2)]
    picks = {(3, 0), (10, 1), (20, 0)}
    batch, snaps, _ = omega_estimator.collect(policy, sims, 24, [5, 17], picks, seed=4)
    for (t, i), snap in snaps.items():
        assert torch.equal(policy.obs(snap.raw_obs[None])[0], batch["obs"][t, i])
        assert int(snap.action) == int(batch["actions"][t, i])
    omega_estimator.verify(list(snaps.values()), "CartPole-v1")


def test_frozen_normalisation_is_trainings_formula_per_set_of_statistics():
    agent = script("capo_continuous").Agent(2, 1)
    stats = {"mean": torch.tensor([[1.0, -2.0], [0.0, 5.0]]), "var": torch.tensor([[4.0, 0.25], [1.0, 1e-6]])}
    policy = omega_estimator.Policy(agent, stats, {"var": torch.tensor([3.0, 0.01])}, (2,))
    raw = np.array([[3.0, -1.0], [3.0, 100.0]], np.float32)
    expected = np.clip(
        (raw - stats["mean"].numpy().astype(np.float64)) / np.sqrt(stats["var"].numpy().astype(np.float64) + 1e-8),
        -10,
        10,
    )
    # row i with set i; 100 clipped to 10
    assert torch.equal(policy.obs(raw, [0, 1]), torch.from_numpy(expected.astype(np.float32)))
    assert np.allclose(policy.reward(np.array([1.0, 1.0]), [0, 1]), [1 / np.sqrt(3.0 + 1e-8), 10.0])
    single = omega_estimator.Policy(agent, {"mean": stats["mean"][:1], "var": stats["var"][:1]}, None, (2,))
    assert torch.equal(
        single.obs(raw),
        torch.from_numpy(
            np.clip((raw - [1.0, -2.0]) / np.sqrt(np.array([4.0, 0.25]) + 1e-8), -10, 10).astype(np.float32)
        ),
    )
    assert single.reward(2.5) == 2.5  # no --norm-reward: rewards as they are


# --- refusal ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "env_id,why", [("OmegaGlobalRandom-v0", "does not repeat its steps"), ("OmegaUnpicklable-v0", "raises")]
)
def test_an_environment_whose_state_cannot_be_restored_is_refused_in_one_sentence(env_id, why):
    with pytest.raises(SystemExit) as e:
        omega_sim.check_restorable(env_id)
    message = str(e.value)
    assert message.startswith(f"error: {env_id}: its state cannot be restored exactly") and why in message
    assert message.endswith(".") and ". " not in message.removeprefix("error: ") and "\n" not in message


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCarContinuous-v0"])
def test_the_classic_control_environments_are_restorable(env_id):
    assert omega_sim.check_restorable(env_id) is None  # a refusal raises SystemExit
    sim = omega_sim.make_sim(env_id)
    sim.reset(seed=3)
    space = sim.core.action_space
    space.seed(3)
    copy = sim.copy()
    for action in [space.sample() for _ in range(50)]:  # the copy repeats the original's steps exactly
        action = action - sim.start if sim.discrete else action
        assert omega_sim.same_step(sim.step(action), copy.step(action))


@needs_mujoco
@pytest.mark.parametrize("env_id", ["Hopper-v4", "HalfCheetah-v4", "InvertedPendulum-v4", "Humanoid-v4"])
def test_mujoco_locomotion_is_restorable_and_a_batch_state_repeats_its_step(env_id):
    import copy as copying

    assert omega_sim.check_restorable(env_id) is None
    sim = omega_sim.make_sim(env_id)
    sim.reset(seed=3)
    for _ in range(20):
        sim.step(np.full(sim.core.action_space.shape, 0.5, np.float32))
    # a deep copy alone is a new env at the model's initial state (EzPickle): the state must be copied into it
    assert not np.array_equal(copying.deepcopy(sim.core).data.qpos, sim.core.data.qpos)
    twin = sim.copy()
    for name in ("qpos", "qvel", "qacc_warmstart", "xpos"):
        assert np.array_equal(getattr(twin.core.data, name), getattr(sim.core.data, name)), name
    assert twin.elapsed == sim.elapsed == 20
    # the tool's own check on a batch: a copy of each picked state, stepped with the batch's action, repeats its step
    policy = fresh_policy(script("capo_continuous"), env_id)
    sims = [omega_sim.make_sim(env_id) for _ in range(2)]
    batch, snaps, _ = omega_estimator.collect(policy, sims, 40, [7, 30], {(3, 0), (25, 1), (39, 0)}, seed=2)
    assert len(snaps) == 3
    omega_estimator.verify(list(snaps.values()), env_id)  # refuses (SystemExit) if any copy parts from the batch


@needs_mujoco
def test_a_released_mujoco_core_is_reused_and_keeps_nothing_of_its_last_state():
    # building MuJoCo envs leaks native memory, so copies reuse released cores: a reused one must be the new state only
    omega_sim.SPARE_CORES.clear()
    sim = omega_sim.make_sim("Hopper-v4")
    sim.reset(seed=4)
    push = np.full(sim.core.action_space.shape, 0.4, np.float32)
    for _ in range(10):
        sim.step(push)
    first = sim.copy()
    for _ in range(30):  # the copy wanders off with other actions
        first.step(-push)
    core = first.core
    first.release()
    assert first.core is None and omega_sim.SPARE_CORES["Hopper-v4"] == [core]
    sim.step(push)
    second = sim.copy()
    assert second.core is core and omega_sim.SPARE_CORES["Hopper-v4"] == [] and second.elapsed == sim.elapsed == 11
    rng = np.random.default_rng(0)
    for action in rng.uniform(-1, 1, size=(60,) + push.shape).astype(np.float32):
        assert omega_sim.same_step(sim.step(action), second.step(action))
    omega_sim.SPARE_CORES.clear()


def test_a_point_is_written_whole_or_not_at_all_and_reads_back_bit_for_bit(tmp_path, monkeypatch):
    path = tmp_path / "store" / "CartPole-v1__1__0100.json"
    path.parent.mkdir()
    r = {
        "omega": np.array([0.1, 1 / 3, np.nan]),  # digits a rounding writer would lose, and a nan
        "t": np.array([4, 17, 2047]),
        "episode_returns": np.array([], dtype=np.float64),
        "global_step": np.int64(2048),
        "cpu_mc": np.float64(12.5),
        "omega_m": np.array([[0.1, 1 / 3], [2.5e-8, -7.0]], dtype=np.float32),  # float32: written at float32's digits
    }
    omega_mc.save_point(path, r)
    back = omega_mc.load_point(path)
    assert back.keys() == r.keys() and sorted(p.name for p in path.parent.iterdir()) == [path.name]
    for k, v in r.items():
        assert back[k].dtype == v.dtype and back[k].shape == v.shape, k
        assert np.array_equal(back[k], v, equal_nan=True), k
    assert path.read_text().count("\n") == len(r) + 2  # one field per line: a commit's diff shows what changed
    assert '"omega_m": [[0.1, 0.33333334], [2.5e-08, -7.0]]' in path.read_text()

    def killed(self, text, *a, **k):  # the process dies half way through the write
        Path.write_bytes(self, text[:20].encode())
        raise KeyboardInterrupt

    monkeypatch.setattr(omega_mc.Path, "write_text", killed)
    other = path.with_name("CartPole-v1__1__0300.json")
    with pytest.raises(KeyboardInterrupt):
        omega_mc.save_point(other, r)
    assert not other.exists()  # a rerun recomputes the point instead of loading a broken file
    monkeypatch.undo()
    other.write_text('{"omega": [0.1,')  # a file broken some other way is refused in one sentence, not a traceback
    with pytest.raises(SystemExit, match=f"{other} cannot be read as a point's results .*; remove it to recompute"):
        omega_mc.load_point(other)


# --- the report, end to end at toy size ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "env_id,seeds,budget,h",
    [
        ("CartPole-v1", (1, 2), 2048, "| 299 | 500 |"),
        ("MountainCarContinuous-v0", (1,), 4096, "(> the time limit: to the episode's end) | 999 |"),
    ],
)
def test_report_end_to_end(tmp_path, monkeypatch, env_id, seeds, budget, h):
    monkeypatch.setattr(sys, "argv", ["omega_mc.py"])
    args = omega_mc.Args(
        envs=(env_id,),
        seeds=seeds,
        budget=budget,
        points=(0.5, 1.0),
        samples=8,
        rollouts=2,
        work_dir=tmp_path / "w",
        store=tmp_path / "s",
        report=tmp_path / "OMEGA.md",
        figure=tmp_path / "omega_error.png",
    )
    omega_mc.main(args)
    text = args.report.read_text()
    assert args.figure.stat().st_size > 0
    assert "## r(ω, D): the batch's own estimates" in text and f"| {env_id} | 50% | {budget // 2:,} |" in text
    assert f"### {env_id}, 100% of training ({budget:,} steps)" in text and h in text
    first = text
    omega_mc.main(omega_mc.Args(**{**vars(args), "report_only": True}))
    assert args.report.read_text() == first  # the report comes from the stored samples alone


@needs_mujoco
def test_report_compares_locomotion_with_classic_control_and_says_which_counts_were_reduced(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["omega_mc.py"])
    monkeypatch.setattr(omega_mc, "MUJOCO_COUNTS", (6, 2))  # toy size; CartPole-v1 keeps the default 256 samples
    args = omega_mc.Args(
        envs=("CartPole-v1", "Hopper-v4"),
        seeds=(1,),
        budget=2048,
        points=(1.0,),
        rollouts=2,
        work_dir=tmp_path / "w",
        store=tmp_path / "s",
        report=tmp_path / "OMEGA.md",
        figure=tmp_path / "omega_error.png",
    )
    omega_mc.main(args)
    text = args.report.read_text()
    assert "| Hopper-v4 | capo_continuous.py | 2,048 (1,000,000) |" in text and "| 299 | 1000 | 6 | 2 + 2 |" in text
    assert "| CartPole-v1 | capo_discrete.py | 2,048 (500,000) |" in text and "| 299 | 500 | 256 | 2 + 2 |" in text
    assert "**not** met everywhere" in text
    part = text[text.index("## Locomotion against classic control") : text.index("## In plain words")]
    assert "| classic control | CartPole-v1 |" in part and "| locomotion (MuJoCo) | Hopper-v4 |" in part
    # one point: ten deciles of CartPole's 256 samples; Hopper's 6 samples make 6 groups of one
    assert part.count(" of 10 | ") == 2 and part.count(" of 6 | ") == 2
    # counted per point too (one point each), and one environment per group gives no environment-unit interval
    assert part.count(" of 1 | ") == 2 and part.count("[–, –] | ") == part.count("[–, –] (1) | ") == 2
    assert "With the environment as the unit, r(ω, D) is without an interval in classic control (– [–, –]);" in part
    assert "Pooled over runs" not in part  # one run each: no pooled interval either, so nothing that does not survive
    # the plain words count the environment x point cells (once a list of measures printed here instead)
    assert "beyond the seed noise (raw MSE) in 0 of 2 cells and is worse" in text
    # the direct question is counted per point (2), not per decile cell (16), and overall with environments as unit
    assert " of the 2 points (MSE(A_l)/MSE(A_s) from " in text and "**Overall**, the 2 environments as the unit" in text


LAYOUT_COMMIT = "db956d5"  # the last commit whose scripts and omega_mc.py were self-contained (before machinery.py)


def test_the_study_reruns_bit_for_bit_at_toy_size_on_the_scripts_before_the_shared_module(tmp_path):
    """omega_mc.py and the training script as they were before machinery.py, against today's: the same samples."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    if subprocess.run(["git", "-C", str(root), "cat-file", "-e", LAYOUT_COMMIT], capture_output=True).returncode:
        pytest.skip(f"commit {LAYOUT_COMMIT} is not in this clone")
    old = tmp_path / "old"
    old.mkdir()
    subprocess.run(f"git -C {root} archive {LAYOUT_COMMIT} | tar -x -C {old}", shell=True, check=True)
    stored = {}
    for name, tree in (("old", old), ("new", root)):
        work = tmp_path / f"work-{name}"
        r = subprocess.run(
            [
                sys.executable,
                str(tree / "scripts" / "omega_mc.py"),
                "--envs",
                "CartPole-v1",
                "--seeds",
                "1",
                "--budget",
                "2048",
                "--points",
                "1.0",
                "--samples",
                "8",
                "--rollouts",
                "2",
                "--work-dir",
                str(work),
                "--report",
                str(tmp_path / f"{name}.md"),
                "--figure",
                str(tmp_path / f"{name}.png"),
                *(["--store", str(work / "store")] if name == "new" else []),  # the old one kept its points in mc/
            ],
            capture_output=True,
            text=True,
            timeout=600,
            cwd=tmp_path,
        )
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        if name == "old":
            (sample,) = sorted((work / "mc").glob("*.npz"))
            with np.load(sample) as f:
                stored[name] = {k: f[k] for k in f.files}
        else:
            (sample,) = sorted((work / "store").glob("*.json"))
            stored[name] = omega_mc.load_point(sample)
    # the same fields, and the training return the point now carries (the report read it from the run's events)
    assert stored["new"].keys() == stored["old"].keys() | {"train_return"} and len(stored["old"]) > 5
    for k in (k for k in stored["old"] if not k.startswith("cpu_")):  # cpu_*: the point's measured cost, not a result
        assert np.array_equal(stored["old"][k], stored["new"][k], equal_nan=True), k


# --- the estimators' conditional means (issue 34) ------------------------------------------------------------------
def test_continuations_of_a_deterministic_policy_repeat_the_batchs_own_estimates():
    # CartPole-v1 pushed right every step falls within the batch: every continuation is the batch's own column from
    # the sample on, so each estimator (omega's window and both GAE cut at the episode's end) must come out as the
    # batch's, in every one of the M copies
    module = script("capo_discrete")
    policy = biased_policy(module, "CartPole-v1", logits=(0.0, 40.0))
    batch, snaps = snapshots_of(policy, "CartPole-v1", num_envs=2, num_steps=14)
    args = module.Args()
    est = omega_estimator.estimators(module, batch, args.gamma, args.lambda_s, args.lambda_l, args.window)
    assert batch["episode_ends"].sum() >= 2  # the episodes end inside the batch
    for snap, (t, i) in zip(snaps, sorted((t, i) for t in range(14) for i in range(2))):
        got = omega_estimator.continuations(policy, module, snap, 14 - t, 3, seed=t, args_train=args)
        for name, values in got.items():
            np.testing.assert_allclose(values, float(est[name][t, i]), rtol=1e-5, atol=1e-6, err_msg=f"{name} {t, i}")


def test_the_continuations_mean_of_gae_1_is_the_monte_carlo_q_value():
    # E[GAE(1) | s, a] = Q(s, a) - V_critic(s) when every continuation ends in a termination: the continuations and
    # the Monte Carlo estimator, written apart, must agree on Q to within their noise
    module = script("capo_discrete")
    policy = biased_policy(module, "CartPole-v1")  # pi = (0.25, 0.75) everywhere: CartPole falls in tens of steps
    batch, snaps = snapshots_of(policy, "CartPole-v1", num_envs=1, num_steps=3)
    args = module.Args()
    _, _, q, _ = omega_estimator.mc_advantages(policy, snaps, gamma=args.gamma, h=2000, rollouts=400, seed=5)
    for k, snap in enumerate(snaps):
        got = omega_estimator.continuations(
            policy, module, snap, 2000, 400, seed=11 + k, args_train=args, gae_lambda=1.0
        )
        q_cont = got["GAE(0.95)"] + float(batch["values"][k, 0])  # the name's lambda is gae_lambda's, here 1
        assert np.ptp(q_cont) > 0  # a real spread, not one trajectory 400 times
        se = math.hypot(q_cont.std(ddof=1) / 20, q[k].std(ddof=1) / 20)
        assert abs(q_cont.mean() - q[k].mean()) < 4 * se, (q_cont.mean(), q[k].mean(), se)
        assert np.all(got["omega"] >= 0) and np.all(got["omega"] <= 1)


def continued_toy_study(tmp_path, monkeypatch):
    """CartPole-v1, one seed, one point of 6 samples continued 5 times each, run to its report: its Args."""
    monkeypatch.setattr(sys, "argv", ["omega_mc.py"])
    args = omega_mc.Args(
        envs=("CartPole-v1",), seeds=(1,), budget=2048, points=(1.0,), samples=6, rollouts=2, continuations=5,
        work_dir=tmp_path / "w", store=tmp_path / "s", report=tmp_path / "OMEGA.md", figure=tmp_path / "omega_error.png",
    )  # fmt: skip
    omega_mc.main(args)
    return args


def test_a_point_with_continuations_keeps_each_estimators_conditional_mean_and_variance(tmp_path, monkeypatch):
    args = continued_toy_study(tmp_path, monkeypatch)
    r = omega_mc.load_point(omega_mc.point_path(args.store, "CartPole-v1", 1, 1.0))
    assert int(r["continued"]) == 5 and float(r["cpu_continued"]) > 0
    for name in ("omega", *omega_estimator.ESTIMATORS):
        assert r[f"E_{name}"].shape == r[f"Var_{name}"].shape == (6,) and np.all(r[f"Var_{name}"] >= 0)
    assert np.all((r["E_omega"] >= 0) & (r["E_omega"] <= 1))
    # the long-horizon estimate varies more than the short one given the same sample (its lambda is larger)
    assert r["Var_A_l"].mean() > r["Var_A_s"].mean() > 0
    text = args.report.read_text()
    assert "## Bias and variance apart" in text and "| CartPole-v1 | 100% |" in text.split("## Bias and variance")[1]
    assert "Counted per point: `A_l`'s bias below `A_s`'s in" in text and "of 1 environment × point cells" in text
    # the per-decile table: six samples give six groups of one
    table = text.split("CartPole-v1, 100%:")[1].split("\n\n")[1]
    rows = [row for row in table.splitlines() if row[:3] in {f"| {k}" for k in range(10)}]
    assert len(rows) == 6 and [int(row.split("|")[3]) for row in rows] == [1] * 6
    # every table's header has as many columns as its rule (a bare | inside a cell, as in E[ω | s, a], splits it)
    lines = text.splitlines()
    for i in (i for i, line in enumerate(lines) if line.startswith("|---")):
        assert len(re.split(r"(?<!\\)\|", lines[i - 1])) - 1 == lines[i].count("|"), lines[i - 1]
    with pytest.raises(SystemExit, match="continued 5, not 0"):  # stored with M = 5, asked for without
        omega_mc.main(omega_mc.Args(**{**vars(args), "continuations": 0, "report_only": True}))


def test_a_point_keeps_each_continuations_triple_and_one_stored_without_them_gets_them_added(tmp_path, monkeypatch):
    args = continued_toy_study(tmp_path, monkeypatch)
    path = omega_mc.point_path(args.store, "CartPole-v1", 1, 1.0)
    first = omega_mc.load_point(path)
    for name in ("omega", "A_s", "A_l"):  # the triples are the very values whose mean and variance the point holds
        values = first[f"{name}_m"]
        assert values.dtype == np.float32 and values.shape == (6, 5) and (name == "omega" or np.ptp(values) > 0), name
        assert np.array_equal(values.astype(np.float64).mean(1), first[f"E_{name}"]), name
        assert np.array_equal(values.astype(np.float64).var(1, ddof=1), first[f"Var_{name}"]), name
    # a point stored before the triples were kept, its Monte Carlo marked: the rerun adds the same triples and takes
    # the stored A* instead of running the Monte Carlo again
    old = {k: v for k, v in first.items() if not k.endswith("_m")} | {"A_star": first["A_star"] + 1.0}
    omega_mc.save_point(path, old)
    omega_mc.main(args)
    second = omega_mc.load_point(path)
    assert all(np.array_equal(second[k], first[k]) for k in ("omega_m", "A_s_m", "A_l_m"))
    assert np.array_equal(second["A_star"], first["A_star"] + 1.0) and float(second["cpu_rerun"]) > 0
    assert float(second["cpu_mc"]) == float(first["cpu_mc"])
    # a stored point the rerun does not repeat is refused, named, and left as it was
    changed = old | {"E_A_s": old["E_A_s"] + np.eye(1, 6)[0]}
    omega_mc.save_point(path, changed)
    with pytest.raises(SystemExit, match=r"does not repeat the stored point \(E_A_s differs\)"):
        omega_mc.main(args)
    assert "omega_m" not in omega_mc.load_point(path)


def test_an_environment_studied_from_a_later_point_on_has_only_those_points_and_the_page_opens_with_the_test(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(sys, "argv", ["omega_mc.py"])
    monkeypatch.setattr(omega_mc, "FIRST_POINT", {"Acrobot-v1": 1.0})  # as Humanoid-v4 is studied from 50% on
    args = omega_mc.Args(
        envs=("CartPole-v1", "Acrobot-v1"), seeds=(1, 2), budget=2048, points=(0.5, 1.0), samples=6, rollouts=2,
        continuations=3, work_dir=tmp_path / "w", store=tmp_path / "s", report=tmp_path / "OMEGA.md",
        figure=tmp_path / "omega_error.png",
    )  # fmt: skip
    omega_mc.main(args)
    assert sorted(p.name for p in args.store.glob("Acrobot-v1__*")) == [
        "Acrobot-v1__1__1000.json",
        "Acrobot-v1__2__1000.json",
    ]
    text = args.report.read_text()
    first = text.index("## The answer, first: does a sample's own ω help its own advantage?")
    assert first < text.index("## The answer: what ω tracks") and "**The paper predicts aligned < permuted" in text
    part = text[first : text.index("## The answer: what ω tracks")]
    assert "| CartPole-v1 | no win | 2 × 2 |" in part and "| Acrobot-v1 | no win | 1 × 2 |" in part
    assert (
        "| Acrobot-v1 | 100% | 2 |" in part
        and "| Acrobot-v1 | 50% |" not in part
        and "| CartPole-v1 | 50% | 2 |" in part
    )
    assert "| Acrobot-v1 | 50% |" not in text  # no table shows the point it was not studied at


def test_bias_and_variance_by_hand():
    # two samples, M = 4 continuations: bias² = mean((E - A*)² - Var/M - SE²), variance = mean(Var), MSE their sum,
    # direct = mean((estimate - A*)² - SE²)
    from omega import bias as omega_bias

    r = {
        "continued": np.int64(4),
        "A_star": np.array([1.0, -1.0]),
        "se": np.array([0.1, 0.2]),
        "omega": np.array([0.2, 0.9]),
        "E_omega": np.array([0.3, 0.8]),
        "Var_omega": np.array([0.01, 0.02]),
    }
    for k, name in enumerate(omega_estimator.ESTIMATORS):
        r[f"E_{name}"] = np.array([1.5, -1.0 + k])
        r[f"Var_{name}"] = np.array([0.4, 0.8 * (k + 1)])
        r[name] = np.array([2.0, 0.0])
        r[f"{name}_batch_mean"] = np.float64(0.0)
    m = omega_bias.bias_variance(r)
    assert m["bias2 A_s"] == pytest.approx(((0.25 - 0.1 - 0.01) + (0.0 - 0.2 - 0.04)) / 2)
    assert m["var A_l"] == pytest.approx((0.4 + 1.6) / 2) and m["mse A_l"] == pytest.approx(m["bias2 A_l"] + 1.0)
    assert m["bias2 A_l"] == pytest.approx(((0.25 - 0.1 - 0.01) + (1.0 - 0.4 - 0.04)) / 2)
    assert m["direct A"] == pytest.approx(((1.0 - 0.01) + (1.0 - 0.04)) / 2)
    assert m["signal"] == pytest.approx(((1 - 0.01) + (1 - 0.04)) / 2)
    # |bias_s| - |bias_l| = (0.5 - 0.5, 0 - 1) falls as omega rises: r = -1
    assert m["r bias"] == pytest.approx(-1.0)
    # centred: E less the batch mean (0.5 for A_s, 1.0 for A_l): E_s = (1, -1.5), E_l = (0.5, -1), then as bias²
    r |= {"A_s_batch_mean": np.float64(0.5), "A_l_batch_mean": np.float64(1.0)}
    m = omega_bias.bias_variance(r)
    assert m["cbias2 A_s"] == pytest.approx(((0.0 - 0.1 - 0.01) + (0.25 - 0.2 - 0.04)) / 2)
    assert m["cbias2 A_l"] == pytest.approx(((0.25 - 0.1 - 0.01) + (0.0 - 0.4 - 0.04)) / 2)
    assert m["cbias2 A"] == pytest.approx(m["bias2 A"])  # a batch mean of 0 changes nothing
    # centred |bias_s| - |bias_l| = (0 - 0.5, 0.5 - 0) rises with omega: r = +1, against the raw -1
    assert m["r cbias"] == pytest.approx(1.0)
    # pooled over seeds, each seed is centred by its own batch mean
    other = r | {"A_s_batch_mean": np.float64(-2.0)}
    pool = omega_bias.pooled([r, other])
    assert pool["Ec_A_s"].tolist() == pytest.approx([1.0, -1.5, 3.5, 1.0])


def test_the_bias_squared_gap_takes_each_conditional_means_noise_out_and_the_absolute_gap_does_not():
    # E_s - A* = 1 everywhere, E_l - A* = 0.6, 0.5, 0.4 as omega rises, A_l's conditional variance 4, 2, 0 (M = 4):
    # |bias| gap 0.4, 0.5, 0.6 rises with omega; the bias² gap 1 - (b² - Var_l/M) = 1.64, 1.25, 0.84 falls
    from omega import bias as omega_bias

    r = {"continued": np.int64(4), "A_star": np.zeros(3), "se": np.zeros(3), "omega": np.array([0.1, 0.5, 0.9])}
    r |= {"E_omega": r["omega"], "Var_omega": np.zeros(3)}
    for name in omega_estimator.ESTIMATORS:
        r |= {name: np.zeros(3), f"E_{name}": np.ones(3), f"Var_{name}": np.zeros(3), f"{name}_batch_mean": 0.0}
    r |= {"E_A_l": np.array([0.6, 0.5, 0.4]), "Var_A_l": np.array([4.0, 2.0, 0.0])}
    m = omega_bias.bias_variance(r)
    assert m["r bias"] == pytest.approx(1.0) and m["r bias2"] == pytest.approx(-1.0, abs=0.01)
    assert m["r bias2"] == pytest.approx(np.corrcoef(r["omega"], [1.64, 1.25, 0.84])[0, 1])


def test_bias_gap_intervals_take_the_seed_then_the_environment_as_the_unit():
    # per (env, point) the seeds' measures in seed order: a seed's points are averaged first (Fisher's z), then
    # the interval is over seeds; a group's over the environments' means
    from omega import bias as omega_bias

    z = np.tanh
    per = {
        ("E", 0.1): [{"r bias": z(0.1)}, {"r bias": z(0.5)}],
        ("E", 1.0): [{"r bias": z(0.3)}, {"r bias": z(0.7)}],
        ("F", 0.1): [{"r bias": z(-0.2)}, {"r bias": z(-0.4)}],
    }
    assert omega_bias.seed_means(per, "E", "r bias") == pytest.approx([z(0.2), z(0.6)])
    mean, lo, hi = omega_bias.env_unit([omega_bias.seed_means(per, e, "r bias") for e in ("E", "F")])
    # the environments' Fisher means 0.4 and -0.3 (on z): mean 0.05, half-width t(0.975, 1) * std / sqrt(2)
    half = 12.706204736 * np.std([0.4, -0.3], ddof=1) / np.sqrt(2)
    assert (mean, lo, hi) == pytest.approx((z(0.05), z(0.05 - half), z(0.05 + half)))


def test_the_answer_names_the_environments_where_omega_tracks_a_gap():
    # E: A_s's bias grows with omega and A_l's does not (the bias gap rises with omega, as the paper predicts);
    # F: the reverse. Variances equal, so the variance gap is 0 and its correlation undefined.
    from omega import bias as omega_bias

    def run(rising: bool, seed: int) -> dict:
        rng = np.random.default_rng(seed)
        omega = np.linspace(0.0, 1.0, 40)
        r = {"continued": np.int64(4), "omega": omega, "A_star": np.zeros(40), "se": np.full(40, 0.01)}
        r |= {"E_omega": omega, "Var_omega": np.zeros(40)}
        for name in omega_estimator.ESTIMATORS:
            r |= {name: np.zeros(40), f"E_{name}": np.full(40, 0.5), f"Var_{name}": np.ones(40)}
            r[f"{name}_batch_mean"] = np.float64(0.0)
        r["E_A_s"] = (omega if rising else 1 - omega) + 0.05 * rng.standard_normal(40)
        r["E_A_l"] = np.ones(40)
        return r

    results = {"E": {1.0: [run(True, s) for s in range(3)]}, "F": {1.0: [run(False, s) for s in range(3, 6)]}}
    cost = {"E": {"train": 1800.0, "continued": 3600.0}, "F": {"mc": 1800.0, "continued": 1800.0}}
    answer, tables = omega_bias.parts(results, ["E", "F"], [1.0], {"g": ["E", "F"]}, cost)
    text = "\n".join(answer)
    assert "The study cost 2.50 core-hours, 1.50 of them the continuations" in text
    bias = text.split("**Bias.**")[1].split("Centred")[0]
    assert "above 0 beyond noise (the paper's direction) in E; below 0 beyond noise (against it) in F" in bias
    # read against the 6 intervals looked at (the variance gap has none), each side a 2.5% test
    assert (
        "Of the 6 environment × gap intervals, 3 lie above 0 (with the paper: the bias² gap in E; the centred bias² "
        "gap in E; the MSE gap in E) and 3 below (against it: the bias² gap in F; the centred bias² gap in F; the MSE "
        "gap in F). Each side is a 2.5% test: about 0.2 would lie on each by chance alone, 3 or more above with "
        "probability below 0.001, 3 or more below with probability below 0.001 (the gaps of one environment are "
        "correlated, which only widens these chances): beyond chance, so ω tracks, as the paper predicts, the bias² "
        "gap in E; the centred bias² gap in E; the MSE gap in E; and it runs against the paper, beyond chance, for the "
        "bias² gap in F; the centred bias² gap in F; the MSE gap in F. With the environments as the unit, no gap's r "
        "is beyond noise." in text
    )
    # omega = linspace(0, 1, 40): one sample in 40 at 0.99 or above, in each seed of each environment
    assert (
        "ω ≥ 0.99 for 2% (E), 2% (F) of the samples (per point" in text and "in 0 of 2 points for 90% or more" in text
    )
    assert "throughout in 0 of 2." in text and "rests on the other" not in text
    # the variance gap is 0 everywhere: no r, so no interval, and it is said so
    assert "r(ω, variance gap) is without an interval (fewer than two seeds with a defined r) in E and F" in text
    # bias² / MSE of A_l: its bias² 1 (E_A_l = 1, A* = 0) less the noise Var/M + SE², over bias² + Var 1: 43%
    b2 = 1 - 1 / 4 - 0.01**2
    assert f"bias² is {b2 / (b2 + 1):.0%} (E), {b2 / (b2 + 1):.0%} (F) of `A_l`'s MSE" in text
    assert "| E | 3 seeds |" in text and "## Bias and variance apart" in tables
    # the same runs with omega at 1 in 36 samples of 40: that point's deciles differ in samples only
    for runs in results.values():
        for r in runs[1.0]:
            r["omega"] = np.where(np.arange(40) < 4, 0.5, 1.0)
    flat = "\n".join(omega_bias.parts(results, ["E", "F"], [1.0], {"g": ["E", "F"]})[0])
    assert (
        "ω ≥ 0.99 for 90% (E), 90% (F) of the samples (per point" in flat and "in 2 of 2 points for 90% or more" in flat
    )
    assert "the top decile is at ω ≥ 0.99 throughout in 2 of 2." in flat and "In E, ω ≥ 0.99 for 90% of the" in flat
    # top decile: A_s's bias (E: omega near 1; F: 1 - omega near 0) against A_l's 1 and the fused A's 0.5
    # and said to be what it is: a level every decile shares (A_l's bias² 0.75 above A_s's in each, omega's lowest
    # included), and a fused A that is A_l where the top decile sits at omega 1 (here in none of the 2 cells)
    assert "`A_l`'s bias is below `A_s`'s in 0 of 2 environment × point cells (0 centred); but it is above" in text
    assert "above `A_s`'s in 20 of all 20 ω-decile cells, the lowest deciles included, so this count would" in text
    assert "The fused `A`'s MSE below both parts' (1 of 2) cannot happen where the top decile is at ω ≥ 0.99 " in text
    assert "throughout (0 of 2 cells)" in text and "throughout (2 of 2 cells)" in flat


def test_the_measured_cost_is_set_beside_the_estimate_scaled_to_the_studys_m_and_seeds(tmp_path):
    from omega import sections as omega_sections

    kept = tmp_path / "estimate.md"
    kept.write_text(
        "Estimated CPU of the study at 3 seed(s), points 0.1 and M = 8 continuations, in core-minutes: ...\n"
        "| environment | samples × rollouts | training | batches | Monte Carlo | continuations | total |\n"
        "|---|---|---|---|---|---|---|\n| CartPole-v1 | 256 × 48 | 2.0 | 0.5 | 20.0 | 3.0 | 25.5 |\n"
        "| all | | 2.0 | 0.5 | 20.0 | 3.0 | 25.5 |\n"
    )
    args = omega_mc.Args(seeds=(1, 2), continuations=32, estimate_files=(kept,))
    cost = {"CartPole-v1": {"train": 60.0, "collect": 6.0, "mc": 600.0, "continued": 240.0}}  # seconds
    settings = {"CartPole-v1": {"samples": 256, "rollouts": 48}}
    rows = [row for row in omega_sections.cost_table(args, settings, cost) if row.startswith("| ")]
    # measured 1.0 + 0.1 + 10.0 + 4.0 = 15.1 core-minutes; estimated (2 + 0.5 + 20 + 3 * 32 / 8) * 2 / 3 = 23.0;
    # the file's own 'all' row (its environments, not the study's) is not read
    assert rows[1:] == [
        "| CartPole-v1 | 1.0 | 0.1 | 10.0 | 4.0 | 15.1 | 23.0 |",
        "| all | 1.0 | 0.1 | 10.0 | 4.0 | 15.1 | 23.0 |",
    ]
    # why M: twice the continuations would add 3 x 32 / 8 x 2 / 3 = 8 core-minutes, still far below the budget
    why = omega_sections.cost_table(args, settings, cost)[-2]
    assert why == (
        "Why M = 32: the projection is 0.38 core-hours at it and 0.52 at 64, so it is not the largest power of two "
        "within the issue's budget of about 6 core-hours."
    )
    kept.write_text(kept.read_text().replace("| 3.0 | 25.5 |", "| 100.0 | 122.5 |"))  # (22.5 + 400) x 2 / 3 = 281.7
    assert omega_sections.cost_table(args, settings, cost)[-2] == (
        "Why M = 32: the projection is 4.69 core-hours at it and 9.14 at 64, so it is the largest power of two within "
        "the issue's budget of about 6 core-hours."
    )
    # a second file's environment, added on a budget of its own, is projected apart and left out of why M
    wins = tmp_path / "wins.md"
    wins.write_text(kept.read_text().replace("CartPole-v1", "Acrobot-v1"))  # 281.7 core-minutes at M = 32
    both = omega_mc.Args(seeds=(1, 2), continuations=32, estimate_files=(kept, wins))
    settings2 = settings | {"Acrobot-v1": {"samples": 256, "rollouts": 48}}
    assert omega_sections.cost_table(both, settings2, cost | {"Acrobot-v1": cost["CartPole-v1"]})[-2] == (
        "Why M = 32: the projection is 4.69 core-hours at it and 9.14 at 64 for CartPole-v1, so it is the largest power "
        "of two within the issue's budget of about 6 core-hours; Acrobot-v1, added later on a budget of its own, "
        "was projected at the same M (4.69 core-hours)."
    )
    other = {"CartPole-v1": {"samples": 256, "rollouts": 192}}  # timed at other rollouts: no projection
    assert omega_sections.cost_table(args, other, cost)[5].endswith("| 15.1 | – |")
    missing = omega_mc.Args(seeds=(1, 2), continuations=32, estimate_files=(tmp_path / "none.md",))
    assert omega_sections.cost_table(missing, settings, cost)[4] == "| CartPole-v1 | 1.0 | 0.1 | 10.0 | 4.0 | 15.1 |"


def test_the_noise_table_by_hand():
    from omega import sections as omega_sections

    results = {"E": {1.0: [{"A_star": np.array([3.0, 1.5, -1.0, 0.0]), "se": np.array([1.0, 1.0, 0.4, 0.0])}]}}
    settings = {"E": {"rollouts": 32}}
    cost = {"E": {"mc": 900.0, "collect": 600.0, "continued": 2400.0, "train": 7200.0}}
    row = omega_sections.noise_section(results, ["E"], settings, cost)[-2]
    # resolved at 2 SE: 3 and -1 (50%); at 1 SE also 1.5 (75%); mean A*² (9 + 2.25 + 1) / 4;
    # recomputing at 4x: 4 x 900 s of Monte Carlo + the batches 600 s + continuations 2400 s, not training = 1.83 h
    assert row == "| E | 32 + 32 | 50% | 75% | 3.062 | 0.540 | – | 1.83 |"
    # an environment whose signs are resolved for at most 15% is named, with what 4x its rollouts would cost
    results["F"] = {1.0: [{"A_star": np.array([3.0] + [0.0] * 9), "se": np.ones(10)}]}
    cost = {"E": {"mc": 1200.0, "train": 0.0}, "F": {"mc": 6000.0, "train": 3600.0}}
    text = "\n".join(omega_sections.noise_section(results, ["E", "F"], settings | {"F": {"rollouts": 32}}, cost))
    assert (
        "In F `A*`'s sign is resolved for at most 15%" in text
        and "would cost 6.67 core-hours in F on top of this study's 3.00" in text
    )
    assert "past the issue's budget of about 6 core-hours, so not run." in text
    # two such environments: each one's cost, their sum, and what the cheaper alone would bring the study to
    results["G"], cost["G"] = results["F"], {"mc": 1800.0}
    text = "\n".join(
        omega_sections.noise_section(
            results, ["E", "F", "G"], settings | {"F": settings["E"], "G": settings["E"]}, cost
        )
    )
    assert (
        "In F and G" in text
        and "cost 6.67 core-hours in F and 2.00 in G (8.67 together) on top of this study's 3.50" in text
    )
    assert "so not run (alone, F would bring it to 10.17, G would bring it to 5.50)" in text
    # with continuations: which noise is the larger, Var(A_l)/M (here 8 / 4 = 2) or SE² (1 in F, 0.25 in H)
    more = {"continued": 4, "Var_A_l": np.full(10, 8.0)}
    results["F"][1.0][0] |= more
    results["H"] = {1.0: [{"A_star": np.full(10, 3.0), "se": np.full(10, 0.5), **more, "Var_A_l": np.full(10, 0.5)}]}
    text = "\n".join(
        omega_sections.noise_section(
            results, ["F", "H"], settings | {"F": settings["E"], "H": settings["E"]}, cost | {"H": {"mc": 0.0}}
        )
    )
    assert "Var(A_l)/M against SE²: the rollouts in H; the continuations in F (where it is the continuations" in text
    # within the budget: said worth running
    text = "\n".join(omega_sections.noise_section(results, ["G"], settings | {"G": settings["E"]}, {"G": cost["G"]}))
    assert "cost 2.00 core-hours in G on top of this study's 0.50: within the issue's budget" in text


def test_the_cost_projection_by_hand():
    # one seed's two points timed at 4 samples: the batches count once a point, Monte Carlo and continuations per
    # sample x the study's 10 samples; everything x 3 seeds, training too
    timed = [
        dict(omega=np.zeros(4), cpu_collect=2.0, cpu_mc=8.0, cpu_continued=4.0),
        dict(omega=np.zeros(4), cpu_collect=3.0, cpu_mc=12.0, cpu_continued=0.0),
    ]
    cost = omega_mc.projected(timed, train_cpu=50.0, seeds=3, samples=10)
    assert cost == {"train": 150.0, "collect": 15.0, "mc": 3 * (2.0 + 3.0) * 10, "continued": 3 * 1.0 * 10}
    assert omega_mc.projected(timed[1:], 50.0, 1, 4)["continued"] == 0.0  # a point without continuations


def test_the_estimate_times_the_study_and_the_study_reuses_its_training(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["omega_mc.py"])
    args = omega_mc.Args(
        envs=("CartPole-v1",), seeds=(1, 2), budget=2048, points=(0.5, 1.0), samples=6, rollouts=2, continuations=3,
        work_dir=tmp_path / "w", store=tmp_path / "s", report=tmp_path / "OMEGA.md", figure=tmp_path / "omega_error.png", estimate=2,
    )  # fmt: skip
    omega_mc.main(args)
    out = capsys.readouterr().out
    assert "Estimated CPU of the study at 2 seed(s), points 0.5, 1 and M = 3 continuations" in out
    assert "| CartPole-v1 | 6 × 2 | " in out and "the continuations add" in out
    assert not args.store.exists() and not args.report.exists()  # nothing stored but the training run
    kept = sorted((args.work_dir / "train").glob("*/omega_*.pt"))
    assert [f.name for f in kept] == ["omega_0500.pt", "omega_1000.pt"]
    stamps, cpu = [f.stat().st_mtime_ns for f in kept], torch.load(kept[0], weights_only=True)["cpu_train"]
    assert cpu > 0
    omega_mc.main(omega_mc.Args(**{**vars(args), "estimate": 0}))
    assert [f.stat().st_mtime_ns for f in kept] == stamps  # seed 1 not trained again
    stored = omega_mc.load_point(omega_mc.point_path(args.store, "CartPole-v1", 1, 0.5))
    assert float(stored["cpu_train"]) == pytest.approx(cpu / 2)  # ... and its training counted in the study's cost
    # a run kept before runs recorded their CPU is reused, not trained again; the estimate says its training is unknown
    for f in kept:
        torch.save({k: v for k, v in torch.load(f, weights_only=True).items() if k != "cpu_train"}, f)
    stamps = [f.stat().st_mtime_ns for f in kept]
    omega_mc.main(args)
    assert [
        f.stat().st_mtime_ns for f in kept
    ] == stamps and "| CartPole-v1 | 6 × 2 | nan | " in capsys.readouterr().out
    for bad, message in (({"estimate": -1}, "--estimate must be"), ({"continuations": 1}, "--continuations must be")):
        with pytest.raises(SystemExit, match=message):
            omega_mc.main(omega_mc.Args(**{**vars(args), **bad}))


def test_an_interval_is_placed_against_zero_in_words():
    from omega.sections import side

    assert side(0.1, 0.01, 0.2) == "above 0 beyond noise" and side(-0.1, -0.2, -0.01) == "below 0 beyond noise"
    assert side(0.0, -0.1, 0.1) == "within noise" and side(0.1, math.nan, math.nan) == "without an interval"
