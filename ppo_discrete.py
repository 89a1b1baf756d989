"""PPO with a Categorical policy, CleanRL-style, on the gymnasium 1.x vector API.

The baseline for capo_discrete.py: `diff ppo_discrete.py capo_discrete.py` shows CAPO and nothing else.
    python ppo_discrete.py --env-id CartPole-v1
"""
import copy
import functools
import importlib
import math
import os
import random
import sys
import time
import warnings
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import tyro
from torch.fx.experimental.proxy_tensor import make_fx
from torch.utils.tensorboard import SummaryWriter

PAPER_IDS = {"LunarLander-v2": "LunarLander-v3", "LunarLanderContinuous-v2": "LunarLanderContinuous-v3"}
ETA = 1e-8


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment, part of the run name"""
    seed: int = 1
    """seed of python, numpy, torch and the environments"""
    num_seeds: int = 1
    """train seeds seed, seed+1, ..., seed+num_seeds-1 side by side in this process (torch.func), each a full run"""
    num_threads: int = 1
    """torch CPU threads (one is fastest for networks this small)"""
    run_dir: str = "runs"
    """TensorBoard logs go to {run_dir}/{run_name}/"""
    run_name: str | None = None
    """the run's name; default {env_id}__{exp_name}__{seed}__{unix time}; a {seed} in it becomes each run's seed"""
    checkpoint_every: int = 0
    """write a checkpoint to {run_dir}/{run_name}/checkpoint.pt every this many steps (of each seed); 0: never"""
    resume: bool = False
    """continue the run named by --run-dir and --run-name from its checkpoint (only --total-timesteps may change)"""
    save_model: bool = False
    """save the agent (and normalisation statistics) to {run_dir}/{run_name}/{exp_name}.pt"""
    capture_video: bool = False
    """record episodes of the first environment to videos/{run_name}/"""
    env_backend: Literal["gymnasium", "envpool"] = "gymnasium"
    """the environments' implementation: gymnasium's, or envpool's C++ one (pip install -e ".[envpool]")"""

    # Algorithm specific arguments
    env_id: str = "CartPole-v1"
    """the gymnasium environment id (the paper's -v2 ids run their -v3 successors)"""
    total_timesteps: int = 500000
    """total environment steps of the experiment"""
    learning_rate: float = 2.5e-4
    """learning rate of the Adam optimizer"""
    num_envs: int = 4
    """number of parallel environments"""
    num_steps: int = 128
    """steps per environment per rollout"""
    anneal_lr: bool = True
    """anneal the learning rate linearly to zero"""
    gamma: float = 0.99
    """discount factor"""
    norm_obs: bool = False
    """normalise observations by running statistics, clipped to [-10, 10]"""
    norm_reward: bool = False
    """scale rewards by the running std of the discounted return, clipped to [-10, 10]"""
    num_minibatches: int = 4
    """number of minibatches per epoch"""
    update_epochs: int = 4
    """epochs of updates over each batch"""
    norm_adv: bool = True
    """normalise advantages (Eq. 15), over the scope of --norm-adv-scope"""
    norm_adv_scope: Literal["batch", "minibatch"] = "batch"
    """normalise advantages over the whole batch (Eq. 15) or over each minibatch (CleanRL)"""
    adv_clip: float | None = None
    """clip normalised advantages to [-adv_clip, adv_clip]; off when None"""
    ent_coef: float = 0.01
    """entropy coefficient c_e"""
    vf_coef: float = 0.5
    """value-loss coefficient c_v (CleanRL's loss is halved: its 0.5 is 0.25 here)"""
    clip_vloss: bool = False
    """clip the value loss as CleanRL: max of (V - R)^2 and (V_old + clip(V - V_old, +-clip_coef) - R)^2; off: Eq. 21"""
    truncation: Literal["bootstrap", "terminal"] = "bootstrap"
    """a time-limit truncation bootstraps from V(final obs), or ends the episode as a termination (CleanRL)"""
    max_grad_norm: float = 0.5
    """maximum norm of the gradient"""
    target_kl: float | None = None
    """stop the epochs of an iteration once approx_kl exceeds this; off when None"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_coef: float = 0.2
    """surrogate clip range epsilon"""


def check_args(args: Args) -> None:
    """Stop with one sentence naming the flag when settings are inconsistent."""
    batch_size = args.num_envs * args.num_steps
    rules = [
        (args.num_envs >= 1, f"--num-envs must be at least 1 (got {args.num_envs})."),
        (args.num_steps >= 1, f"--num-steps must be at least 1 (got {args.num_steps})."),
        (args.num_minibatches >= 1, f"--num-minibatches must be at least 1 (got {args.num_minibatches})."),
        (args.update_epochs >= 1, f"--update-epochs must be at least 1 (got {args.update_epochs})."),
        (args.num_threads >= 1, f"--num-threads must be at least 1 (got {args.num_threads})."),
        (args.num_seeds >= 1, f"--num-seeds must be at least 1 (got {args.num_seeds})."),
        (args.checkpoint_every >= 0, f"--checkpoint-every must be 0 (off) or a number of steps (got {args.checkpoint_every})."),
        (not args.resume or args.run_name is not None, "--resume needs the --run-name of the run to continue (the default name has a time stamp)."),
        (args.num_seeds == 1 or not args.capture_video, "--capture-video films a single run; it needs --num-seeds 1."),
        (args.num_seeds == 1 or args.run_name is None or "{seed}" in args.run_name,
         "--run-name names one run; with --num-seeds it needs a {seed} placeholder, e.g. --run-name 'CartPole__ppo__{seed}'."),
        (batch_size % max(args.num_minibatches, 1) == 0,
         f"--num-minibatches {args.num_minibatches} does not divide the batch of {batch_size} (num_envs x num_steps)."),
        (args.total_timesteps >= batch_size,
         f"--total-timesteps {args.total_timesteps} is smaller than one batch of {batch_size} steps."),
        (args.learning_rate > 0 and math.isfinite(args.learning_rate),
         f"--learning-rate must be positive and finite (got {args.learning_rate})."),
        (args.max_grad_norm > 0, f"--max-grad-norm must be positive (got {args.max_grad_norm})."),
        (0 <= args.vf_coef < math.inf, f"--vf-coef must be non-negative and finite (got {args.vf_coef})."),
        (0 <= args.ent_coef < math.inf, f"--ent-coef must be non-negative and finite (got {args.ent_coef})."),
        (args.target_kl is None or args.target_kl > 0, f"--target-kl must be positive (got {args.target_kl})."),
        (args.num_seeds == 1 or args.target_kl is None, "--target-kl ends each run's epochs at its own point; it needs --num-seeds 1."),
        (0 <= args.gamma <= 1, f"--gamma must lie in [0, 1] (got {args.gamma})."),
        (args.adv_clip is None or args.adv_clip > 0, f"--adv-clip must be positive (got {args.adv_clip})."),
        (args.adv_clip is None or args.norm_adv, "--adv-clip clips normalised advantages; it needs --norm-adv."),
        (args.norm_adv_scope == "batch" or batch_size // max(args.num_minibatches, 1) > 1,
         "--norm-adv-scope minibatch needs minibatches of at least 2 samples."),
        (0 <= args.gae_lambda <= 1, f"--gae-lambda must lie in [0, 1] (got {args.gae_lambda})."),
        (0 < args.clip_coef < 1, f"--clip-coef must lie in (0, 1) (got {args.clip_coef})."),
    ]
    for ok, message in rules:
        if not ok:
            sys.exit(f"error: {message}")


def resolve_env_id(env_id: str) -> str:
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


def make_env(env_id: str, video_dir: str | None = None):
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
    One envpool per seed (envpool seeds env i with seed + i), side by side as one vector env."""

    def __init__(self, env_id: str, num_envs: int, seeds: list[int]):
        try:
            import envpool
        except ImportError:
            sys.exit('error: --env-backend envpool needs the envpool package: pip install -e ".[envpool]".')
        if env_id not in envpool.list_all_envs():
            sys.exit(f"error: --env-id {env_id} is not provided by envpool; use --env-backend gymnasium.")
        self.pools = [envpool.make(env_id, env_type="gymnasium", num_envs=num_envs, seed=seed) for seed in seeds]
        self.num_envs, self.single_observation_space, self.single_action_space = num_envs * len(seeds), self.pools[0].observation_space, self.pools[0].action_space
        box = isinstance(self.single_action_space, gym.spaces.Box)
        self.bounds = (self.single_action_space.low, self.single_action_space.high) if box else None

    def reset(self, seed: list[int] | None = None):
        return np.concatenate([pool.reset()[0] for pool in self.pools]), {}  # seeded when made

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


