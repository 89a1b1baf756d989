"""The machinery the five training scripts share: what keeps a run going, none of it the algorithm.

Each script (capo_discrete.py, capo_continuous.py, ppo_discrete.py, ppo_continuous.py, a2c.py) holds its algorithm
top to bottom: Args, the agent, the advantage math, the rollout loop and the update. What they all need besides is
here, in the order a run meets it: the argument checks they share; the environments (gymnasium's or envpool's,
seeded per run); normalisation statistics and the rollout's state; many seeds in one process (--num-seeds); the
logging, checkpoints (--checkpoint-every, --resume) and failures of a process's runs. To take one algorithm
elsewhere, copy its script and this file.
"""

import copy
import functools
import importlib
import json
import math
import os
import random
import sys
import time
import warnings

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
from torch.utils.tensorboard import SummaryWriter

ETA = 1e-8
MAX_SEEDS = 256  # --num-seeds: each seed builds its own environments and agent in this one process


# --- argument checks -----------------------------------------------------------------------------------------------
def common_rules(args) -> list[tuple[bool, str]]:
    """The checks every script makes (--num-envs, --num-steps, --num-seeds, --seed, --resume, ...), as (ok, message)."""
    batch_size = args.num_envs * args.num_steps
    last_seed = args.seed + args.num_seeds - 1
    return [
        (args.num_envs >= 1, f"--num-envs must be at least 1 (got {args.num_envs})."),
        (args.num_steps >= 1, f"--num-steps must be at least 1 (got {args.num_steps})."),
        (args.num_threads >= 1, f"--num-threads must be at least 1 (got {args.num_threads})."),
        (args.num_seeds >= 1, f"--num-seeds must be at least 1 (got {args.num_seeds})."),
        (
            args.num_seeds <= MAX_SEEDS,
            f"--num-seeds must be at most {MAX_SEEDS} (got {args.num_seeds}): each seed builds its own "
            "environments and agent in this process.",
        ),
        (
            0 <= args.seed and last_seed < 2**32,
            f"--seed must lie in [0, 2^32 - 1], as numpy's seeds do (got {args.seed}"
            f"{f', and --num-seeds {args.num_seeds} runs up to seed {last_seed}' if args.num_seeds > 1 else ''}).",
        ),
        (
            args.checkpoint_every >= 0,
            f"--checkpoint-every must be 0 (off) or a number of steps (got {args.checkpoint_every}).",
        ),
        (
            not args.resume or args.run_name is not None,
            "--resume needs the --run-name of the run to continue (the default name has a time stamp).",
        ),
        (args.num_seeds == 1 or not args.capture_video, "--capture-video films a single run; it needs --num-seeds 1."),
        (
            args.num_seeds == 1 or args.run_name is None or "{seed}" in args.run_name,
            "--run-name names one run; with --num-seeds it needs a {seed} placeholder, e.g. --run-name 'CartPole__ppo__{seed}'.",
        ),
        (
            args.total_timesteps >= batch_size,
            f"--total-timesteps {args.total_timesteps} is smaller than one batch of {batch_size} steps.",
        ),
        (
            args.learning_rate > 0 and math.isfinite(args.learning_rate),
            f"--learning-rate must be positive and finite (got {args.learning_rate}).",
        ),
        (args.max_grad_norm > 0, f"--max-grad-norm must be positive (got {args.max_grad_norm})."),
        (0 <= args.vf_coef < math.inf, f"--vf-coef must be non-negative and finite (got {args.vf_coef})."),
        (0 <= args.ent_coef < math.inf, f"--ent-coef must be non-negative and finite (got {args.ent_coef})."),
        (0 <= args.gamma <= 1, f"--gamma must lie in [0, 1] (got {args.gamma})."),
    ]


def check(rules: list[tuple[bool, str]]) -> None:
    """Stop with the first failed rule's sentence, which names its flag."""
    for ok, message in rules:
        if not ok:
            sys.exit(f"error: {message}")


# --- environments --------------------------------------------------------------------------------------------------
PAPER_IDS = {"LunarLander-v2": "LunarLander-v3", "LunarLanderContinuous-v2": "LunarLanderContinuous-v3"}


def resolve_env_id(env_id: str) -> str:
    """--env-id as gymnasium 1.x registers it (the paper's -v2 ids run their -v3 successors; `module:Env-v0` imports
    module first), or one sentence on why it is not an environment."""
    if env_id in PAPER_IDS:
        print(f"note: {env_id} is not in gymnasium 1.x; running its successor {PAPER_IDS[env_id]}.")
        env_id = PAPER_IDS[env_id]
    module, _, name = env_id.rpartition(":")
    if module:  # `my_module:MyEnv-v0`: import the module that registers it, as gym.make does
        try:
            importlib.import_module(module)
        except Exception as e:
            sys.exit(f"error: --env-id {env_id}: module {module} cannot be imported ({type(e).__name__}: {e}).")
    if name not in gym.registry:
        sys.exit(f"error: --env-id {env_id} is not a registered gymnasium environment.")
    return env_id


def env_seeds(seed: int, num_envs: int, step: int = 0) -> list[int]:
    """The seeds of a run's environments at its start (step 0) or at a resume from `step`: numpy's SeedSequence of
    (seed, step), so that no two seeds share an environment stream. (CleanRL seeds env i with seed + i: seeds 1 and 2
    would share num_envs - 1 of their envs' episodes.) Below 2^31 - 2^16: envpool seeds its env i with base + i."""
    return [int(x) for x in np.random.SeedSequence([seed, step]).generate_state(num_envs) % (2**31 - 2**16)]


