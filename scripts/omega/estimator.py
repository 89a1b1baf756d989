"""The Monte Carlo estimator of scripts/omega_mc.py, the study of whether CAPO's omega tracks the true advantage (its
docstring says how): environments whose state is copied exactly (Sim, make_sim, check_restorable), a checkpoint's
policy and critic with its normalisation frozen (Policy, load_policy), the rollout batch as training collects it
(collect) with the training script's estimators on it (estimators), and A* = Q(s, a) - V(s) by paired Monte Carlo
rollouts from copies of the batch's states (verify, mc_advantages). measure_point does all of it at one checkpoint."""

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from machinery import ETA, RunningMeanStd, clip10  # noqa: E402 (the training scripts' normalisation)
from omega.sim import NOT_RESTORABLE, Sim, make_sim, refuse, same_step  # noqa: E402

# A MuJoCo copy holds about 1 MiB (its own model and data): all 2 x 128 x 32 rollouts' copies at once took 10-14 GB per
# process, so MuJoCo's Monte Carlo runs 16 samples (1,024 copies) at a time; classic control's copies are small.
MUJOCO_COPIES = 1024
ESTIMATORS = ("A_s", "A_l", "A", "GAE(0.95)")


# --- one point of one run --------------------------------------------------------------------------------------------
def measure_point(
    module,
    env_id: str,
    state: dict,
    args_train,
    samples: int,
    rollouts: int,
    h: int,
    seed: int,
    continued: int = 0,
    truth: dict | None = None,
) -> dict:
    """The batch, the estimators and A* at one checkpoint; per-sample arrays of the picked samples. With `continued`
    M > 0 also each estimator's conditional mean E_<name> and variance Var_<name> (ddof 1) given the sample's state and
    action, from M continuations of the batch from it (continuations), and each continuation's own omega, A_s and A_l
    (omega_m, A_s_m, A_l_m: samples x M, float32 as the script computes them). `truth`: a stored point's A_star, se
    and cpu_mc, taken instead of the Monte Carlo (the caller checks that the batch is the stored one)."""
    policy = load_policy(module, env_id, state)
    N, T = args_train.num_envs, args_train.num_steps
    sims = [make_sim(env_id) for _ in range(N)]
    rng = np.random.default_rng(np.random.SeedSequence(seed).generate_state(1)[0])
    limit = sims[0].max_steps or T
    burn_in = [int(b) for b in rng.integers(0, limit, size=N)]
    flat = rng.choice(T * N, size=min(samples, T * N), replace=False)
    picks = sorted((int(f // N), int(f % N)) for f in flat)
    started = time.process_time()
    batch, snapshots, episode_returns = collect(
        policy, sims, T, burn_in, set(picks), seed, getattr(args_train, "truncation", "bootstrap") == "bootstrap"
    )
    est = estimators(module, batch, args_train.gamma, args_train.lambda_s, args_train.lambda_l, args_train.window)
    snaps = [snapshots[p] for p in picks]
    verify(snaps, env_id)
    collected = time.process_time()
    if truth is None:
        copies = MUJOCO_COPIES if snaps and snaps[0].sim.mujoco else None
        a_star, se, _, _ = mc_advantages(policy, snaps, args_train.gamma, h, rollouts, seed + 1, copies)
    else:
        a_star, se = truth["A_star"], truth["se"]
    mc_done = time.process_time()
    bootstrap = getattr(args_train, "truncation", "bootstrap") == "bootstrap"
    runs = (
        [
            continuations(policy, module, snap, T - t, continued, seed + 2 + k, args_train, bootstrap)
            for k, (snap, (t, _)) in enumerate(zip(snaps, picks))
        ]
        if continued
        else []
    )
    for snap in snaps:
        snap.sim.release()
    t_idx, i_idx = np.array([p[0] for p in picks]), np.array([p[1] for p in picks])
    out = {name: est[name].numpy()[t_idx, i_idx].astype(np.float64) for name in ("delta", "omega") + ESTIMATORS}
    for name in ESTIMATORS:  # the batch mean Eq. 15 subtracts, over the whole batch
        out[f"{name}_batch_mean"] = np.float64(est[name].double().mean())
    out.update(
        A_star=a_star,
        se=se,
        t=t_idx,
        column=i_idx,
        global_step=np.int64(state["global_step"]),
        episode_returns=np.asarray(episode_returns, dtype=np.float64),
        cpu_collect=np.float64(collected - started),
        cpu_mc=np.float64(mc_done - collected) if truth is None else truth["cpu_mc"],
    )
    if continued:
        for name in ("omega", *ESTIMATORS):
            values = np.stack([run[name] for run in runs])  # (samples, M)
            out[f"E_{name}"], out[f"Var_{name}"] = values.mean(1), values.var(1, ddof=1)
            if name in ("omega", "A_s", "A_l"):  # float32 in the script: exact as float32
                out[f"{name}_m"] = values.astype(np.float32)
        out.update(continued=np.int64(continued), cpu_continued=np.float64(time.process_time() - mc_done))
    return out


# --- the policy and critic at one point of training ------------------------------------------------------------------
class Policy:
    """An Agent of the training script with the checkpoint's observation and reward normalisation, frozen. The
    statistics are one set (a run's, the default) or one per env column (--norm-stats env); `groups` names each
    row's set (its env column) where there are several."""

    def __init__(self, agent, obs_rms: dict | None, return_rms: dict | None, obs_shape: tuple):
        self.agent = agent  # no dropout or batch norm: eval() would change nothing
        self.discrete = hasattr(agent, "actor")
        self.obs_rms, self.return_rms = (
            frozen(rms, shape) for rms, shape in ((obs_rms, tuple(obs_shape)), (return_rms, ()))
        )

    @property
    def sets(self) -> int:
        """How many sets of statistics (1 without normalisation)."""
        return max([rms.groups for rms in (self.obs_rms, self.return_rms) if rms is not None] + [1])

    @staticmethod
    def group(rms: RunningMeanStd, groups):
        """Each row's set of statistics: None (one set, which broadcasts) or its env column."""
        if rms.groups == 1:
            return None
        if groups is None:
            raise ValueError("per-env statistics need each row's env column")
        return np.asarray(groups)

    def obs(self, raw: np.ndarray, groups=None) -> torch.Tensor:
        """Observations as training feeds them to the networks (machinery's normalisation, with --norm-obs)."""
        if self.obs_rms is None:
            return torch.from_numpy(np.asarray(raw).astype(np.float32))
        return torch.from_numpy(self.obs_rms.normalize(raw, self.group(self.obs_rms, groups)))

    def reward(self, reward, groups=None):
        """Rewards as training trains on them (scaled by the return std, clipped to 10, with --norm-reward)."""
        if self.return_rms is None:
            return reward
        group = self.group(self.return_rms, groups)
        return clip10(reward / np.sqrt((self.return_rms.var[0] if group is None else self.return_rms.var[group]) + ETA))

    def value(self, raw: np.ndarray, groups=None) -> np.ndarray:
        with torch.no_grad():
            return self.agent.get_value(self.obs(raw, groups)).double().numpy()

    def noise(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """Standard Gumbel noise per action (discrete) or standard normal noise per action dimension (continuous)."""
        if self.discrete:
            u = torch.rand(n, self.agent.actor[-1].out_features, generator=generator).clamp_(1e-12, 1 - 1e-7)
            return -torch.log(-torch.log(u))
        return torch.randn(n, self.agent.actor_mean[-1].out_features, generator=generator)

    def sample(self, raw: np.ndarray, noise: torch.Tensor, groups=None) -> np.ndarray:
        """Actions drawn from the policy with the given noise: argmax(logits + Gumbel) ~ Categorical(softmax(logits)),
        mean + std * normal ~ the Gaussian policy. The same noise gives the same action (common random numbers)."""
        with torch.no_grad():
            x = self.obs(raw, groups)
            if self.discrete:
                return torch.argmax(self.agent.actor(x) + noise, dim=-1).numpy()
            return (self.agent.actor_mean(x) + torch.exp(self.agent.actor_logstd) * noise).numpy()


def frozen(stats: dict | None, shape: tuple) -> RunningMeanStd | None:
    """A checkpoint's normalisation statistics (one set, or one per env column) as machinery's RunningMeanStd."""
    if stats is None:
        return None
    var = np.asarray(stats["var"], dtype=np.float64).reshape((-1,) + shape)
    rms = RunningMeanStd(shape, len(var))
    rms.var = var
    if "mean" in stats:  # the reward scale reads only the variance
        rms.mean = np.asarray(stats["mean"], dtype=np.float64).reshape((-1,) + shape)
    return rms


def load_policy(module, env_id: str, state: dict) -> Policy:
    """The Agent and the normalisation statistics of a checkpoint written by one training run (--num-seeds 1)."""
    sim = make_sim(env_id)
    obs_shape = sim.core.observation_space.shape
    space = sim.core.action_space
    agent = module.Agent(int(np.prod(obs_shape)), int(space.n) if sim.discrete else int(np.prod(space.shape)))
    try:
        agent.load_state_dict({k: v for k, v in state["params"].items()})
        rollout = state["rollout"]
        return Policy(agent, rollout.get("obs_rms"), rollout.get("return_rms"), obs_shape)
    except (KeyError, RuntimeError, TypeError, AttributeError, ValueError) as e:
        refuse(
            f"a checkpoint of {env_id} does not hold the Agent's parameters and normalisation statistics as this tool "
            f"reads them ({type(e).__name__}); the checkpoint format of {module.__name__}.py has changed."
        )


# --- the batch, as training collects it ------------------------------------------------------------------------------
@dataclass
class Snapshot:
    sim: Sim  # the environment's state before the step
    raw_obs: np.ndarray  # its observation
    action: np.ndarray  # the action the batch took there
    column: int = 0  # its env column (its normalisation statistics with --norm-stats env)
    step: tuple = ()  # what the batch's step gave: (next obs, reward, terminated, truncated)


def collect(
    policy: Policy,
    sims: list[Sim],
    num_steps: int,
    burn_in: list[int],
    picks: set,
    seed: int,
    bootstrap_truncation: bool = True,
):
    """One (num_steps, len(sims)) batch with the keys and meaning of the training script's collect (its rollout loop), the
    snapshots of the samples `picks` ({(t, column)}), and the raw returns of the episodes that ended."""
    torch.manual_seed(seed)
    agent, n = policy.agent, len(sims)
    if policy.sets not in (1, n):
        refuse(f"the checkpoint holds {policy.sets} sets of normalisation statistics for {n} env columns.")
    columns = np.arange(n)
    raw = np.stack([s.reset(seed=seed + 1 + i) for i, s in enumerate(sims)])
    episode_return, returns = np.zeros(n), []

    def advance(i, action):
        obs, reward, term, trunc = sims[i].step(action)
        episode_return[i] += reward
        if term or trunc:
            returns.append(episode_return[i])
            episode_return[i] = 0.0
        return obs, reward, term, trunc

    with torch.no_grad():
        for k in range(max(burn_in, default=0)):  # each column its own number of steps, so the episodes have all ages
            action = agent.act(policy.obs(raw, columns))[0].numpy()
            for i in np.flatnonzero(np.asarray(burn_in) > k):
                obs, _, term, trunc = advance(i, action[i])
                raw[i] = sims[i].reset() if term or trunc else obs
        returns.clear()  # count the episodes of the batch only
        shape = raw.shape[1:]
        obs_buf = torch.zeros((num_steps, n) + shape)
        rewards, final_values = np.zeros((num_steps, n), dtype=np.float32), np.zeros((num_steps, n), dtype=np.float32)
        terminated, truncated = np.zeros((num_steps, n), dtype=bool), np.zeros((num_steps, n), dtype=bool)
        actions, logprobs, values, snapshots = [], [], [], {}
        for t in range(num_steps):
            x = policy.obs(raw, columns)
            obs_buf[t] = x
            action, logprob, value = agent.act(x)
            actions.append(action), logprobs.append(logprob), values.append(value)
            a = action.numpy()
            cut, finals = [], []
            for i in range(n):
                if (t, i) in picks:
                    snapshots[(t, i)] = Snapshot(sims[i].copy(), raw[i].copy(), a[i].copy(), i)
                obs, reward, term, trunc = advance(i, a[i])
                if (t, i) in picks:
                    snapshots[(t, i)].step = (np.array(obs), reward, term, trunc)
                rewards[t, i] = policy.reward(np.float64(reward), i)
                if not bootstrap_truncation:
                    term = term or trunc
                terminated[t, i], truncated[t, i] = term, trunc
                if trunc and not term:
                    cut.append(i), finals.append(obs)
                raw[i] = sims[i].reset() if term or trunc else obs
            if cut:  # time limit: bootstrap from the true final observation, not the reset one
                final_values[t, cut] = agent.get_value(policy.obs(np.stack(finals), cut)).numpy()
        values.append(agent.get_value(policy.obs(raw, columns)))
    values = torch.stack(values)
    terminated, truncated = torch.from_numpy(terminated), torch.from_numpy(truncated)
    next_values = torch.where(truncated & ~terminated, torch.from_numpy(final_values), values[1:])
    batch = dict(
        obs=obs_buf,
        actions=torch.stack(actions),
        logprobs=torch.stack(logprobs),
        rewards=torch.from_numpy(rewards),
        values=values[:-1],
        next_values=next_values,
        terminated=terminated.float(),
        episode_ends=(terminated | truncated).float(),
    )
    return batch, snapshots, returns


def estimators(
    module, batch: dict, gamma: float, lambda_s: float, lambda_l: float, window: int, gae_lambda: float = 0.95
) -> dict:
    """Per sample, with the training script's own functions, in main()'s order: delta (Eq. 9), omega (Eq. 10-11),
    A_s and A_l (Eq. 12-13), CAPO's fused A (Eq. 14) and GAE(gae_lambda) (PPO's)."""
    ends = batch["episode_ends"]
    deltas = module.td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], gamma)
    adv_s, adv_l = module.gae(deltas, ends, gamma, lambda_s), module.gae(deltas, ends, gamma, lambda_l)
    omega = module.temporal_coherence(deltas, ends, window)
    return {
        "delta": deltas,
        "omega": omega,
        "A_s": adv_s,
        "A_l": adv_l,
        "A": module.fuse_advantages(adv_s, adv_l, omega),
        "GAE(0.95)": module.gae(deltas, ends, gamma, gae_lambda),
    }


# --- the truth, by Monte Carlo ---------------------------------------------------------------------------------------
def verify(snapshots: list[Snapshot], env_id: str) -> None:
    """Each copy, stepped with the batch's action, must repeat the batch's step bit for bit."""
    for snap in snapshots:
        twin = snap.sim.copy()
        repeated = same_step(twin.step(snap.action), snap.step)
        twin.release()
        if not repeated:
            refuse(NOT_RESTORABLE.format(env_id=env_id, why="a copy of a batch state did not repeat the batch's step"))


def mc_advantages(
    policy: Policy,
    snapshots: list[Snapshot],
    gamma: float,
    h: int,
    rollouts: int,
    seed: int,
    max_copies: int | None = None,
):
    """A*(s, a) = Q(s, a) - V(s) for each snapshot, with its standard error: `rollouts` pairs of rollouts from copies
    of the state, one taking the snapshot's action first (Q), one sampling it (V); both to the episode's end or h
    steps, a time limit or the cut bootstrapped with the critic; pair j shares its random numbers after the first
    action (and its environment random stream). At most `max_copies` environment copies live at once: the samples go
    in chunks, each drawing the random numbers one pass of all would (mc_returns). Returns (A*, SE, Q, V), the last
    two as the (n, rollouts) returns."""
    n, R = len(snapshots), rollouts
    per = max(1, max_copies // (2 * R)) if max_copies else n
    parts = [mc_returns(policy, snapshots, range(a, min(n, a + per)), gamma, h, R, seed) for a in range(0, n, per)]
    q, v = (np.concatenate(side) for side in zip(*parts))
    diff = q - v
    se = diff.std(1, ddof=1) / math.sqrt(R) if R > 1 else np.full(n, np.inf)
    return diff.mean(1), se, q, v


def mc_returns(policy: Policy, snapshots: list[Snapshot], chunk: range, gamma: float, h: int, R: int, seed: int):
    """The (len(chunk), R) Q and V returns of the samples `chunk` of `snapshots`. Every step draws the noise of all
    the samples' rollouts and uses the chunk's rows, so the chunks of a split give the random numbers of one pass."""
    n, snaps = len(snapshots), [snapshots[i] for i in chunk]
    M = 2 * len(snaps) * R  # copy m = 2 (i R + j) + side: side 0 the Q rollout, 1 the V rollout of pair j of sample i
    rows = slice(chunk.start * R, chunk.stop * R)  # the chunk's pairs i R + j in a step's noise
    seeds = np.random.SeedSequence(seed).generate_state(n * R)
    sims = []
    for i in chunk:
        for j in range(R):
            for _ in range(2):
                sim = snapshots[i].sim.copy()
                sim.core.np_random = np.random.Generator(np.random.PCG64(int(seeds[i * R + j])))
                sims.append(sim)
    raw = np.repeat(np.stack([s.raw_obs for s in snaps]), 2 * R, axis=0)
    group = np.repeat([s.column for s in snaps], 2 * R)
    generator = torch.Generator().manual_seed(int(seed))
    returns, discount, alive = np.zeros(M), np.ones(M), np.ones(M, dtype=bool)
    for k in range(h):
        live = np.flatnonzero(alive)
        if not len(live):
            break
        if k == 0:  # Q: the batch's action; V: one of its own, with noise of its own
            actions = np.repeat(np.stack([s.action for s in snaps]), 2 * R, axis=0)
            own = np.arange(1, M, 2)
            actions[own] = policy.sample(raw[own], policy.noise(n * R, generator)[rows], group[own])
        else:
            shared = policy.noise(n * R, generator)[rows].repeat_interleave(2, dim=0)  # pair j's two rollouts alike
            actions = np.zeros((M,) + actions.shape[1:], dtype=actions.dtype)
            actions[live] = policy.sample(raw[live], shared[live], group[live])
        rewards, boot = np.zeros(len(live)), []
        for r, m in enumerate(live):
            obs, rewards[r], term, trunc = sims[m].step(actions[m])
            raw[m] = obs
            if term or trunc:
                alive[m] = False
                if not term:
                    boot.append(m)
        returns[live] += discount[live] * policy.reward(rewards, group[live])
        discount[live] *= gamma
        if boot:
            returns[boot] += discount[boot] * policy.value(raw[boot], group[boot])
    rest = np.flatnonzero(alive)
    if len(rest):  # the cut at h: the critic's value of where the rollout got to
        returns[rest] += discount[rest] * policy.value(raw[rest], group[rest])
    for sim in sims:
        sim.release()
    return returns[0::2].reshape(len(snaps), R), returns[1::2].reshape(len(snaps), R)


# --- the estimators' conditional means and variances (issue 34) -----------------------------------------------------
def continuations(
    policy: Policy,
    module,
    snap: Snapshot,
    remaining: int,
    M: int,
    seed: int,
    args_train,
    bootstrap_truncation: bool = True,
    gae_lambda: float = 0.95,
) -> dict[str, np.ndarray]:
    """M independent continuations of the batch from one sample: the batch's action first, then the policy, each from
    a copy of the state with an environment random stream of its own, to the episode's end or the batch's
    (`remaining` steps, the sample's own included), a time limit and the batch's end bootstrapped with the critic as
    collect does. Returns each estimator at the sample in each continuation, computed by the training script's own
    functions over the continuation as a batch column (estimators): M values per name, whose mean is
    E[estimator | s, a] and whose variance is its conditional variance. Steps after an episode's end are never
    needed: every estimator is cut there."""
    sims = []
    for stream in np.random.SeedSequence(seed).generate_state(M):
        sim = snap.sim.copy()
        sim.core.np_random = np.random.Generator(np.random.PCG64(int(stream)))
        sims.append(sim)
    raw, group = np.repeat(snap.raw_obs[None], M, axis=0), np.full(M, snap.column)
    generator = torch.Generator().manual_seed(int(seed))
    rewards, values, next_values = (np.zeros((remaining, M), dtype=np.float32) for _ in range(3))
    terminated, ends = np.zeros((remaining, M), dtype=bool), np.ones((remaining, M), dtype=bool)
    alive = np.ones(M, dtype=bool)
    values[0] = policy.value(raw, group)
    for k in range(remaining):
        live = np.flatnonzero(alive)
        if not len(live):
            break
        if k == 0:
            actions = np.repeat(snap.action[None], M, axis=0)
        else:
            values[k, live] = next_values[k - 1, live]
            actions = policy.sample(raw, policy.noise(M, generator), group)  # all M drawn: one stream whoever ended
        for m in live:
            obs, reward, term, trunc = sims[m].step(actions[m])
            rewards[k, m] = policy.reward(np.float64(reward), snap.column)
            if not bootstrap_truncation:
                term = term or trunc
            terminated[k, m], ends[k, m], raw[m] = term, term or trunc, obs
            if term or trunc:
                alive[m] = False
                if trunc and not term:  # time limit: the true final observation's value
                    next_values[k, m] = policy.value(obs[None], group[m : m + 1])[0]
        if len(on := np.flatnonzero(alive)):
            next_values[k, on] = policy.value(raw[on], group[on])
    for sim in sims:
        sim.release()
    column = dict(
        rewards=torch.from_numpy(rewards),
        values=torch.from_numpy(values),
        next_values=torch.from_numpy(next_values),
        terminated=torch.from_numpy(terminated).float(),
        episode_ends=torch.from_numpy(ends).float(),
    )
    est = estimators(
        module, column, args_train.gamma, args_train.lambda_s, args_train.lambda_l, args_train.window, gae_lambda
    )
    return {name: est[name][0].double().numpy() for name in ("delta", "omega", *ESTIMATORS)}
