"""Does omega measure what the paper says it measures? CAPO's advantage estimators against Monte Carlo truth (issue 18).

    python scripts/omega_mc.py                  # trains, estimates, writes benchmark/OMEGA.md and benchmark/figures/omega_error.png
    python scripts/omega_mc.py --report-only    # the report again from the stored samples (runs/omega/mc/)
    python scripts/omega_mc.py --envs CartPole-v1 --seeds 1 --budget 8192 --samples 16 --rollouts 4 \
        --work-dir /tmp/omega --report /tmp/omega/OMEGA.md --figure /tmp/omega/omega_error.png   # a quick look

The paper's claim (Section 3): where the TD residuals of a window agree in sign (omega near 1) the long-horizon
advantage A_l is the more reliable estimate, where they cancel (omega near 0) the short-horizon A_s is. Tested here
directly, on environments whose state can be copied exactly:

1. Training. For each environment and seed, one CAPO run of the training script's own main() (the presets' flags,
   the budget below), written with --checkpoint-every; the checkpoint it writes at 10%, 30%, 60% and 100% of the
   budget is kept (the run itself is one uninterrupted run, the learning-rate annealing included).
2. The batch. At each kept point, the policy and critic collect one rollout batch as training does (num_envs columns
   x num_steps steps, a time limit bootstraps from V(final obs), a termination does not, the normalisation statistics
   frozen at the checkpoint's). Each column first runs a random number of steps (uniform below the time limit) under
   the policy, so the batch meets episodes at all their ages, as training's running environments do. Per sample the
   training script's own functions give delta, omega, A_s (lambda_s), A_l (lambda_l), the fused A, and GAE(0.95)
   (PPO's estimator, on CAPO's critic and batch).
3. The truth. For `samples` random samples of the batch, A*(s, a) = Q(s, a) - V(s) under the same policy, by Monte
   Carlo from copies of the environment's exact state: `rollouts` rollouts that take the batch's action a first (Q),
   and `rollouts` that sample the first action from the policy (V), each to the episode's end or to h steps with
   gamma^h <= 0.05, a cut or a time limit bootstrapped with the critic (as training does), rewards scaled as training
   scales them. Rollout j of Q and rollout j of V share their random numbers after the first action (common random
   numbers: the classic-control environments are deterministic, so where the first actions agree the two returns
   are equal and cancel); A* is the mean of the n paired differences, its standard error their std / sqrt(n). Every
   copy is checked: the copy stepped with the batch's action must repeat the batch's step bit for bit.
4. Measures, per environment x point x seed: each estimator's mean squared error against A*, its sign agreement with
   A* (the estimator centred by its batch mean, as Eq. 15 centres it before the gradient sees it; only samples whose
   A* sign is resolved, |A*| > 2 SE), both by omega decile; the correlation between omega and
   D = |A_s - A*| - |A_l - A*| (the paper predicts positive) with a 95% t interval over seeds.
"""

import contextlib
import copy
import io
import math
import os
import shutil
import sys
import threading
import time
import tomllib
import zlib
from dataclasses import dataclass, fields
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import load_script  # noqa: E402 (the one loader of the training scripts)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from machinery import ETA, RunningMeanStd, clip10  # noqa: E402 (the training scripts' normalisation)

ROOT = Path(__file__).resolve().parent.parent
ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCarContinuous-v0")
# MuJoCo: 30% of the sweep's 1M, to keep the study near 3 core-hours
BUDGETS = {
    "CartPole-v1": 200_000,
    "Acrobot-v1": 200_000,
    "MountainCarContinuous-v0": 100_000,
    "Hopper-v4": 300_000,
    "HalfCheetah-v4": 300_000,
}
# Samples per point and Monte Carlo rollouts per sample by default; on MuJoCo (Sim.mujoco) fewer, since its steps are
# 10-50x classic control's and its rollouts run the full horizon h = 299 while the policy stays up. At 128 x 32
# Hopper-v4 and HalfCheetah-v4 cost 113 core-minutes in OMEGA.md (2026-12-18, a resumed seed's training uncounted); their
# standard errors are sqrt(48/32) = 1.22x the classic ones and their deciles hold half the samples.
COUNTS, MUJOCO_COUNTS = (256, 48), (128, 32)
# A MuJoCo copy holds about 1 MiB (its own model and data): all 2 x 128 x 32 rollouts' copies at once took 10-14 GB per
# process, so MuJoCo's Monte Carlo runs 16 samples (1,024 copies) at a time; classic control's copies are small.
MUJOCO_COPIES = 1024
ESTIMATORS = ("A_s", "A_l", "A", "GAE(0.95)")
# gym.make's wrappers that keep no state of the episode but the TimeLimit's count, which a Sim keeps itself
STATELESS_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


@dataclass
class Args:
    envs: tuple[str, ...] = ENVS
    """environments whose state can be copied exactly: classic control, and MuJoCo's (Hopper-v4, HalfCheetah-v4, ...)"""
    seeds: tuple[int, ...] = (1, 2, 3)
    """one CAPO training run per seed and environment"""
    budget: int | None = None
    """training steps of every environment; default 200k for CartPole-v1 and Acrobot-v1, 100k for MountainCarContinuous-v0,
    300k for Hopper-v4 and HalfCheetah-v4"""
    points: tuple[float, ...] = (0.1, 0.3, 0.6, 1.0)
    """the points of each training run (fractions of its budget) at which the estimators are tested"""
    samples: int | None = None
    """samples of each batch whose true advantage is estimated; default 256 (128 on MuJoCo: MUJOCO_COUNTS)"""
    rollouts: int | None = None
    """Monte Carlo rollouts for Q(s, a) and as many for V(s), per sample (the issue asks for at least 16); default 48
    (32 on MuJoCo: MUJOCO_COUNTS)"""
    cut: float = 0.05
    """the Monte Carlo horizon h is the smallest with gamma^h <= cut (then the critic bootstraps)"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the training flags of each environment: its [all], [ppo_capo] and [capo] tables (not its budget)"""
    work_dir: Path = ROOT / "runs" / "omega"
    """training runs (train/) and the per-sample results (mc/), kept so that a rerun continues and --report-only works"""
    report: Path = ROOT / "benchmark" / "OMEGA.md"
    figure: Path = ROOT / "benchmark" / "figures" / "omega_error.png"
    report_only: bool = False
    """write the report from the stored per-sample results, computing nothing"""