def make_env(env_id: str, video_dir: str | None = None):
    """A thunk making one env: its actions clipped to a Box's bounds, episodes filmed to video_dir (--capture-video)."""

    def thunk():
        if video_dir is None:
            env = gym.make(env_id)
        else:  # films episodes 0, 1, 8, 27, ... (gymnasium's capped cubic schedule), then every 1000th
            env = gym.wrappers.RecordVideo(gym.make(env_id, render_mode="rgb_array"), video_dir)
        return gym.wrappers.ClipAction(env) if isinstance(env.action_space, gym.spaces.Box) else env

    return thunk


class EnvpoolVecEnv:
    """envpool's vector env with gymnasium's SAME_STEP autoreset semantics: a finished env is reset within the
    step that ended it and its final observation is in infos["final_obs"], so the rollout treats both alike.
    One envpool per seed, side by side as one vector env. envpool seeds its env i with base + i: the base of a
    seed's pool is the seed of its first environment, and a reset with seeds makes the pools anew (envpool's own
    reset takes none), except the first reset with the seeds the pools were made with."""

    def __init__(self, env_id: str, num_envs: int, seeds: list[int]):
        try:
            import envpool
        except ImportError:
            sys.exit('error: --env-backend envpool needs the envpool package: pip install -e ".[envpool]".')
        if env_id not in envpool.list_all_envs():
            sys.exit(f"error: --env-id {env_id} is not provided by envpool; use --env-backend gymnasium.")
        self.make = lambda base: envpool.make(env_id, env_type="gymnasium", num_envs=num_envs, seed=base)
        self.bases = [env_seeds(s, num_envs)[0] for s in seeds]
        self.pools, self.fresh = [self.make(base) for base in self.bases], True
        self.num_envs, self.single_observation_space, self.single_action_space = (
            num_envs * len(seeds),
            self.pools[0].observation_space,
            self.pools[0].action_space,
        )
        box = isinstance(self.single_action_space, gym.spaces.Box)
        self.bounds = (self.single_action_space.low, self.single_action_space.high) if box else None

    def reset(self, seed: list[int] | None = None):
        bases = self.bases if seed is None else list(np.atleast_1d(seed)[:: self.num_envs // len(self.pools)])
        if seed is not None and (bases != self.bases or not self.fresh):
            for pool in self.pools:
                pool.close()
            self.bases, self.pools = bases, [self.make(int(base)) for base in bases]
        self.fresh = False
        return np.concatenate([pool.reset()[0] for pool in self.pools]), {}

    def step(self, actions: np.ndarray):
        if self.bounds is not None:
            actions = np.clip(actions, *self.bounds)  # as gymnasium's ClipAction
        steps = [pool.step(a) for pool, a in zip(self.pools, np.split(actions, len(self.pools)))]
        obs, reward, terminated, truncated = (np.concatenate(x) for x in zip(*(s[:4] for s in steps)))
        infos, done = {}, terminated | truncated
        if done.any():  # reset now; without it envpool would ignore the next action of these envs
            ids = np.flatnonzero(done)
            infos["final_obs"], infos["_final_obs"] = np.empty(self.num_envs, dtype=object), done
            infos["final_obs"][ids] = list(obs[ids])
            n = self.num_envs // len(self.pools)
            for k in np.unique(ids // n):
                own = ids[ids // n == k]
                obs[own] = self.pools[k].reset(own - k * n)[0]
        return obs, reward, terminated, truncated, infos

    def close(self) -> None:
        for pool in self.pools:
            pool.close()


def make_envs(
    env_id: str,
    num_envs: int,
    video_dir: str | None = None,
    backend: str = "gymnasium",
    seeds: list[int] = (0,),
    actions: tuple = (gym.spaces.Discrete, gym.spaces.Box),
):
    """num_envs envs for each seed, side by side (reset seeds them: see Rollout), with `actions` the action spaces the
    script takes (--env-id, --env-backend, --capture-video); one sentence for an environment it cannot use."""
    # SAME_STEP autoreset: a finished env resets inside the step that ended it, so every step's action counts
    try:
        if backend == "envpool":
            if video_dir is not None:
                sys.exit("error: --capture-video needs --env-backend gymnasium.")
            envs = EnvpoolVecEnv(env_id, num_envs, list(seeds))
        else:
            envs = gym.vector.SyncVectorEnv(
                [make_env(env_id, video_dir if i == 0 else None) for i in range(num_envs * len(seeds))],
                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
            )
    except (gym.error.Error, ImportError) as e:  # ImportError: gymnasium refuses some ids under the installed mujoco
        sys.exit(f"error: --env-id {env_id} cannot be made{' with --capture-video' if video_dir else ''}: {e}")
    if not isinstance(envs.single_observation_space, gym.spaces.Box):
        sys.exit(
            f"error: --env-id {env_id} has {type(envs.single_observation_space).__name__} observations; these scripts need Box (array) ones."
        )
    if len(envs.single_observation_space.shape) != 1:
        sys.exit(
            f"error: --env-id {env_id} has observations of shape {envs.single_observation_space.shape}; these scripts need flat Box ones (one dimension)."
        )
    if not isinstance(envs.single_action_space, actions):
        sys.exit(
            f"error: --env-id {env_id} has {type(envs.single_action_space).__name__} actions; this script needs "
            f"{' or '.join(a.__name__ for a in actions)} ones."
        )
    return envs


# --- normalisation and the rollout's state ---------------------------------------------------------------------
def clip10(x: np.ndarray) -> np.ndarray:
    """x clipped to [-10, 10], as the normalisation wrappers clip (--norm-obs, --norm-reward)."""
    return np.minimum(np.maximum(x, -10.0), 10.0)  # np.clip's wrapper is slow on small arrays


class RunningMeanStd:
    """Running mean and variance over batches (parallel algorithm), as gymnasium's normalisation wrappers keep them.
    With `groups` > 1, one set of statistics per group: per seed with --num-seeds, per env with --norm-stats env."""

    def __init__(self, shape: tuple = (), groups: int = 1):
        self.mean, self.var, self.count, self.groups = (
            np.zeros((groups,) + shape),
            np.ones((groups,) + shape),
            np.full(groups, 1e-4),
            groups,
        )

    def update(self, x: np.ndarray, groups: np.ndarray | None = None) -> None:
        """Add rows in equal consecutive blocks of the groups, or one row to each group in `groups`."""
        x, at = (x.reshape((self.groups, -1) + x.shape[1:]), slice(None)) if groups is None else (x[:, None], groups)
        n = x.shape[1]
        batch_mean, batch_var = x.mean(1), x.var(1) if n > 1 else 0.0  # numpy's var costs more than the env step
        delta, total = batch_mean - self.mean[at], self.count[at] + n
        c, t = (a.reshape(a.shape + (1,) * (delta.ndim - 1)) for a in (self.count[at], total))
        # in place: the same arithmetic as on copies, without copying per step
        self.mean[at] = self.mean[at] + delta * n / t
        self.var[at] = (self.var[at] * c + batch_var * n + delta**2 * c * n / t) / t  # c is read before count changes
        self.count[at] = total

    def rows(self, stat: np.ndarray, n: int) -> np.ndarray:
        """A statistic for n rows in equal consecutive blocks of the groups (one group: as it is, it broadcasts)."""
        return stat if self.groups == 1 else np.repeat(stat, n // self.groups, axis=0)

    def normalize(self, x: np.ndarray, group: np.ndarray | None = None) -> np.ndarray:
        """(x - mean) / sqrt(var + 1e-8), clipped to [-10, 10], as float32; row i with the statistics of group[i] if given."""
        mean, var = (
            (self.rows(self.mean, len(x)), self.rows(self.var, len(x)))
            if group is None
            else (self.mean[group], self.var[group])
        )
        return clip10((x - mean) / np.sqrt(var + ETA)).astype(np.float32)

    def merged(self, first: int, size: int) -> dict:
        """The statistics of groups first .. first+size-1 as one set (a seed's, with --norm-stats env), as tensors."""
        c, m, v = self.count[first : first + size], self.mean[first : first + size], self.var[first : first + size]
        if size > 1:
            w = (c / c.sum()).reshape((-1,) + (1,) * (m.ndim - 1))
            mean = (w * m).sum(0)
            m, v, c = mean[None], ((w * (v + (m - mean) ** 2)).sum(0))[None], c.sum()[None]
        return {"mean": torch.tensor(m[0]), "var": torch.tensor(v[0]), "count": float(c[0])}


class Rollout:
    """The rollout's state between batches: the envs, their normalisation statistics (--norm-obs, --norm-reward,
    --norm-stats), the episodes in progress; each script's `collect` steps the envs with it and fills the batch.

    Normalisation follows CleanRL's wrappers (NormalizeObservation, NormalizeReward, both clipped to 10), with one set
    of statistics shared by all envs of a run so it can be saved with the model, or with --norm-stats env one set per
    env that also sees each final observation, as those wrappers inside each env keep them. Returns are logged raw.
    With a list of seeds (--num-seeds), the envs are those of each seed's run side by side, seed-major, and each
    seed keeps its own statistics.
    """

    def __init__(
        self,
        envs: gym.vector.VectorEnv,
        num_steps: int,
        gamma: float,
        norm_obs: bool,
        norm_reward: bool,
        seed: int | list[int],
        bootstrap_truncation: bool = True,
        norm_stats: str = "run",
    ):
        self.envs, self.num_steps, self.gamma, self.bootstrap_truncation = envs, num_steps, gamma, bootstrap_truncation
        space = envs.single_action_space  # Discrete(n, start=s) takes actions s..s+n-1; the policy indexes 0..n-1
        self.action_start = int(space.start) if isinstance(space, gym.spaces.Discrete) else 0
        seeds = [seed] if isinstance(seed, int) else seed
        n, self.num_seeds, self.per_env = envs.num_envs, len(seeds), norm_stats == "env"
        self.seed_of = np.repeat(np.arange(len(seeds)), n // len(seeds))  # env column -> index of its seed
        self.group_of = np.arange(n) if self.per_env else self.seed_of  # env column -> its set of statistics
        groups = n if self.per_env else len(seeds)
        self.obs_rms = RunningMeanStd(envs.single_observation_space.shape, groups) if norm_obs else None
        self.return_rms = RunningMeanStd((), groups) if norm_reward else None
        self.discounted_return, self.episode_return, self.episode_length = (
            np.zeros(n),
            np.zeros(n),
            np.zeros(n, dtype=np.int64),
        )
        self.seeds, self.n_per_seed = seeds, n // len(seeds)
        self.next_obs = self.normalize_obs(envs.reset(seed=self.env_seeds(0))[0], update=True)

    def env_seeds(self, step: int) -> list[int]:
        return [e for s in self.seeds for e in env_seeds(s, self.n_per_seed, step)]

    def normalize_obs(self, obs: np.ndarray, update: bool, columns: np.ndarray | None = None) -> np.ndarray:
        """The observations of all envs, or of the env `columns` given."""
        if self.obs_rms is None:
            return obs.astype(np.float32)
        if update:
            self.obs_rms.update(obs)
        return self.obs_rms.normalize(obs, None if columns is None else self.group_of[columns])

    def scale_reward(self, reward: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        if self.return_rms is None:
            return reward
        self.discounted_return = self.discounted_return * self.gamma * (1 - terminated) + reward
        self.return_rms.update(self.discounted_return)
        return clip10(reward / np.sqrt(self.return_rms.rows(self.return_rms.var, len(reward)) + ETA))

    def saved_obs_stats(self, k: int) -> dict | None:
        """Seed k's observation statistics as its saved model keeps them (its envs' sets merged, with --norm-stats env)."""
        if self.obs_rms is None:
            return None
        size = self.obs_rms.groups // self.num_seeds
        return self.obs_rms.merged(k * size, size)

    def state_dict(self) -> dict:
        """What a checkpoint keeps of the rollout: normalisation statistics and the discounted-return state."""
        # copies: the statistics change in place
        stats = {
            name: rms and {key: torch.from_numpy(getattr(rms, key).copy()) for key in ("mean", "var", "count")}
            for name, rms in (("obs_rms", self.obs_rms), ("return_rms", self.return_rms))
        }
        return {**stats, "discounted_return": torch.from_numpy(self.discounted_return)}

    def restore(self, state: dict, step: int) -> None:
        """Continue from a checkpoint's statistics. The environments' own state is not saved: they restart from a
        reset seeded for `step` (env_seeds), and the episodes they were in are not counted."""
        for name in ("obs_rms", "return_rms"):
            if getattr(self, name) is not None:
                rms = getattr(self, name)
                rms.mean, rms.var, rms.count = (state[name][key].numpy().copy() for key in ("mean", "var", "count"))
        self.discounted_return = state["discounted_return"].numpy().copy()
        self.episode_return[:], self.episode_length[:] = 0, 0
        # the statistics already count the observations that followed the checkpointed step: these are not added
        self.next_obs = self.normalize_obs(self.envs.reset(seed=self.env_seeds(step))[0], update=False)


# --- many seeds in one process (--num-seeds) ---------------------------------------------------------------------
def traced(fn):
    """With --num-seeds > 1: fn, a function of tensors, run as the graph of the operations it makes, recorded once per input shapes (see
    record): the same arithmetic without the Python overhead that vmap and functional_call add to every call, which
    is most of the cost for networks this small. Where recording fails, fn runs as it is."""
    graphs = {}

    def call(*xs: torch.Tensor):
        key = tuple((x.shape, x.dtype) for x in xs)
        if key not in graphs:
            graphs[key] = record(fn, xs)
        if graphs[key] is None:
            return fn(*xs)
        # replayed as recorded: the JIT's own rewrites after a few calls would make a resumed run (which records
        # anew) round differently from one never stopped
        with torch.jit.optimized_execution(False):
            return graphs[key](*xs)

    return call


NOTED_EAGER = []


def record(fn, xs: tuple):
    """fn recorded by torch.fx's make_fx (through vmap and functional_call) and replayed by torch.jit, or None where the
    installed torch cannot do it (one note is printed; fn then runs eagerly, to the same results, more slowly)."""
    rng = torch.get_rng_state()
    try:
        from torch.fx.experimental.proxy_tensor import make_fx  # experimental: imported only where it is used

        with warnings.catch_warnings():
            # torch.jit.trace: deprecated for torch.compile, which needs a C++ compiler
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            return torch.jit.trace(make_fx(fn)(*xs), xs, check_trace=False)
    except Exception as e:
        if not NOTED_EAGER:
            NOTED_EAGER.append(e)
            print(
                f"note: the seeds' batched functions run eagerly, more slowly (recording them failed: {type(e).__name__}: {e})."
            )
        return None
    finally:
        torch.set_rng_state(rng)  # recording ran fn: its random draws are not the run's


def seeded(seed: int, make):
    """make(), with torch seeded by `seed` first: each seed's agent starts as its single run's."""
    torch.manual_seed(seed)
    return make()


class Seeds:
    """The agents of --num-seeds runs trained side by side in one process, as PureJaxRL vmaps training over seeds.

    With one seed, the Agent's own methods and parameters are used. With K, the K agents' parameters are stacked
    along a leading seed dimension (torch.func.stack_module_state) and each Agent method runs for all seeds at once
    (torch.func.vmap over functional_call), the per-seed code unchanged. Rows of every input are seed-major: with m
    rows per seed, seed k owns rows k m .. (k + 1) m - 1, and each row meets only its seed's parameters. Seeds share
    no parameter, so the gradient of the sum of their losses is each seed's own gradient, and an element-wise
    optimizer over the stacked parameters (Adam, RMSprop) is K independent optimizers."""

    def __init__(self, agents: list[nn.Module]):
        self.agent, self.num_seeds = agents[0], len(agents)
        if self.num_seeds == 1:  # the Agent's own parameters and methods
            self.params, self.act, self.evaluate = (
                dict(self.agent.named_parameters()),
                self.agent.act,
                self.agent.evaluate,
            )
            return
        self.params = torch.func.stack_module_state(agents)[0]
        # the computation only; the parameters are self.params
        base, names = copy.deepcopy(self.agent).to("meta"), list(self.params)

        def call(method, *tensors):  # the parameters, then the method's inputs
            return torch.func.functional_call(base, dict(zip(names, tensors)), (method,) + tensors[len(names) :])

        self.vmapped = {
            m: torch.func.vmap(functools.partial(call, m), randomness="different")
            for m in ("act", "evaluate", "get_value")
        }
        self.batched = {m: traced(f) for m, f in self.vmapped.items()}

    def run(self, method: str, *xs: torch.Tensor):
        if self.num_seeds == 1:
            return getattr(self.agent, method)(*xs)
        out = self.batched[method](*self.params.values(), *(x.unflatten(0, (self.num_seeds, -1)) for x in xs))
        return tuple(y.flatten(0, 1) for y in out) if isinstance(out, tuple) else out.flatten(0, 1)

    def act(self, x: torch.Tensor):
        return self.run("act", x)

    def evaluate(self, x: torch.Tensor, action: torch.Tensor):
        return self.run("evaluate", x, action)

    def get_value(self, x: torch.Tensor, seed: np.ndarray | None = None) -> torch.Tensor:
        """Values of seed-major rows, or of rows from a few envs whose seed indices are `seed`."""
        if seed is None or self.num_seeds == 1:
            return self.run("get_value", x)
        own = [p[torch.from_numpy(seed)] for p in self.params.values()]  # each row with its seed's parameters
        return self.vmapped["get_value"](*own, x.unsqueeze(1)).flatten()  # not traced: the number of rows varies

    def per_seed(self, fn):
        """fn of one seed's tensors, applied to each seed's block of seed-major tensors; returns (K, ...) results.
        With one seed, fn itself."""
        if self.num_seeds == 1:
            return fn
        batched = traced(torch.func.vmap(fn))
        return lambda *xs: batched(*(x.unflatten(0, (self.num_seeds, -1)) for x in xs))

    def seed_major(self, x: torch.Tensor) -> torch.Tensor:
        """A rollout tensor (num_steps, K num_envs, ...) as rows (K num_steps num_envs, ...): seed by seed, each in its
        single run's order (CleanRL's reshape((-1,) + shape) with one seed)."""
        return (
            x.flatten(0, 1)
            if self.num_seeds == 1
            else x.unflatten(1, (self.num_seeds, -1)).transpose(0, 1).flatten(0, 2)
        )

    def by_seed(self, rows: torch.Tensor) -> torch.Tensor:
        """Seed-major rows as (K, rows of each seed, ...)."""
        return rows.view(self.num_seeds, -1, *rows.shape[1:])

    def minibatch_indices(self, batch_size: int, minibatch_size: int) -> list[torch.Tensor]:
        """One epoch's minibatches: each seed draws its own permutation of its batch_size rows (CleanRL's b_inds), and
        minibatch j holds slice j of every seed's permutation, as seed-major row indices."""
        perm = (
            torch.stack([torch.randperm(batch_size) for _ in range(self.num_seeds)])
            + torch.arange(self.num_seeds)[:, None] * batch_size
        )
        return [perm[:, start : start + minibatch_size].flatten() for start in range(0, batch_size, minibatch_size)]

    def parameters(self) -> list[torch.Tensor]:
        return list(self.params.values())

    def clip_grad_norm_(self, max_norm: float) -> torch.Tensor:
        """nn.utils.clip_grad_norm_ for each seed's own gradient; returns the K norms before clipping."""
        grads = [p.grad for p in self.params.values()]
        if self.num_seeds == 1:
            return nn.utils.clip_grad_norm_(self.parameters(), max_norm, foreach=True).view(1)
        norms = torch.linalg.vector_norm(
            torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads]), dim=0
        )
        scale = torch.clamp(max_norm / (norms + 1e-6), max=1.0)
        for g in grads:
            g.mul_(scale.view((-1,) + (1,) * (g.dim() - 1)))
        return norms

    def non_finite_seeds(self) -> list[int]:
        """The seeds with a parameter that is not finite."""
        bad = torch.zeros(self.num_seeds, dtype=torch.bool)
        for p in self.params.values():
            bad |= ~torch.isfinite(
                p.detach().reshape(self.num_seeds, -1) if self.num_seeds > 1 else p.detach().reshape(1, -1)
            ).all(1)
        return np.flatnonzero(bad.numpy()).tolist()

    def set_seed_params(self, k: int, params: dict) -> None:
        with torch.no_grad():
            for name, p in self.params.items():
                (p[k] if self.num_seeds > 1 else p).copy_(params[name])

    def unstack(self) -> list[nn.Module]:
        """One Agent per seed holding that seed's parameters (with one seed, the Agent trained)."""
        if self.num_seeds == 1:
            return [self.agent]
        agents = [copy.deepcopy(self.agent) for _ in range(self.num_seeds)]
        for k, agent in enumerate(agents):
            agent.load_state_dict({name: p[k].detach().clone() for name, p in self.params.items()})
        return agents


class Stats:
    """Each seed's logged quantities (`names`, the script's LOGGED, and the gradient norm), summed over an iteration's updates."""

    def __init__(self, num_seeds: int, names: tuple[str, ...]):
        self.names, self.sums, self.grad_norms, self.num_updates, self.latest = (
            names,
            torch.zeros(num_seeds, len(names)),
            torch.zeros(num_seeds),
            0,
            None,
        )

    def add(self, logged: torch.Tensor, grad_norm: torch.Tensor) -> None:
        self.latest = logged.view(len(self.sums), len(self.names))
        self.sums += self.latest
        self.grad_norms += grad_norm
        self.num_updates += 1

    def last(self, name: str) -> torch.Tensor:
        """The first seed's `name` in the latest minibatch."""
        return self.latest[0, self.names.index(name)]

    def means(self, k: int) -> dict:
        """Seed k's means over the iteration, by name."""
        return {
            **dict(zip(self.names, (self.sums[k] / self.num_updates).tolist())),
            "grad_norm": (self.grad_norms[k] / self.num_updates).item(),
        }


def explained_variance(returns: torch.Tensor, values: torch.Tensor) -> float:
    """1 - Var(R - V) / Var(R): how much of the returns' variance the value function explains (nan if R is constant)."""
    var_y = returns.var().item() if len(returns) > 1 else 0.0
    return np.nan if var_y == 0 else 1 - (returns - values).var().item() / var_y


# --- logging, checkpoints (--checkpoint-every, --resume) and failures ----------------------------------------------
def rng_state() -> dict:
    """The random states a run draws from (python, numpy, torch), in a form torch.load(weights_only=True) reads back."""
    version, mt, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "python": [version, list(mt), gauss],
        "numpy": [name, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached],
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict) -> None:
    """Put back what rng_state took (--resume)."""
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(mt), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])


def save_checkpoint(path: str, state: dict) -> None:
    """Write a checkpoint (--checkpoint-every) whole or not at all."""
    torch.save(state, path + ".tmp")
    os.replace(path + ".tmp", path)  # the previous checkpoint is replaced only once this one is complete


RESUME_MAY_CHANGE = (
    "total_timesteps",
    "resume",
    "checkpoint_every",
    "run_dir",
    "num_threads",
    "track",
    "wandb_project_name",
    "wandb_entity",
)


def load_checkpoint(path: str, args, script: str) -> dict:
    """The checkpoint --resume continues from, or one sentence on why it cannot."""
    if not os.path.exists(path):
        sys.exit(f"error: --resume: there is no checkpoint {path} (a run writes one with --checkpoint-every).")
    try:
        state = torch.load(path, weights_only=True)
    except Exception as e:
        sys.exit(f"error: --resume: {path} cannot be read ({type(e).__name__}); it is damaged or not a checkpoint.")
    if not isinstance(state, dict) or not isinstance(state.get("args"), dict) or state.get("script") != script:
        made_by = state.get("script") if isinstance(state, dict) else None
        sys.exit(
            f"error: --resume: {path} is not a checkpoint of {script}{f' (it is of {made_by})' if made_by else ''}."
        )
    for key, value in vars(args).items():
        if key not in RESUME_MAY_CHANGE and state["args"].get(key) != value:
            sys.exit(
                f"error: --resume: the checkpoint was made with --{key.replace('_', '-')} {state['args'].get(key)}, not {value}; "
                "only --total-timesteps may change."
            )
    if state["global_step"] > args.total_timesteps:
        sys.exit(
            f"error: --resume: --total-timesteps {args.total_timesteps} is below the checkpoint's {state['global_step']} steps."
        )
    return state


class Experiment:
    """The bookkeeping of this process's runs, one per seed: names and folders, a TensorBoard writer each (and a W&B
    run with --track), the checkpoint of them all and --resume, the learning-rate schedule across a resume, seeds
    that failed, the progress line and the saved models."""

    def __init__(self, args, env_id: str, script: str):
        self.args, self.env_id, self.script = args, env_id, script
        self.seeds = [args.seed + k for k in range(args.num_seeds)]
        name = args.run_name or f"{env_id}__{args.exp_name}__{{seed}}__{int(time.time())}"
        self.run_names = [name.replace("{seed}", str(s)) for s in self.seeds]
        self.folders = [os.path.join(args.run_dir, n) for n in self.run_names]
        self.video_dir = f"videos/{self.run_names[0]}" if args.capture_video else None
        self.checkpoint = os.path.join(self.folders[0], "checkpoint.pt")  # one for all the seeds
        self.writers, self.wandb, self.wandb_ids, self.lr_anchor = [], [], [None] * len(self.seeds), None
        self.failed, self.frozen, self.last_good, self.finished_before = {}, {}, None, False

    def start(self, agents, optimizer, rollout, num_iterations: int, generators=()) -> tuple[int, int]:
        """Open the writers; with --resume, first restore everything from the checkpoint. Returns (first iteration, step)."""
        self.agents, self.optimizer, self.rollout, self.generators, self.num_iterations = (
            agents,
            optimizer,
            rollout,
            generators,
            num_iterations,
        )
        first_iteration, global_step = 1, 0
        if self.args.resume:
            state = load_checkpoint(self.checkpoint, self.args, self.script)
            with torch.no_grad():
                for name, p in agents.params.items():
                    p.copy_(state["params"][name])
            optimizer.load_state_dict(state["optimizer"])
            rollout.restore(state["rollout"], state["global_step"])
            set_rng_state(state["rng"])
            for g, s in zip(generators, state["generators"]):
                g.set_state(s)
            first_iteration, global_step, self.lr_anchor = (
                state["iteration"] + 1,
                state["global_step"],
                state["lr_anchor"],
            )
            self.failed, self.wandb_ids = {int(k): v for k, v in state["failed"].items()}, state["wandb_ids"]
            self.frozen = {k: {name: p[k].clone() for name, p in agents.params.items()} for k in self.failed}
            # a failure after the checkpoint, in the attempt that was killed, is undone
            for k, folder in enumerate(self.folders):
                if k not in self.failed and os.path.exists(os.path.join(folder, "failed.json")):
                    os.remove(os.path.join(folder, "failed.json"))
            if state["num_iterations"] != num_iterations:  # a new budget: anneal from the last rate used, never up
                self.lr_anchor = (state["iteration"], self.lr_fraction(state["iteration"], state["num_iterations"]))
            if state["iteration"] >= state["num_iterations"] and first_iteration > num_iterations:
                print(f"{', '.join(self.run_names)}: finished at step {global_step}; nothing to resume.")
                self.finished_before = True
                return first_iteration, global_step
            print(
                f"resuming {', '.join(self.run_names)} at step {global_step} (iteration {first_iteration} of {num_iterations}); environments restart from a reset."
            )
            made = [
                int(f.split(".")[3])
                for d in self.folders
                if os.path.isdir(d)
                for f in os.listdir(d)
                if f.startswith("events.out.tfevents.")
            ]
            # TensorBoard reads event files in the order of their names,
            time.sleep(max(0.0, max(made, default=0) + 1 - time.time()))
            # which begin with the second they were made: this run's (with the purge) must come after the killed run's
        if self.args.track:
            self.start_wandb()
        self.writers = [
            SummaryWriter(f, purge_step=global_step + 1 if self.args.resume else None) for f in self.folders
        ]
        for s, writer in zip(self.seeds, self.writers):
            if not self.args.resume:  # events after the checkpoint are purged (purge_step); those before it stay
                writer.add_text(
                    "hyperparameters",
                    "|param|value|\n|-|-|\n"
                    + "\n".join(f"|{k}|{v}|" for k, v in {**vars(self.args), "seed": s}.items()),
                )
        self.first_step, self.start_time, self.recent_returns, self.shown = (
            global_step,
            time.time(),
            [[] for _ in self.seeds],
            0,
        )
        self.keep_last_good(agents)
        return first_iteration, global_step

    def start_wandb(self) -> None:
        """One W&B run per seed, named and configured as its TensorBoard run; a resumed run continues its W&B run."""
        try:
            import wandb
        except ImportError:
            sys.exit('error: --track needs the wandb package: pip install -e ".[track]".')
        for k, (s, name) in enumerate(zip(self.seeds, self.run_names)):
            run = wandb.init(
                project=self.args.wandb_project_name,
                entity=self.args.wandb_entity,
                name=name,
                config={**vars(self.args), "seed": s},
                id=self.wandb_ids[k],
                resume="allow" if self.wandb_ids[k] else None,
                reinit="create_new",
            )
            run.define_metric("*", step_metric="global_step")
            self.wandb.append(run)
            self.wandb_ids[k] = run.id

    def lr_fraction(self, iteration: int, num_iterations: int) -> float:
        """The learning rate's share of --learning-rate at `iteration` under --anneal-lr: 1 - (iteration - 1) / num_iterations
        (CleanRL); after a resume that changed --total-timesteps, linear from the last share used to 0 at the new end."""
        if self.lr_anchor is None:
            return 1.0 - (iteration - 1.0) / num_iterations
        last_iteration, fraction = self.lr_anchor
        return fraction * (num_iterations + 1 - iteration) / (num_iterations + 1 - last_iteration)

    def log(self, k: int, step: int, group: str, **scalars) -> None:
        """Seed k's scalars, as {group}/{name}, to its TensorBoard run (and W&B run); a failed seed logs no more."""
        if k in self.failed:
            return
        for name, value in scalars.items():
            self.writers[k].add_scalar(f"{group}/{name}", value, step)
        if self.wandb:
            self.wandb[k].log({**{f"{group}/{name}": value for name, value in scalars.items()}, "global_step": step})

    def histogram(self, k: int, step: int, tag: str, values: torch.Tensor) -> None:
        if k not in self.failed:
            # 20 bins; the default 1500 cost 1 ms
            self.writers[k].add_histogram(tag, values, step, bins=np.linspace(0, 1, 21))

    def log_episodes(self, episodes: list, global_step: int) -> None:
        """The episodes that ended in a rollout that began at global_step, each at the step it ended."""
        for k, t, episode_return, episode_length in episodes:
            self.log(
                k,
                global_step + (t + 1) * self.args.num_envs,
                "charts",
                episodic_return=episode_return,
                episodic_length=episode_length,
            )
            self.recent_returns[k] = (self.recent_returns[k] + [episode_return])[-20:]

    def sps(self, global_step: int) -> int:
        """Each seed's steps per second since this process started."""
        return int((global_step - self.first_step) / (time.time() - self.start_time))

    def progress(self, iteration: int, num_iterations: int, global_step: int) -> None:
        """A line at every 5% of the run: steps, speed and each seed's mean return over its last 20 episodes."""
        if iteration * 20 // num_iterations > self.shown or iteration == num_iterations:
            self.shown = iteration * 20 // num_iterations
            K, batch_size = len(self.seeds), self.args.num_envs * self.args.num_steps
            mean_return = " ".join(
                "failed" if k in self.failed else f"{np.mean(r):.1f}" if r else "n/a"
                for k, r in enumerate(self.recent_returns)
            )
            print(
                f"{global_step}/{num_iterations * batch_size} steps | SPS {self.sps(global_step)}{f' per seed x {K} seeds' if K > 1 else ''} | mean return (last 20 episodes) {mean_return}"
            )

    def check_finite(self, loss: torch.Tensor, agents, iteration: int, global_step: int) -> None:
        """Stop each seed whose loss is not finite (one loss per seed)."""
        if not torch.isfinite(loss).all():
            for k in np.flatnonzero(~torch.isfinite(loss.reshape(-1)).numpy()):
                self.fail(int(k), iteration, global_step, "the loss became non-finite")

    def after_update(self, agents, iteration: int, global_step: int) -> None:
        """Stop each seed whose parameters are not finite; put back the frozen parameters of every stopped seed."""
        for k in agents.non_finite_seeds():
            self.fail(k, iteration, global_step, "a parameter became non-finite")
        for k, params in self.frozen.items():
            agents.set_seed_params(k, params)
        self.keep_last_good(agents)

    def keep_last_good(self, agents) -> None:
        """The parameters a seed that fails in the next iteration is frozen at (one seed: the process ends instead)."""
        if len(self.seeds) > 1:
            self.last_good = {name: p.detach().clone() for name, p in agents.params.items()}

    def fail(self, k: int, iteration: int, global_step: int, reason: str) -> None:
        """Seed k stops: its parameters stay as they were before this iteration, its folder gets failed.json, it logs
        and saves nothing more; the other seeds go on. When every seed has stopped, the process exits with code 3."""
        if k in self.failed:
            return
        self.failed[k] = {"seed": self.seeds[k], "iteration": iteration, "global_step": global_step, "reason": reason}
        if self.last_good is not None:
            self.frozen[k] = {name: p[k] for name, p in self.last_good.items()}
        os.makedirs(self.folders[k], exist_ok=True)
        with open(os.path.join(self.folders[k], "failed.json.tmp"), "w") as f:
            json.dump(self.failed[k], f)
        os.replace(os.path.join(self.folders[k], "failed.json.tmp"), os.path.join(self.folders[k], "failed.json"))
        rest = len(self.seeds) - len(self.failed)
        print(
            f"error: seed {self.seeds[k]} ({self.run_names[k]}): {reason} at iteration {iteration} (step {global_step}); "
            f"it stops there{f', the other {rest} seed(s) go on' if rest else ''}.",
            file=sys.stderr,
            flush=True,
        )
        if not rest:
            self.close()
            sys.exit(3)

    def maybe_checkpoint(self, iteration: int, global_step: int) -> None:
        every, batch_size = self.args.checkpoint_every, self.args.num_envs * self.args.num_steps
        if every and iteration < self.num_iterations and global_step // every > (global_step - batch_size) // every:
            self.write_checkpoint(iteration, global_step)

    def write_checkpoint(self, iteration: int, global_step: int) -> None:
        for writer in self.writers:
            writer.flush()  # every event up to this step is on disk before the checkpoint says the run got here
        save_checkpoint(
            self.checkpoint,
            {
                "script": self.script,
                "args": vars(self.args),
                "run_names": self.run_names,
                "iteration": iteration,
                "num_iterations": self.num_iterations,
                "global_step": global_step,
                "lr_anchor": self.lr_anchor,
                "params": {k: p.detach() for k, p in self.agents.params.items()},
                "optimizer": self.optimizer.state_dict(),
                "rollout": self.rollout.state_dict(),
                "rng": rng_state(),
                "generators": [g.get_state() for g in self.generators],
                "failed": self.failed,
                "wandb_ids": self.wandb_ids,
            },
        )

    def finish(self, agents, global_step: int) -> list:
        """Save each healthy seed's model, write the last checkpoint, close; exit with code 3 if a seed failed."""
        trained = agents.unstack()
        if not self.finished_before:
            for k, (s, folder, agent) in enumerate(zip(self.seeds, self.folders, trained)):
                if self.args.save_model and k not in self.failed:
                    path = os.path.join(folder, f"{self.args.exp_name}.pt")
                    torch.save(
                        {
                            "model": agent.state_dict(),
                            "args": {**vars(self.args), "seed": s},
                            "env_id": self.env_id,
                            "obs_rms": self.rollout.saved_obs_stats(k),
                            "script": self.script,
                        },
                        path + ".tmp",
                    )
                    os.replace(path + ".tmp", path)  # a killed save leaves no half-written model
                    print(f"model saved to {path}")
            # the last one, after the models: a checkpoint of a finished run means all of it is written
            if self.args.checkpoint_every:
                self.write_checkpoint(self.num_iterations, global_step)
        self.close()
        if self.failed:
            print(
                f"error: seed(s) {', '.join(str(f['seed']) for f in self.failed.values())} failed (failed.json in their folders); "
                "the other seeds finished.",
                file=sys.stderr,
            )
            sys.exit(3)
        return trained

    def close(self) -> None:
        for writer in self.writers:
            writer.close()
        for run in self.wandb:
            run.finish()