def make_envs(env_id: str, num_envs: int, video_dir: str | None = None, backend: str = "gymnasium", seeds: list[int] = (0,)):
    # SAME_STEP autoreset: a finished env resets inside the step that ended it, so every step's action counts;
    # num_envs envs for each seed, side by side (reset seeds them: see Rollout)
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
    except gym.error.Error as e:
        sys.exit(f"error: --env-id {env_id} cannot be made{' with --capture-video' if video_dir else ''}: {e}")
    if not isinstance(envs.single_observation_space, gym.spaces.Box):
        sys.exit(f"error: --env-id {env_id} has {type(envs.single_observation_space).__name__} observations; these scripts need Box (array) ones.")
    if not isinstance(envs.single_action_space, gym.spaces.Discrete):
        sys.exit(f"error: --env-id {env_id} has {type(envs.single_action_space).__name__} actions; this script needs Discrete ones.")
    return envs


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_dim: int, n_actions: int):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, n_actions), std=0.01),
        )

    def forward(self, method: str, *xs: torch.Tensor):
        """agent(method, ...) calls that method: the one entry torch.func.functional_call has (see Seeds)."""
        return getattr(self, method)(*xs)

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def act(self, x: torch.Tensor):
        """Sample an action; returns (action, its log-probability, value)."""
        logp_all = torch.log_softmax(self.actor(x), dim=-1)
        action = torch.multinomial(logp_all.exp(), 1)
        return action.squeeze(-1), logp_all.gather(-1, action).squeeze(-1), self.get_value(x)

    def evaluate(self, x: torch.Tensor, action: torch.Tensor):
        """Returns (log-probability of action, entropy, value) under the current parameters."""
        logp_all = torch.log_softmax(self.actor(x), dim=-1)
        logprob = logp_all.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)
        return logprob, -(logp_all.exp() * logp_all).sum(-1), self.get_value(x)