def refuse(message: str):
    sys.exit(f"error: {message}")


def script_for(env_id: str) -> str:
    if env_id not in gym.registry:
        refuse(f"--envs {env_id} is not a registered gymnasium environment.")
    space = gym.make(env_id).action_space
    return "capo_discrete.py" if isinstance(space, gym.spaces.Discrete) else "capo_continuous.py"


def horizon(gamma: float, cut: float) -> int:
    """The smallest h with gamma^h <= cut."""
    if gamma >= 1.0:
        return sys.maxsize
    h = max(1, math.ceil(math.log(cut) / math.log(gamma)))
    while gamma ** (h - 1) <= cut and h > 1:  # guard the float rounding of the log ratio
        h -= 1
    while gamma**h > cut:
        h += 1
    return h


# --- environments whose state is copied -------------------------------------------------------------------------
class Sim:
    """One environment: gym.make's core env, with the TimeLimit's step count kept here so that a copy of the core
    (copy.deepcopy: its physical state and its random generator) and the count is the whole state of the episode."""

    def __init__(self, core: gym.Env, max_steps: int | None, env_id: str):
        self.core, self.max_steps, self.env_id, self.elapsed = core, max_steps, env_id, 0
        self.mujoco = type(getattr(core, "data", None)).__name__ == "MjData"  # its state is copied by copy_mujoco_state
        space = core.action_space
        self.discrete = isinstance(space, gym.spaces.Discrete)
        self.start = int(space.start) if self.discrete else 0
        self.low, self.high = (None, None) if self.discrete else (space.low, space.high)

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.elapsed = 0
        return self.core.reset(seed=seed)[0]

    def env_action(self, action):
        """The policy's action as the env takes it: offset by Discrete's start, or clipped as gymnasium's ClipAction."""
        if self.discrete:
            return int(action) + self.start
        return np.clip(action, self.low, self.high)

    def step(self, action):
        """(obs, reward, terminated, truncated) for the policy's action; truncated at the time limit as TimeLimit."""
        obs, reward, terminated, truncated, _ = self.core.step(self.env_action(action))
        self.elapsed += 1
        truncated = bool(truncated) or (self.max_steps is not None and self.elapsed >= self.max_steps)
        return obs, float(reward), bool(terminated), truncated

    def copy(self) -> "Sim":
        twin = copy.copy(self)
        if self.mujoco:  # a released core if there is one: building a MuJoCo env leaks about 1 MiB (its constructor)
            spares = SPARE_CORES.setdefault(self.env_id, [])
            twin.core = spares.pop() if spares else copy.deepcopy(self.core)
            copy_mujoco_state(self.core, twin.core)
        else:
            twin.core = copy.deepcopy(self.core)
        return twin

    def release(self) -> None:
        """A copy no longer needed hands its MuJoCo core to the next copy (classic control's are left to the GC)."""
        if self.mujoco and self.core is not None:
            SPARE_CORES.setdefault(self.env_id, []).append(self.core)
        self.core = None


SPARE_CORES: dict[str, list] = {}  # MuJoCo cores released by Sim.release, by env id, for Sim.copy to reuse


def copy_mujoco_state(src, dst) -> None:
    """dst, a released core or a deep copy (a new env built from its constructor's arguments by gymnasium's EzPickle, at
    the model's initial state), takes the source's whole MjData (mj_copyData): time, positions, velocities,
    activations, controls, the solver's warm start and every derived quantity, which is all that mj_step and the env's
    reward read; and a copy of its random generator (the v4 and v5 locomotion tasks draw from it at reset only)."""
    import mujoco

    mujoco.mj_copyData(dst.data, dst.model, src.data)
    dst.np_random = copy.deepcopy(src.np_random)


def make_sim(env_id: str) -> Sim:
    try:
        env = gym.make(env_id)
    except gym.error.Error as e:
        refuse(f"--envs {env_id} cannot be made: {e}")
    wrapper = env
    while isinstance(wrapper, gym.Wrapper):
        if type(wrapper).__name__ not in STATELESS_WRAPPERS:
            refuse(
                f"{env_id}: gym.make wraps it in {type(wrapper).__name__}, whose state this tool cannot copy, "
                "so its true advantages cannot be estimated by Monte Carlo."
            )
        wrapper = wrapper.env
    return Sim(env.unwrapped, env.spec.max_episode_steps if env.spec else None, env_id)


NOT_RESTORABLE = (
    "{env_id}: its state cannot be restored exactly ({why}), so its true advantages cannot be "
    "estimated by Monte Carlo; use an environment whose state can be copied, such as CartPole-v1, "
    "Acrobot-v1 or MountainCarContinuous-v0."
)


def same_step(a, b) -> bool:
    return np.array_equal(np.asarray(a[0]), np.asarray(b[0])) and a[1:] == b[1:]


def check_restorable(env_id: str, steps: int = 200, seed: int = 0) -> None:
    """Refuse, in one sentence, an environment whose copy does not repeat its steps under the same actions."""
    sim = make_sim(env_id)
    sim.reset(seed=seed)
    space = sim.core.action_space
    space.seed(seed)
    for _ in range(5):  # not at the reset state only
        if any(sim.step(space.sample() - sim.start if sim.discrete else space.sample())[2:]):
            sim.reset()
    try:
        copies = [sim.copy(), sim.copy()]
    except Exception as e:
        refuse(NOT_RESTORABLE.format(env_id=env_id, why=f"copying it raises {type(e).__name__}"))
    actions = [space.sample() for _ in range(steps)]
    for action in actions:
        action = action - sim.start if sim.discrete else action
        original, first, second = (s.step(action) for s in [sim] + copies)
        if not (same_step(original, first) and same_step(first, second)):
            refuse(NOT_RESTORABLE.format(env_id=env_id, why="a copy given the same actions does not repeat its steps"))
        if original[2] or original[3]:
            break


# --- the policy and critic at one point of training -------------------------------------------------------------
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