def clip10(x: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(x, -10.0), 10.0)  # np.clip's wrapper is slow on small arrays


class RunningMeanStd:
    """Running mean and variance over batches (parallel algorithm), as gymnasium's normalisation wrappers keep them.
    With `groups` > 1, one set of statistics per group of equal consecutive rows (per seed with --num-seeds)."""

    def __init__(self, shape: tuple = (), groups: int = 1):
        self.mean, self.var, self.count, self.groups = np.zeros((groups,) + shape), np.ones((groups,) + shape), 1e-4, groups

    def update(self, x: np.ndarray) -> None:
        x = x.reshape((self.groups, -1) + x.shape[1:])  # (groups, rows of each, ...)
        n = x.shape[1]
        batch_mean, batch_var = x.mean(1), x.var(1) if n > 1 else 0.0  # numpy's var costs more than the env step
        delta, total = batch_mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def rows(self, stat: np.ndarray, n: int) -> np.ndarray:
        """A statistic for n rows in equal consecutive blocks of the groups (one group: as it is, it broadcasts)."""
        return stat if self.groups == 1 else np.repeat(stat, n // self.groups, axis=0)

    def normalize(self, x: np.ndarray, group: np.ndarray | None = None) -> np.ndarray:
        """(x - mean) / sqrt(var + 1e-8), clipped to [-10, 10], as float32; row i with the statistics of group[i] if given."""
        mean, var = (self.rows(self.mean, len(x)), self.rows(self.var, len(x))) if group is None else (self.mean[group], self.var[group])
        return clip10((x - mean) / np.sqrt(var + ETA)).astype(np.float32)


class Rollout:
    """Steps the vector env and fills the (num_steps, num_envs) batch.

    Normalisation follows CleanRL's wrappers (NormalizeObservation, NormalizeReward, both clipped to 10),
    with one set of statistics shared by all envs of a run so it can be saved with the model. Returns are logged raw.
    With a list of seeds (--num-seeds), the envs are those of each seed's run side by side, seed-major, and each
    seed keeps its own statistics.
    """

    def __init__(self, envs: gym.vector.VectorEnv, num_steps: int, gamma: float, norm_obs: bool, norm_reward: bool,
                 seed: int | list[int], bootstrap_truncation: bool = True):
        self.envs, self.num_steps, self.gamma, self.bootstrap_truncation = envs, num_steps, gamma, bootstrap_truncation
        space = envs.single_action_space  # Discrete(n, start=s) takes actions s..s+n-1; the policy indexes 0..n-1
        self.action_start = int(space.start) if isinstance(space, gym.spaces.Discrete) else 0
        seeds = [seed] if isinstance(seed, int) else seed
        n = envs.num_envs
        self.seed_of = np.repeat(np.arange(len(seeds)), n // len(seeds))  # env column -> index of its seed
        self.obs_rms = RunningMeanStd(envs.single_observation_space.shape, len(seeds)) if norm_obs else None
        self.return_rms = RunningMeanStd((), len(seeds)) if norm_reward else None
        self.discounted_return, self.episode_return, self.episode_length = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64)
        self.reset_seeds = [s + i for s in seeds for i in range(n // len(seeds))]  # a seed's env i gets seed + i, as in its single run
        self.next_obs = self.normalize_obs(envs.reset(seed=self.reset_seeds)[0], update=True)

    def normalize_obs(self, obs: np.ndarray, update: bool, columns: np.ndarray | None = None) -> np.ndarray:
        """The observations of all envs, or of the env `columns` given."""
        if self.obs_rms is None:
            return obs.astype(np.float32)
        if update:
            self.obs_rms.update(obs)
        return self.obs_rms.normalize(obs, None if columns is None else self.seed_of[columns])

    def scale_reward(self, reward: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        if self.return_rms is None:
            return reward
        self.discounted_return = self.discounted_return * self.gamma * (1 - terminated) + reward
        self.return_rms.update(self.discounted_return)
        return clip10(reward / np.sqrt(self.return_rms.rows(self.return_rms.var, len(reward)) + ETA))

    def state_dict(self) -> dict:
        """What a checkpoint keeps of the rollout: normalisation statistics and the discounted-return state."""
        stats = {name: rms and {"mean": torch.from_numpy(rms.mean), "var": torch.from_numpy(rms.var), "count": rms.count}
                 for name, rms in (("obs_rms", self.obs_rms), ("return_rms", self.return_rms))}
        return {**stats, "discounted_return": torch.from_numpy(self.discounted_return)}

    def restore(self, state: dict, step: int) -> None:
        """Continue from a checkpoint's statistics. The environments' own state is not saved: they restart from a
        reset (gymnasium's seeded seed + i + step; envpool's take no seed at reset and replay their first episodes'),
        and the episodes they were in are not counted."""
        for name in ("obs_rms", "return_rms"):
            if getattr(self, name) is not None:
                rms = getattr(self, name)
                rms.mean, rms.var, rms.count = state[name]["mean"].numpy().copy(), state[name]["var"].numpy().copy(), state[name]["count"]
        self.discounted_return = state["discounted_return"].numpy().copy()
        self.episode_return[:], self.episode_length[:] = 0, 0
        # the statistics already count the observations that followed the checkpointed step: these are not added
        self.next_obs = self.normalize_obs(self.envs.reset(seed=[s + step for s in self.reset_seeds])[0], update=False)

    def collect(self, agent):
        """Returns the batch as a dict of tensors and the finished episodes as (seed index, step index, return, length)."""
        T, n = self.num_steps, self.envs.num_envs
        # numpy buffers and lists of tensors: indexing torch tensors per step costs more than the math
        obs = np.zeros((T, n) + self.envs.single_observation_space.shape, dtype=np.float32)
        rewards, final_values = np.zeros((T, n), dtype=np.float32), np.zeros((T, n), dtype=np.float32)
        terminated, truncated = np.zeros((T, n), dtype=bool), np.zeros((T, n), dtype=bool)
        actions, logprobs, values, episodes = [], [], [], []
        with torch.no_grad():
            for t in range(T):
                obs[t] = self.next_obs
                action, logprob, value = agent.act(torch.from_numpy(self.next_obs))
                actions.append(action), logprobs.append(logprob), values.append(value)
                next_obs, reward, term, trunc, infos = self.envs.step(action.numpy() + self.action_start if self.action_start else action.numpy())
                rewards[t] = self.scale_reward(reward, term)
                if not self.bootstrap_truncation:  # --truncation terminal: a time limit ends the episode as a termination does
                    term = term | trunc
                terminated[t], truncated[t] = term, trunc
                self.episode_return += reward
                self.episode_length += 1
                done = term | trunc
                if done.any():
                    for i in np.flatnonzero(done):
                        episodes.append((self.seed_of[i], t, self.episode_return[i], self.episode_length[i]))
                    self.episode_return[done], self.episode_length[done] = 0, 0
                    cut = np.flatnonzero(trunc & ~term)
                    if len(cut):  # time limit: bootstrap from the true final observation, not the reset one
                        final_obs = self.normalize_obs(np.stack(infos["final_obs"][cut]), update=False, columns=cut)
                        final_values[t, cut] = agent.get_value(torch.from_numpy(final_obs), self.seed_of[cut]).numpy()
                self.next_obs = self.normalize_obs(next_obs, update=True)
            values.append(agent.get_value(torch.from_numpy(self.next_obs)))
        values = torch.stack(values)
        terminated, truncated = torch.from_numpy(terminated), torch.from_numpy(truncated)
        next_values = torch.where(truncated & ~terminated, torch.from_numpy(final_values), values[1:])
        batch = dict(obs=torch.from_numpy(obs), actions=torch.stack(actions), logprobs=torch.stack(logprobs),
                     rewards=torch.from_numpy(rewards), values=values[:-1], next_values=next_values,
                     terminated=terminated.float(), episode_ends=(terminated | truncated).float())
        return batch, episodes


def rng_state() -> dict:
    """The random states a run draws from (python, numpy, torch), in a form torch.load(weights_only=True) reads back."""
    version, mt, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"python": [version, list(mt), gauss], "numpy": [name, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached],
            "torch": torch.get_rng_state()}


def set_rng_state(state: dict) -> None:
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(mt), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])


def save_checkpoint(path: str, state: dict) -> None:
    torch.save(state, path + ".tmp")
    os.replace(path + ".tmp", path)  # the previous checkpoint is replaced only once this one is complete


RESUME_MAY_CHANGE = ("total_timesteps", "resume", "checkpoint_every", "run_dir", "num_threads")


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
        sys.exit(f"error: --resume: {path} is not a checkpoint of {script}{f' (it is of {made_by})' if made_by else ''}.")
    for key, value in vars(args).items():
        if key not in RESUME_MAY_CHANGE and state["args"].get(key) != value:
            sys.exit(f"error: --resume: the checkpoint was made with --{key.replace('_', '-')} {state['args'].get(key)}, not {value}; "
                     "only --total-timesteps may change.")
    if state["global_step"] > args.total_timesteps:
        sys.exit(f"error: --resume: --total-timesteps {args.total_timesteps} is below the checkpoint's {state['global_step']} steps.")
    return state


def traced(fn):
    """fn, a function of tensors, run as the graph of the operations it makes: recorded once per input shapes
    (torch.fx make_fx, through vmap and functional_call), then replayed by torch.jit. The same arithmetic, without the
    Python overhead that vmap and functional_call add to every call, which is most of the cost for networks this small."""
    graphs = {}

    def call(*xs: torch.Tensor):
        key = tuple((x.shape, x.dtype) for x in xs)
        if key not in graphs:
            rng = torch.get_rng_state()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # torch.jit.trace is deprecated for torch.compile, which needs a C++ compiler here
                graphs[key] = torch.jit.trace(make_fx(fn)(*xs), xs, check_trace=False)
            torch.set_rng_state(rng)  # recording ran fn: its random draws are not the run's
        with torch.jit.optimized_execution(False):  # replayed as recorded: the JIT's own rewrites after a few calls would
            return graphs[key](*xs)  # make a resumed run (which records anew) round differently from one never stopped

    return call


class Seeds:
    """The agents of --num-seeds runs trained side by side in one process, as PureJaxRL vmaps training over seeds.

    With one seed this is the Agent itself. With K, the K agents' parameters are stacked along a leading seed
    dimension (torch.func.stack_module_state) and each Agent method runs for all seeds at once (torch.func.vmap over
    functional_call), the per-seed code unchanged. Rows of every input are seed-major: with m rows per seed, seed k
    owns rows k m .. (k + 1) m - 1, and each row meets only its seed's parameters. Seeds share no parameter, so the
    gradient of the sum of their losses is each seed's own gradient, and an element-wise optimizer over the stacked
    parameters (Adam, RMSprop) is K independent optimizers."""

    def __init__(self, agents: list[nn.Module]):
        self.agent, self.num_seeds = agents[0], len(agents)
        if self.num_seeds == 1:  # the Agent's own parameters and methods
            self.params, self.act, self.evaluate = dict(self.agent.named_parameters()), self.agent.act, self.agent.evaluate
            return
        self.params = torch.func.stack_module_state(agents)[0]
        base, names = copy.deepcopy(self.agent).to("meta"), list(self.params)  # the computation only; the parameters are self.params

        def call(method, *tensors):  # the parameters, then the method's inputs
            return torch.func.functional_call(base, dict(zip(names, tensors)), (method,) + tensors[len(names):])

        self.vmapped = {m: torch.func.vmap(functools.partial(call, m), randomness="different") for m in ("act", "evaluate", "get_value")}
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

    def parameters(self) -> list[torch.Tensor]:
        return list(self.params.values())

    def clip_grad_norm_(self, max_norm: float) -> torch.Tensor:
        """nn.utils.clip_grad_norm_ for each seed's own gradient; returns the K norms before clipping."""
        grads = [p.grad for p in self.params.values()]
        if self.num_seeds == 1:
            return nn.utils.clip_grad_norm_(self.parameters(), max_norm, foreach=True).view(1)
        norms = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads]), dim=0)
        scale = torch.clamp(max_norm / (norms + 1e-6), max=1.0)
        torch._foreach_mul_(grads, [scale.view((-1,) + (1,) * (g.dim() - 1)) for g in grads])
        return norms

    def unstack(self) -> list[nn.Module]:
        """One Agent per seed holding that seed's parameters (with one seed, the Agent trained)."""
        if self.num_seeds == 1:
            return [self.agent]
        agents = [copy.deepcopy(self.agent) for _ in range(self.num_seeds)]
        for k, agent in enumerate(agents):
            agent.load_state_dict({name: p[k].detach().clone() for name, p in self.params.items()})
        return agents