# --- training, with the checkpoints of one run kept ---------------------------------------------------------------
def preset_flags(presets: Path, env_id: str, module) -> dict:
    """CAPO's flags for env_id: the presets' [all], [ppo_capo] and [capo] tables, as scripts/benchmark.py merges them."""
    try:
        with open(presets, "rb") as f:
            entry = tomllib.load(f).get(env_id, {})
    except (OSError, tomllib.TOMLDecodeError) as e:
        refuse(f"--presets {presets} cannot be read: {e}")
    names = {f.name for f in fields(module.Args)}
    flags = {}
    for table in ("all", "ppo_capo", "capo"):
        flags.update({k: v for k, v in entry.get(table, {}).items() if k in names})
    return flags


class CheckpointWatcher(threading.Thread):
    """Loads every checkpoint.pt a training run writes (each replaces the last, atomically), keyed by global step."""

    def __init__(self, path: Path):
        super().__init__(daemon=True)
        self.path, self.seen, self.captured, self.done = path, None, {}, threading.Event()

    def grab(self) -> None:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return
        key = (st.st_ino, st.st_mtime_ns, st.st_size)
        if key != self.seen:
            state = torch.load(self.path, weights_only=True)
            self.captured[int(state["global_step"])] = {k: state[k] for k in ("global_step", "params", "rollout")}
            self.seen = key

    def run(self) -> None:
        while not self.done.is_set():
            self.grab()
            self.done.wait(0.05)


def train(module, env_id: str, seed: int, budget: int, points: tuple[float, ...], flags: dict, run_dir: Path) -> dict:
    """One CAPO run (the script's main, one process, one seed) and its parameters at each point: {fraction: state}.
    A point is the first checkpoint at or after fraction x budget steps."""
    name = f"{env_id}__omega__{seed}"
    folder = run_dir / name
    kept = {p: folder / f"omega_{round(p * 1000):04d}.pt" for p in points}
    if all(f.exists() for f in kept.values()):
        states = {p: torch.load(f, weights_only=True) for p, f in kept.items()}
        if all(st.get("budget") == budget for st in states.values()):
            return states
    shutil.rmtree(folder, ignore_errors=True)
    args = module.Args(
        env_id=env_id, seed=seed, total_timesteps=budget, run_dir=str(run_dir), run_name=name, num_threads=1, **flags
    )
    final = budget // (args.num_envs * args.num_steps) * args.num_envs * args.num_steps  # the steps the run takes
    targets = {p: min(math.ceil(p * budget), final) for p in points}
    args.checkpoint_every = math.gcd(*[t for t in targets.values() if t < final] or [final])
    watcher = CheckpointWatcher(folder / "checkpoint.pt")
    watcher.start()
    folder.mkdir(parents=True, exist_ok=True)
    log = io.StringIO()
    try:
        with contextlib.redirect_stdout(log):
            module.main(args)
    finally:
        watcher.done.set()
        watcher.join()
        (folder / "train.log").write_text(log.getvalue())  # also when the run stops (a non-finite loss exits)
    watcher.grab()  # the last one (written as main ends)
    out = {}
    for p, target in targets.items():
        steps = [s for s in watcher.captured if s >= target]
        if not steps:
            refuse(f"the training run {name} wrote no checkpoint at or after step {target}.")
        state = {**watcher.captured[min(steps)], "fraction": p, "budget": budget}
        torch.save(state, kept[p])
        out[p] = state
    return out


# --- the batch, as training collects it ---------------------------------------------------------------------------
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
    adv_s, adv_l = module.dual_gae(deltas, ends, gamma, lambda_s, lambda_l)
    omega = module.temporal_coherence(deltas, ends, window)
    return {
        "delta": deltas,
        "omega": omega,
        "A_s": adv_s,
        "A_l": adv_l,
        "A": module.fuse_advantages(adv_s, adv_l, omega),
        "GAE(0.95)": module.gae(deltas, ends, gamma, gae_lambda),
    }


# --- the truth, by Monte Carlo -------------------------------------------------------------------------------------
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


# --- one point of one run -----------------------------------------------------------------------------------------
def measure_point(module, env_id: str, state: dict, args_train, samples: int, rollouts: int, h: int, seed: int) -> dict:
    """The batch, the estimators and A* at one checkpoint; per-sample arrays of the picked samples."""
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
    a_star, se, _, _ = mc_advantages(
        policy, snaps, args_train.gamma, h, rollouts, seed + 1, MUJOCO_COPIES if snaps and snaps[0].sim.mujoco else None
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
        cpu_mc=np.float64(time.process_time() - collected),
    )
    return out


# --- statistics and the report ------------------------------------------------------------------------------------
def t_interval(x) -> tuple[float, float, float]:
    """Mean and 95% t interval over the values x (seeds)."""
    from scipy import stats

    x = np.asarray([v for v in x if np.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    if len(x) == 1:
        return float(x[0]), math.nan, math.nan
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(x.mean() - half), float(x.mean() + half)


def r_interval(r) -> tuple[float, float, float]:
    """Mean and 95% t interval of correlations over seeds, taken on Fisher's z = atanh(r) and mapped back, so that
    the interval stays inside [-1, 1]."""
    z = np.arctanh(np.clip(np.asarray([v for v in r if np.isfinite(v)], dtype=np.float64), -0.999999, 0.999999))
    return tuple(float(np.tanh(v)) if math.isfinite(v) else math.nan for v in t_interval(z))


def fisher_mean(r) -> float:
    """The mean of correlations on Fisher's z scale."""
    z = [np.arctanh(np.clip(v, -0.999999, 0.999999)) for v in r if np.isfinite(v)]
    return float(np.tanh(np.mean(z))) if z else math.nan


def training_return(run_dir: Path, step: int) -> float:
    """The training run's own progress figure at `step`: the mean of the last 20 episodic returns it logged up to
    then (nan where its TensorBoard events are missing)."""
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "histograms": 1, "tensors": 1})
        acc.Reload()
        returns = [e.value for e in acc.Scalars("charts/episodic_return") if e.step <= step]
    except Exception:
        return math.nan
    return float(np.mean(returns[-20:])) if returns else math.nan


def t_quantile(n: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.975, max(n - 1, 1)))