# ALGO LOGIC: advantages and loss, pure functions over (num_steps, num_envs) tensors
def td_residuals(rewards, values, next_values, terminated, gamma):
    """Eq. 9: delta_t = r_t + gamma (1 - terminated_t) V'_t - V(s_t)."""
    return rewards + gamma * (1.0 - terminated.float()) * next_values - values


def gae(deltas, episode_ends, gamma, lam):
    """A_t = delta_t + gamma lam (1 - end_t) A_{t+1}, A_T = 0: one backward pass over T (in numpy: a
    per-step loop over torch tensors costs ten times more)."""
    d, decay = deltas.numpy(), (gamma * lam * (1.0 - episode_ends.float())).numpy()
    advantages, last = np.zeros_like(d), np.zeros_like(d[0])
    for t in reversed(range(d.shape[0])):
        advantages[t] = last = d[t] + decay[t] * last
    return torch.from_numpy(advantages)


def normalize_advantages(advantages, clip=None):
    """Eq. 15: (A - mean) / (std + 1e-8) over the given samples, then clipped to [-clip, clip] if clip is set."""
    advantages = (advantages - advantages.mean()) / (advantages.std() + ETA)
    return advantages if clip is None else advantages.clamp(-clip, clip)


def value_loss(values, old_values, returns, clip_coef=None):
    """Eq. 21: mean((V - R)^2). With clip_coef, CleanRL's clipped form: mean(max((V - R)^2, (V_c - R)^2)),
    V_c = V_old + clip(V - V_old, -clip_coef, clip_coef) (CleanRL also halves it; --vf-coef 0.25 here is its 0.5)."""
    unclipped = (values - returns) ** 2
    if clip_coef is None:
        return unclipped.mean()
    clipped = (old_values + torch.clamp(values - old_values, -clip_coef, clip_coef) - returns) ** 2
    return torch.max(unclipped, clipped).mean()


def clipped_surrogate_loss(ratio, advantages, eps):
    """Eq. 19: -mean(min(ratio A, clip(ratio, 1 - eps, 1 + eps) A)); eps a float or a per-sample tensor."""
    return -torch.min(ratio * advantages, torch.clamp(ratio, 1 - eps, 1 + eps) * advantages).mean()


def main(args: Args) -> list[Agent]:
    """Trains --num-seeds runs; returns their agents, one per seed."""
    check_args(args)
    env_id = resolve_env_id(args.env_id)
    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = args.total_timesteps // batch_size
    seeds = [args.seed + k for k in range(args.num_seeds)]
    K = len(seeds)
    run_names = [(args.run_name or f"{env_id}__{args.exp_name}__{{seed}}__{int(time.time())}").replace("{seed}", str(s)) for s in seeds]

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.num_threads)

    envs = make_envs(env_id, args.num_envs, f"videos/{run_names[0]}" if args.capture_video else None, args.env_backend, seeds)
    rollout = Rollout(envs, args.num_steps, args.gamma, args.norm_obs, args.norm_reward, seeds, args.truncation == "bootstrap")
    initial = []
    for s in seeds:  # each seed starts from the parameters of its single run
        torch.manual_seed(s)
        initial.append(Agent(int(np.prod(envs.single_observation_space.shape)), int(envs.single_action_space.n)))
    agents = Seeds(initial)
    optimizer = torch.optim.Adam(agents.parameters(), lr=args.learning_rate, eps=1e-5, foreach=True)
    checkpoint, first_iteration, global_step = os.path.join(args.run_dir, run_names[0], "checkpoint.pt"), 1, 0  # one for all the seeds
    if args.resume:
        state = load_checkpoint(checkpoint, args, os.path.basename(__file__))
        with torch.no_grad():
            for name, p in agents.params.items():
                p.copy_(state["params"][name])
        optimizer.load_state_dict(state["optimizer"])
        rollout.restore(state["rollout"], state["global_step"])
        set_rng_state(state["rng"])
        first_iteration, global_step = state["iteration"] + 1, state["global_step"]
        if first_iteration > num_iterations:
            print(f"{', '.join(run_names)}: finished at step {global_step}; nothing to resume.")
            envs.close()
            return agents.unstack()
        print(f"resuming {', '.join(run_names)} at step {global_step} (iteration {first_iteration} of {num_iterations}); environments restart from a reset.")
        folders = [os.path.join(args.run_dir, n) for n in run_names if os.path.isdir(os.path.join(args.run_dir, n))]
        made = [int(f.split(".")[3]) for d in folders for f in os.listdir(d) if f.startswith("events.out.tfevents.")]
        time.sleep(max(0.0, max(made, default=0) + 1 - time.time()))  # TensorBoard reads event files in the order of their names,
        # which begin with the second they were made: this run's (with the purge) must come after the killed run's
    writers = [SummaryWriter(os.path.join(args.run_dir, name), purge_step=global_step + 1 if args.resume else None) for name in run_names]
    for s, writer in zip(seeds, writers):
        if not args.resume:  # events after the checkpoint are purged (purge_step); those before it stay
            writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in {**vars(args), "seed": s}.items()))

    def per_seed_batch(x: torch.Tensor) -> torch.Tensor:  # (T, K num_envs, ...) -> (K T num_envs, ...): seed by seed, each in its single run's order
        return x.unflatten(1, (K, args.num_envs)).transpose(0, 1).flatten(0, 2)

    def minibatch_loss(newlogprob, entropy, newvalue, logprobs, advantages, returns, values):
        """One seed's loss on one minibatch and what is logged of it."""
        logratio = newlogprob - logprobs
        ratio = logratio.exp()
        if args.norm_adv and args.norm_adv_scope == "minibatch":  # CleanRL's scope
            advantages = normalize_advantages(advantages, args.adv_clip)
        pg_loss = clipped_surrogate_loss(ratio, advantages, args.clip_coef)
        v_loss = value_loss(newvalue, values, returns, args.clip_coef if args.clip_vloss else None)  # Eq. 21
        entropy_loss = entropy.mean()
        with torch.no_grad():
            approx_kl = ((ratio - 1) - logratio).mean()
            clipfrac = ((ratio - 1.0).abs() > args.clip_coef).float().mean()
            logged = torch.stack([pg_loss, v_loss, entropy_loss, approx_kl, clipfrac]).detach()  # detached also when traced
        return pg_loss + args.vf_coef * v_loss - args.ent_coef * entropy_loss, logged

    normalize_batch, loss_per_seed = agents.per_seed(lambda a: normalize_advantages(a, args.adv_clip)), agents.per_seed(minibatch_loss)
    def write_checkpoint(iteration: int, global_step: int) -> None:
        for writer in writers:
            writer.flush()  # every event up to this step is on disk before the checkpoint says the run got here
        save_checkpoint(checkpoint, {"script": os.path.basename(__file__), "args": vars(args), "run_names": run_names,
                                     "iteration": iteration, "global_step": global_step, "params": {k: p.detach() for k, p in agents.params.items()},
                                     "optimizer": optimizer.state_dict(), "rollout": rollout.state_dict(), "rng": rng_state()})

    first_step, start_time, recent_returns, shown = global_step, time.time(), [[] for _ in seeds], 0
    for iteration in range(first_iteration, num_iterations + 1):
        lr = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate if args.anneal_lr else args.learning_rate
        optimizer.param_groups[0]["lr"] = lr

        batch, episodes = rollout.collect(agents)
        for k, t, episode_return, episode_length in episodes:
            writers[k].add_scalar("charts/episodic_return", episode_return, global_step + (t + 1) * args.num_envs)
            writers[k].add_scalar("charts/episodic_length", episode_length, global_step + (t + 1) * args.num_envs)
            recent_returns[k] = (recent_returns[k] + [episode_return])[-20:]
        global_step += batch_size  # steps of each seed

        # the seeds' envs are extra columns here: the advantage math never mixes columns
        deltas = td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], args.gamma)
        advantages = gae(deltas, batch["episode_ends"], args.gamma, args.gae_lambda)
        returns = advantages + batch["values"]

        b_obs, b_actions, b_logprobs, b_advantages, b_returns, b_values = map(
            per_seed_batch, (batch["obs"], batch["actions"], batch["logprobs"], advantages, returns, batch["values"]))
        if args.norm_adv and args.norm_adv_scope == "batch":  # Eq. 15, over the whole batch
            b_advantages = normalize_batch(b_advantages).flatten()  # back to seed-major

        # ALGO LOGIC: optimise the policy and value network
        sums, grad_norms, num_updates, offsets = torch.zeros(K, 5), torch.zeros(K), 0, torch.arange(K)[:, None] * batch_size
        for _ in range(args.update_epochs):
            perm = torch.stack([torch.randperm(batch_size) for _ in seeds]) + offsets  # each seed its own minibatches
            for start in range(0, batch_size, minibatch_size):
                mb = perm[:, start : start + minibatch_size].flatten()
                newlogprob, entropy, newvalue = agents.evaluate(b_obs[mb], b_actions[mb])
                loss, logged = loss_per_seed(newlogprob, entropy, newvalue, b_logprobs[mb], b_advantages[mb], b_returns[mb], b_values[mb])
                if not torch.isfinite(loss).all():
                    sys.exit(f"error: the loss became non-finite at iteration {iteration}; stopping rather than training on NaN.")
                optimizer.zero_grad()
                loss.sum().backward()  # each seed's parameters get its own loss's gradient
                grad_norm = agents.clip_grad_norm_(args.max_grad_norm)  # per seed, before clipping
                optimizer.step()
                sums += logged.view(K, 5)
                grad_norms += grad_norm
                num_updates += 1
            if args.target_kl is not None and logged.view(K, 5)[0, 3] > args.target_kl:  # approx_kl (one seed: see check_args)
                break
        if not all(torch.isfinite(p).all() for p in agents.parameters()):
            sys.exit(f"error: a parameter became non-finite at iteration {iteration}; stopping.")

        sps = int((global_step - first_step) / (time.time() - start_time))  # each seed's steps per second, since this process started
        for k, writer in enumerate(writers):
            pg_loss, v_loss, entropy_loss, approx_kl, clipfrac = (sums[k] / num_updates).tolist()
            grad_norm = (grad_norms[k] / num_updates).item()
            returns_k, values_k = b_returns.view(K, -1)[k], b_values.view(K, -1)[k]
            var_y = returns_k.var().item()
            explained_var = np.nan if var_y == 0 else 1 - (returns_k - values_k).var().item() / var_y
            for name, value in [("charts/learning_rate", lr), ("losses/value_loss", v_loss), ("losses/policy_loss", pg_loss),
                                ("losses/entropy", entropy_loss), ("losses/approx_kl", approx_kl), ("losses/clipfrac", clipfrac),
                                ("losses/explained_variance", explained_var), ("losses/grad_norm", grad_norm), ("charts/SPS", sps)]:
                writer.add_scalar(name, value, global_step)
        if iteration * 20 // num_iterations > shown or iteration == num_iterations:
            shown = iteration * 20 // num_iterations
            mean_return = " ".join(f"{np.mean(r):.1f}" if r else "n/a" for r in recent_returns)
            print(f"{global_step}/{num_iterations * batch_size} steps | SPS {sps}{f' per seed x {K} seeds' if K > 1 else ''} | mean return (last 20 episodes) {mean_return}")

        if args.checkpoint_every and iteration < num_iterations and global_step // args.checkpoint_every > (global_step - batch_size) // args.checkpoint_every:
            write_checkpoint(iteration, global_step)

    trained = agents.unstack()
    if args.save_model:
        for k, (s, name, agent) in enumerate(zip(seeds, run_names, trained)):
            path = os.path.join(args.run_dir, name, f"{args.exp_name}.pt")
            obs_rms = rollout.obs_rms and {"mean": torch.tensor(rollout.obs_rms.mean[k]), "var": torch.tensor(rollout.obs_rms.var[k]),
                                           "count": float(rollout.obs_rms.count)}
            torch.save({"model": agent.state_dict(), "args": {**vars(args), "seed": s}, "env_id": env_id, "obs_rms": obs_rms,
                        "script": os.path.basename(__file__)}, path + ".tmp")
            os.replace(path + ".tmp", path)  # a killed save leaves no half-written model
            print(f"model saved to {path}")
    if args.checkpoint_every:  # the last one, after the model: a checkpoint of a finished run means all of it is written
        write_checkpoint(num_iterations, global_step)
    envs.close()
    for writer in writers:
        writer.close()
    return trained


if __name__ == "__main__":
    main(tyro.cli(Args))