def correlations(omega, d) -> tuple[float, float]:
    """Pearson's and Spearman's correlation of omega and D over the samples of one batch."""
    from scipy import stats

    if np.std(omega) == 0 or np.std(d) == 0:
        return math.nan, math.nan
    return float(stats.pearsonr(omega, d)[0]), float(stats.spearmanr(omega, d)[0])


def point_measures(r: dict) -> dict:
    """The measures of one (env, point, seed)."""
    a_star, se = r["A_star"], r["se"]
    resolved = (np.abs(a_star) > 2 * se) & (a_star != 0)
    m = {
        "n": len(a_star),
        "resolved": float(resolved.mean()),
        "noise": float(np.mean(se**2)),
        "var_star": float(np.mean(a_star**2)),
    }
    for name in ESTIMATORS:
        m[f"mse {name}"] = float(np.mean((r[name] - a_star) ** 2))
        centred = r[name] - r[f"{name}_batch_mean"]
        m[f"sign {name}"] = (
            float(np.mean(np.sign(centred[resolved]) == np.sign(a_star[resolved]))) if resolved.any() else math.nan
        )
    d = np.abs(r["A_s"] - a_star) - np.abs(r["A_l"] - a_star)
    m["pearson"], m["spearman"] = correlations(r["omega"], d)
    for name in ESTIMATORS:
        m[f"cmse {name}"] = float(np.mean((r[name] - r[f"{name}_batch_mean"] - a_star) ** 2))
    d_c = np.abs(r["A_s"] - r["A_s_batch_mean"] - a_star) - np.abs(r["A_l"] - r["A_l_batch_mean"] - a_star)
    m["pearson centred"] = correlations(r["omega"], d_c)[0]
    m["l closer"] = float(np.mean(d > 0))
    m["omega high"] = float(np.mean(r["omega"] >= 0.99))
    m["return"] = float(np.mean(r["episode_returns"])) if len(r["episode_returns"]) else math.nan
    return m


def deciles(runs: list[dict]) -> list[dict]:
    """The samples of the seeds of one (env, point), pooled and split into ten equal groups by omega."""
    pooled = {k: np.concatenate([r[k] for r in runs]) for k in ("omega", "A_star", "se") + ESTIMATORS}
    pooled_mean = {
        name: np.concatenate([np.full(len(r["omega"]), r[f"{name}_batch_mean"]) for r in runs]) for name in ESTIMATORS
    }
    shuffle = np.random.default_rng(0).permutation(len(pooled["omega"]))  # ties (omega = 1 is common) split at random,
    order = shuffle[np.argsort(pooled["omega"][shuffle], kind="stable")]  # not by their place in the batch
    rows = []
    for idx in np.array_split(order, min(10, len(order))):  # fewer groups only at toy sizes
        a_star, se = pooled["A_star"][idx], pooled["se"][idx]
        resolved = (np.abs(a_star) > 2 * se) & (a_star != 0)
        d = np.abs(pooled["A_s"][idx] - a_star) - np.abs(pooled["A_l"][idx] - a_star)
        row = {
            "lo": float(pooled["omega"][idx].min()),
            "hi": float(pooled["omega"][idx].max()),
            "n": len(idx),
            "d": float(d.mean()),
            "l closer": float(np.mean(d > 0)),
            "resolved": int(resolved.sum()),
            "scale": float(np.mean(pooled["A_star"] ** 2)),
        }
        for name in ESTIMATORS:
            row[f"mse {name}"] = float(np.mean((pooled[name][idx] - a_star) ** 2))
            centred = pooled[name][idx] - pooled_mean[name][idx]
            row[f"sign {name}"] = (
                float(np.mean(np.sign(centred[resolved]) == np.sign(a_star[resolved]))) if resolved.any() else math.nan
            )
        rows.append(row)
    return rows


def nanmean(x) -> float:
    """The mean of the finite values, nan where there are none (quietly: a toy run may have no defined correlation)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else math.nan


def fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if abs(x) >= 1000 or (0 < abs(x) < 10**-digits):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}f}"


def ci(mean, lo, hi, digits=3) -> str:
    return f"{fmt(mean, digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


def rci(mean, lo, hi) -> str:
    """A correlation and its interval, in fixed notation."""
    return (
        " ".join(["–" if not math.isfinite(x) else f"{x:.3f}" for x in (mean,)])
        + " ["
        + ", ".join("–" if not math.isfinite(x) else f"{x:.3f}" for x in (lo, hi))
        + "]"
    )


SHOWN = {"holds": "> 0, as claimed", "reversed": "< 0, against", "not resolved": "includes 0", "undetermined": "–"}


def verdict(lo, hi) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "undetermined"
    return "holds" if lo > 0 else "reversed" if hi < 0 else "not resolved"


def plot(results: dict, envs, points, path: Path) -> None:
    """One column per environment, training points as lines, x the omega decile; three scale-free rows: the share of
    samples where A_l is closer to A* than A_s (the paper: rising with omega, above 1/2 at high omega), the MSE of
    A_l over that of A_s, and the MSE of the fused A over that of GAE(0.95)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(envs), figsize=(4.6 * len(envs), 10.5), squeeze=False)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(points)))
    x = np.arange(1, 11)  # toy sizes with fewer than 10 samples are drawn on the first deciles
    seeds = set()
    for col, env_id in enumerate(envs):
        share, ratio, fused = axes[:, col]
        for colour, p in zip(colours, points):
            runs = results[env_id].get(p)
            if not runs:
                continue
            seeds.add(len(runs))
            rows = deciles(runs)
            steps = int(np.mean([r["global_step"] for r in runs]))
            share.plot(
                x[: len(rows)],
                [r["l closer"] for r in rows],
                "o-",
                color=colour,
                label=f"{p:.0%} ({steps / 1000:.0f}k steps)",
            )
            ratio.plot(x[: len(rows)], [r["mse A_l"] / r["mse A_s"] for r in rows], "o-", color=colour)
            fused.plot(x[: len(rows)], [r["mse A"] / r["mse GAE(0.95)"] for r in rows], "o-", color=colour)
        share.axhline(0.5, color="grey", lw=0.8)
        share.set_ylim(0, 1)
        share.set_title(env_id)
        share.set_ylabel("share of samples with |A_l − A*| < |A_s − A*|")
        ratio.set_ylabel("MSE(A_l) / MSE(A_s)   (< 1: A_l better)")
        fused.set_ylabel("MSE(fused A) / MSE(GAE 0.95)   (< 1: A better)")
        for ax in (ratio, fused):
            ax.axhline(1.0, color="grey", lw=0.8)
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        for ax in axes[:, col]:
            ax.set_xticks(x)
            ax.set_xlabel("ω decile (1: lowest ω)")
            ax.grid(alpha=0.3)
        share.legend(title="training point", fontsize=8)
    n = "/".join(str(k) for k in sorted(seeds))
    fig.suptitle(
        f"CAPO's estimators against Monte Carlo advantages A*, by ω decile (the samples of {n} seed{'' if n == '1' else 's'} pooled)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(args: Args, results: dict, settings: dict, command: str, cost: dict) -> str:
    envs = [e for e in args.envs if e in results]
    points = list(args.points)
    per = {e: {p: [point_measures(r) for r in results[e].get(p, [])] for p in points} for e in envs}
    L = [
        "# Does ω measure what the paper says it measures?",
        "",
        "Generated by `scripts/omega_mc.py` (issue 18). Command:",
        "",
        f"    {command}",
        "",
        "(with `--report-only` added, the page is rebuilt from the stored per-sample results without recomputing).",
        "",
        "CAPO's claim (the paper's Section 3): where the TD residuals of a window agree in sign (ω near 1) the long-horizon "
        "advantage `A_l` is the more reliable estimate, where they cancel (ω near 0) the short-horizon `A_s` is. Here each "
        "sampled state-action pair's true advantage `A* = Q(s, a) − V(s)` under the policy of the moment is estimated by Monte "
        "Carlo from a copy of the environment's exact state, and the estimators are compared with it. How: the tool's "
        "docstring; in short:",
        "",
        "- one CAPO run per environment and seed (the training script's own `main`, the presets' flags, one uninterrupted "
        "run, learning-rate annealing included, its checkpoints at 10%, 30%, 60% and 100% of the budget kept);",
        "- at each point one rollout batch collected as training does (its `num_envs` × `num_steps`, time limits "
        "bootstrapped from V(final obs), normalisation statistics frozen at the checkpoint's; each column first runs a "
        "uniformly random number of steps below the time limit, so the batch meets episodes of all ages); δ, ω, `A_s` "
        "(λ 0.85), `A_l` (λ 0.97), the fused `A` and GAE(0.95) from the script's own functions on that batch (GAE(0.95) is "
        "PPO's estimator on CAPO's critic);",
        "- for random samples of the batch, `A*` from paired rollouts (one takes the batch's action, one samples its own; "
        "common random numbers after the first action), each to the episode's end or `h` steps, the cut and a time "
        "limit bootstrapped with the critic, rewards scaled as training scales them; its standard error (SE) from the "
        "pairs. Every state copy was checked to repeat the batch's step bit for bit.",
        "",
        "## Settings",
        "",
        "| environment | script | training budget (presets') | flags from presets | batch | γ | h | time limit | samples per point | rollouts (Q + V) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in envs:
        s = settings[e]
        L.append(
            f"| {e} | {s['script']} | {s['budget']:,} ({s['preset_budget']:,}) | {s['flags'] or '–'} | {s['batch']} | {s['gamma']} | "
            f"{s['h_text']} | {s['limit']} | {s['samples']} | {s['rollouts']} + {s['rollouts']} |"
        )
    L += [
        "",
        f"Seeds {', '.join(map(str, args.seeds))}; training points {', '.join(f'{p:.0%}' for p in points)} of the budget (the "
        "first checkpoint at or after it). The issue's numbers (≥ 256 samples, ≥ 16 + 16 rollouts, h with γ^h ≤ 0.05, "
        "≥ 3 environments × 3 seeds × 4 points) are "
        + (
            "met"
            if all(settings[e]["samples"] >= 256 and settings[e]["rollouts"] >= 16 for e in envs) and args.cut <= 0.05
            else "**not** met everywhere (see the settings: MuJoCo's counts are reduced, omega_mc.MUJOCO_COUNTS)"
        )
        + "; the budgets are below the presets' (the paper's thresholds are reached at 18k–99k steps, so the points "
        "span learning and after it).",
        "",
        f"Cost: {cost['total'] / 60:.1f} core-minutes in all (training {cost['train'] / 60:.1f}, batches {cost['collect'] / 60:.1f}, "
        f"Monte Carlo {cost['mc'] / 60:.1f}), one thread, CPU time of the process.",
        "",
        "## The answer",
        "",
        "Correlation between ω and `D = |A_s − A*| − |A_l − A*|` over the samples of a batch (the paper predicts "
        "positive: the higher ω, the more `A_l` wins), mean over seeds with its 95% t interval over seeds "
        f"(n = {len(args.seeds)}; t quantile {t_quantile(len(args.seeds)):.2f}). "
        "Also: the training run's return at that point (the mean of its last 20 episodes, as its progress line prints it), the share of samples with ω ≥ 0.99 (where the fused `A` is "
        "`A_l`), the share where `A_l` is the closer, "
        "and the MC noise floor (mean SE² against mean A*²).",
        "",
        "`r, centred`: the same with each estimator first centred by its batch mean (Eq. 15's centring, which takes a "
        "critic's common offset out of what the policy gradient sees). The two can differ in sign: a critic error shared "
        "by the batch shifts every δ the same way, which both raises ω and adds more to `A_l` (δ summed over about "
        "1/(1 − γλ_l) ≈ 25 steps) than to `A_s` (about 6), so on raw estimates high ω can mark where `A_l` is worst.",
        "",
        "| environment | point | steps | return | Pearson r(ω, D) | Spearman | r, centred | ω ≥ 0.99 | A_l closer | mean A*² | mean SE² | A* sign resolved | r(ω, D) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary, centred = {}, {}

    def over_points(key, e, k):  # seed k's mean correlation over the points of environment e (Fisher's z)
        return fisher_mean([m[key] for p in points for m in per[e][p][k : k + 1]])

    for e in envs:
        for p in points:
            ms = per[e][p]
            if not ms:
                continue
            pr, sr, cr = (r_interval([m[k] for m in ms]) for k in ("pearson", "spearman", "pearson centred"))
            train_return = nanmean(
                [
                    training_return(args.work_dir / "train" / f"{e}__omega__{seed}", int(r["global_step"]))
                    for seed, r in zip(args.seeds, results[e][p])
                ]
            )
            steps = int(np.mean([r["global_step"] for r in results[e][p]]))
            summary[(e, p)], centred[(e, p)] = pr, cr
            L.append(
                f"| {e} | {p:.0%} | {steps:,} | {fmt(train_return, 1)} | {rci(*pr)} | {rci(*sr)} | {rci(*cr)} | "
                f"{fmt(np.mean([m['omega high'] for m in ms]), 2)} | {fmt(np.mean([m['l closer'] for m in ms]), 2)} | {fmt(np.mean([m['var_star'] for m in ms]))} | "
                f"{fmt(np.mean([m['noise'] for m in ms]))} | {fmt(np.mean([m['resolved'] for m in ms]), 2)} | {SHOWN[verdict(*pr[1:])]} |"
            )
        summary[(e, "all")] = pooled = r_interval([over_points("pearson", e, k) for k in range(len(args.seeds))])
        centred[(e, "all")] = pooled_c = r_interval(
            [over_points("pearson centred", e, k) for k in range(len(args.seeds))]
        )
        L.append(
            f"| {e} | all points | | | {rci(*pooled)} | | {rci(*pooled_c)} | | | | | | {SHOWN[verdict(*pooled[1:])]} |"
        )
    runs_all = [over_points("pearson", e, k) for e in envs for k in range(len(args.seeds))]
    overall = r_interval(runs_all)
    overall_c = r_interval([over_points("pearson centred", e, k) for e in envs for k in range(len(args.seeds))])
    L += [
        f"| all | all | | | {rci(*overall)} (over the {len(runs_all)} runs) | | {rci(*overall_c)} | | | | | | {SHOWN[verdict(*overall[1:])]} |",
        "",
    ]

    L += [
        "## Does the fused A beat its parts and GAE(0.95)?",
        "",
        "Mean squared error against `A*` (mean over seeds; the MC noise adds the same mean SE² to every estimator), and "
        "the fused `A`'s MSE minus the best of the other three, per seed, mean with its 95% interval over seeds "
        "(negative: `A` is better than all three). Sign agreement: the estimator centred by its batch mean (as Eq. 15 "
        "centres it before the policy gradient sees it) against the sign of `A*`, on the samples whose sign is resolved "
        "(|A*| > 2 SE).",
        "",
        "| environment | point | MSE A_s | MSE A_l | MSE A | MSE GAE(0.95) | A − best other, 95% CI | A best in seeds | sign A_s | sign A_l | sign A | sign GAE(0.95) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    fused_wins, fused_sig, fused_worse, cells = 0, 0, 0, 0
    for e in envs:
        for p in points:
            ms = per[e][p]
            if not ms:
                continue
            mses = {name: np.mean([m[f"mse {name}"] for m in ms]) for name in ESTIMATORS}
            diffs = [m["mse A"] - min(m[f"mse {n}"] for n in ESTIMATORS if n != "A") for m in ms]
            dci = t_interval(diffs)
            best = sum(m["mse A"] <= min(m[f"mse {n}"] for n in ESTIMATORS) for m in ms)
            cells += 1
            fused_wins += min(mses, key=mses.get) == "A"
            fused_sig += bool(math.isfinite(dci[2]) and dci[2] < 0)
            fused_worse += bool(math.isfinite(dci[1]) and dci[1] > 0)
            L.append(
                f"| {e} | {p:.0%} | "
                + " | ".join(fmt(mses[n]) for n in ESTIMATORS)
                + f" | {ci(*dci)} | {best}/{len(ms)} | "
                + " | ".join(fmt(nanmean([m[f"sign {n}"] for m in ms]), 3) for n in ESTIMATORS)
                + " |"
            )

    L += [
        "",
        "The same with each estimator centred by its batch mean (what the policy gradient sees, up to the batch's "
        "std): MSE against `A*`, and the fused `A` minus the best other.",
        "",
        "| environment | point | MSE A_s | MSE A_l | MSE A | MSE GAE(0.95) | A − best other, 95% CI | A best in seeds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in envs:
        for p in points:
            ms = per[e][p]
            if not ms:
                continue
            mses = {name: np.mean([m[f"cmse {name}"] for m in ms]) for name in ESTIMATORS}
            dci = t_interval([m["cmse A"] - min(m[f"cmse {n}"] for n in ESTIMATORS if n != "A") for m in ms])
            best = sum(m["cmse A"] <= min(m[f"cmse {n}"] for n in ESTIMATORS) for m in ms)
            L.append(
                f"| {e} | {p:.0%} | "
                + " | ".join(fmt(mses[n]) for n in ESTIMATORS)
                + f" | {ci(*dci)} | {best}/{len(ms)} |"
            )

    L += [
        "",
        "## By ω decile",
        "",
        "The samples of the seeds pooled per environment and point, sorted by ω and split into ten equal groups. D: mean "
        "of `|A_s − A*| − |A_l − A*|` (positive: `A_l` closer); `A_l` closer: the share of samples where it is; MSE per "
        "estimator; sign agreement per estimator (resolved samples, their count in `n res.`). "
        "![estimator error by ω decile](figures/omega_error.png)",
        "",
    ]
    for e in envs:
        for p in points:
            runs = results[e].get(p)
            if not runs:
                continue
            steps = int(np.mean([r["global_step"] for r in runs]))
            L += [
                f"### {e}, {p:.0%} of training ({steps:,} steps)",
                "",
                "| decile | ω range | n | D | A_l closer | MSE A_s | MSE A_l | MSE A | MSE GAE | n res. | sign A_s | sign A_l | sign A | sign GAE |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
            ]
            for k, row in enumerate(deciles(runs), 1):
                L.append(
                    f"| {k} | {row['lo']:.3f}–{row['hi']:.3f} | {row['n']} | {fmt(row['d'])} | {row['l closer']:.2f} | "
                    + " | ".join(fmt(row[f"mse {n}"]) for n in ESTIMATORS)
                    + f" | {row['resolved']} | "
                    + " | ".join(fmt(row[f"sign {n}"], 2) for n in ESTIMATORS)
                    + " |"
                )
            L.append("")

    groups = {
        "classic control": [e for e in envs if not settings[e]["mujoco"]],
        "locomotion (MuJoCo)": [e for e in envs if settings[e]["mujoco"]],
    }
    if all(groups.values()):
        L += [
            "## Locomotion against classic control",
            "",
            "The paper expects its gains where locomotion's long, smooth credit assignment should favour `A_l`. Per group: "
            "r(ω, D) over its runs (each the mean over its points), the ω-decile cells (environment × point × decile) where "
            "`A_l` has the lower MSE or is the closer estimate for most samples, and the mean share of samples where `A_l` "
            "is closer. MuJoCo's counts are reduced (Settings), so its intervals are wider.",
            "",
            "| group | environments | r(ω, D), 95% CI (runs) | cells with MSE(A_l) < MSE(A_s) | cells with A_l closer for most | mean share A_l closer |",
            "|---|---|---|---|---|---|",
        ]
        for name, members in groups.items():
            r_runs = [over_points("pearson", e, k) for e in members for k in range(len(args.seeds))]
            rows = [row for e in members for p in points if results[e].get(p) for row in deciles(results[e][p])]
            L.append(
                f"| {name} | {', '.join(members)} | {rci(*r_interval(r_runs))} ({len(r_runs)}) | "
                f"{sum(r['mse A_l'] < r['mse A_s'] for r in rows)} of {len(rows)} | {sum(r['l closer'] > 0.5 for r in rows)} of {len(rows)} | "
                f"{fmt(np.mean([r['l closer'] for r in rows]), 2)} |"
            )
        L.append("")

    # plain words, from the numbers above
    L += ["## In plain words", ""]
    words = []
    claim = {
        "holds": "positive as the paper predicts",
        "reversed": "negative, against the paper (the higher ω, the more `A_s` wins)",
        "not resolved": "the sign is not resolved",
        "undetermined": "no interval (one seed)",
    }

    def by_point(table, e):
        groups = {}
        for p in points:
            if (e, p) in table:
                groups.setdefault(verdict(*table[(e, p)][1:]), []).append(f"{p:.0%}")
        return "; ".join(f"{claim[v]} at {', '.join(ps)}" for v, ps in groups.items())

    cells_d = [
        (e, p, k, row)
        for e in envs
        for p in points
        if results[e].get(p)
        for k, row in enumerate(deciles(results[e][p]), 1)
    ]
    if cells_d:
        l_mse = sum(row["mse A_l"] < row["mse A_s"] for *_, row in cells_d)
        l_major = sum(row["l closer"] > 0.5 for *_, row in cells_d)
        top_share = max(row["l closer"] for *_, row in cells_d)
        fused_gae = [(k, row) for _, _, k, row in cells_d if row["mse A"] < row["mse GAE(0.95)"]]
        low = sum(k <= 3 for k, _ in fused_gae)
        ratio_lo, ratio_hi = (f(row["mse A_l"] / row["mse A_s"] for *_, row in cells_d) for f in (min, max))
        strong = (
            "the claim holds nowhere"
            if l_mse == 0 and l_major == 0
            else f"the claim holds in {max(l_mse, l_major)} of the {len(cells_d)} environment × point × ω-decile cells"
        )
        words.append(
            f"- **The direct question** (is `A_l` the more reliable estimate where ω is high?): {strong}. `A_l` has the "
            f"lower MSE in {l_mse} of the {len(cells_d)} cells (MSE(A_l)/MSE(A_s) from {ratio_lo:.2f} to {ratio_hi:.1f}) "
            f"and is the closer estimate for most samples in {l_major}; the largest share of samples where it is "
            f"closer, in any cell, is {top_share:.2f}. ω changes how much `A_s` wins by, not which estimate wins."
        )
        words.append(
            f"- **The fused A against GAE(0.95)**, by decile: better in {len(fused_gae)} of the {len(cells_d)} cells, "
            f"{low} of them in the three lowest ω deciles (where the fusion leans on `A_s`)."
        )
    for e in envs:
        words.append(
            f"- **{e}**: over all points r(ω, D) = {rci(*summary[(e, 'all')])}, {claim[verdict(*summary[(e, 'all')][1:])]}; "
            f"by training point, {by_point(summary, e)}. With the estimators centred by their batch means: "
            f"r = {rci(*centred[(e, 'all')])}, {claim[verdict(*centred[(e, 'all')][1:])]}; by point, {by_point(centred, e)}."
        )
    words.append(
        f"- **Overall** (the {len(runs_all)} runs, each the mean over its points): r(ω, D) = {rci(*overall)}, "
        f"{claim[verdict(*overall[1:])]}; centred, r = {rci(*overall_c)}, {claim[verdict(*overall_c[1:])]}. "
        "A correlation of this size says how much of D's spread ω explains (r²), not whether ω helps training."
    )
    for key, label in (("mse", "raw"), ("cmse", "centred")):
        best = {}
        for e in envs:
            for p in points:
                if per[e][p]:
                    mses = {n: np.mean([m[f"{key} {n}"] for m in per[e][p]]) for n in ESTIMATORS}
                    winner = min(mses, key=mses.get)
                    best[winner] = best.get(winner, 0) + 1
        words.append(
            f"- **Lowest MSE ({label})**, of the {sum(best.values())} environment × point cells: "
            + ", ".join(f"`{n}` in {best.get(n, 0)}" for n in ESTIMATORS)
            + "."
        )
    words.append(
        f"- **The fused A** beats all three others beyond the seed noise (raw MSE) in {fused_sig} of {cells} cells and is "
        f"worse than the best of them beyond it in {fused_worse}."
    )
    L += words + [
        "",
        "Caveats: `A*` is itself an estimate (its noise floor is the mean SE² column; it adds equally to every "
        "estimator's MSE and pulls sign agreement towards 0.5 alike), it leans on the critic at the cut "
        "(γ^h ≤ 0.05 of the tail) and at time limits, as training does; the normalisation statistics are "
        f"frozen at the checkpoint's while training's keep moving; {len(args.seeds)} seed{'' if len(args.seeds) == 1 else 's'} give wide t intervals "
        f"(t quantile {t_quantile(len(args.seeds)):.2f}). Per-sample results: `{args.work_dir.relative_to(ROOT) if args.work_dir.is_relative_to(ROOT) else args.work_dir}/mc/*.npz` (not committed).",
        "",
    ]
    return "\n".join(L)


# --- driver -------------------------------------------------------------------------------------------------------
def point_seed(seed: int, env_id: str, k: int) -> int:
    """The random seed of point k's batch and Monte Carlo rollouts: fixed by the training seed, the environment's name
    and the point, never by the environment's place in --envs, so that a study split over processes (scripts/
    beyond_paper.sh) draws what one process of all its environments would. The classic-control environments keep
    their place in ENVS (the numbers of the first OMEGA.md); others take the CRC-32 of their id."""
    stream = ENVS.index(env_id) if env_id in ENVS else zlib.crc32(env_id.encode())
    return int(np.random.SeedSequence([seed, stream, k]).generate_state(1)[0]) % 2**31


def save_point(path: Path, r: dict) -> None:
    """Write a point's results whole or not at all: a killed run leaves no half-written file to resume from."""
    part = path.with_name(path.name + ".part.npz")
    np.savez(part, **r)
    os.replace(part, path)


def mc_path(work_dir: Path, env_id: str, seed: int, point: float) -> Path:
    return work_dir / "mc" / f"{env_id}__{seed}__{round(point * 1000):04d}.npz"


def main(args: Args) -> None:
    torch.set_num_threads(1)
    for p in args.points:
        if not 0 < p <= 1:
            refuse(f"--points {p} must lie in (0, 1].")
    if (args.samples is not None and args.samples < 2) or (args.rollouts is not None and args.rollouts < 2):
        refuse("--samples and --rollouts must be at least 2 (the standard error needs two pairs).")
    command = "python scripts/omega_mc.py" + "".join(f" {a}" for a in sys.argv[1:] if a != "--report-only")
    results, settings, cost = {}, {}, {"train": 0.0, "collect": 0.0, "mc": 0.0}
    for env_id in args.envs:
        name = script_for(env_id)
        module = load_script(name)
        if not args.report_only:
            check_restorable(env_id)
        flags = preset_flags(args.presets, env_id, module)
        try:
            preset_budget = (
                tomllib.load(open(args.presets, "rb"))
                .get(env_id, {})
                .get("total_timesteps", module.Args.total_timesteps)
            )
        except OSError:
            preset_budget = module.Args.total_timesteps
        budget = args.budget or BUDGETS.get(env_id, preset_budget)
        sim = make_sim(env_id)
        counts = MUJOCO_COUNTS if sim.mujoco else COUNTS
        samples, rollouts = args.samples or counts[0], args.rollouts or counts[1]
        train_args = module.Args(env_id=env_id, total_timesteps=budget, **flags)
        h = horizon(train_args.gamma, args.cut)
        settings[env_id] = dict(
            script=name,
            budget=budget,
            preset_budget=preset_budget,
            gamma=train_args.gamma,
            flags=", ".join(f"{k}={v}" for k, v in flags.items()),
            batch=f"{train_args.num_envs} × {train_args.num_steps}",
            limit=sim.max_steps or "none",
            h=h,
            samples=samples,
            rollouts=rollouts,
            mujoco=sim.mujoco,
            h_text=str(h)
            if sim.max_steps is None or h < sim.max_steps
            else f"{h} (> the time limit: to the episode's end)",
        )
        results[env_id] = {p: [] for p in args.points}
        for seed in args.seeds:
            paths = {p: mc_path(args.work_dir, env_id, seed, p) for p in args.points}
            if not all(f.exists() for f in paths.values()):
                if args.report_only:
                    refuse(
                        f"--report-only: {paths[args.points[0]].parent} lacks the results of {env_id} seed {seed}; run without it first."
                    )
                started = time.process_time()
                states = train(module, env_id, seed, budget, args.points, flags, args.work_dir / "train")
                train_cpu = time.process_time() - started
                for k, p in enumerate(args.points):
                    if paths[p].exists():
                        continue
                    r = measure_point(
                        module, env_id, states[p], train_args, samples, rollouts, h, point_seed(seed, env_id, k)
                    )
                    r.update(
                        cpu_train=np.float64(train_cpu / len(args.points)),
                        budget=np.int64(budget),
                        rollouts=np.int64(rollouts),
                        h=np.int64(h),
                    )
                    paths[p].parent.mkdir(parents=True, exist_ok=True)
                    save_point(paths[p], r)
                    print(
                        f"{env_id} seed {seed} {p:.0%} (step {int(r['global_step'])}): {len(r['omega'])} samples, "
                        f"collect {float(r['cpu_collect']):.0f} s, MC {float(r['cpu_mc']):.0f} s CPU",
                        flush=True,
                    )
            for p in args.points:
                with np.load(paths[p]) as z:
                    r = {k: z[k] for k in z.files}
                if len(r["omega"]) != min(samples, train_args.num_envs * train_args.num_steps):
                    refuse(
                        f"{paths[p]} holds {len(r['omega'])} samples, not --samples {samples}; remove {args.work_dir / 'mc'} to recompute."
                    )
                made = {"budget": budget, "rollouts": rollouts, "h": h}
                for key, value in made.items():
                    if int(r[key]) != value:
                        refuse(
                            f"{paths[p]} was computed with {key} {int(r[key])}, not {value}; remove {args.work_dir / 'mc'} to recompute."
                        )
                results[env_id][p].append(r)
                cost["train"] += float(r.get("cpu_train", 0.0))
                cost["collect"] += float(r["cpu_collect"])
                cost["mc"] += float(r["cpu_mc"])
    cost["total"] = cost["train"] + cost["collect"] + cost["mc"]
    plot(results, list(results), list(args.points), args.figure)
    text = write_report(args, results, settings, command, cost)
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text(text)
    print(f"wrote {args.report} and {args.figure} ({cost['total'] / 60:.1f} core-minutes)")


if __name__ == "__main__":
    main(tyro.cli(Args))
