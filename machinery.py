"""The machinery the five training scripts share: what keeps a run going, none of it the algorithm.

Each script (capo_discrete.py, capo_continuous.py, ppo_discrete.py, ppo_continuous.py, a2c.py) holds its algorithm
top to bottom: Args, the agent, the advantage math, the rollout loop and the update. What they all need besides is
here, in the order a run meets it: the argument checks they share; the environments (gymnasium's, seeded per run);
normalisation statistics and the rollout's state; the logging, checkpoints (--checkpoint-every) and failures of a
process's runs. What only the harness needs (many seeds in one process, --resume, envpool's adapter) is in harness.py,
which the scripts import through this file. To take one algorithm elsewhere, copy its script, this file and
harness.py.
"""

import importlib
import json
import math
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter

from harness import EnvpoolVecEnv, Seeds, resume, rng_state, save_checkpoint, seeded  # noqa: F401 (the scripts import them from here)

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
            envs = EnvpoolVecEnv(env_id, num_envs, [env_seeds(s, num_envs)[0] for s in seeds])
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
        *,
        seeds: list[int],
        num_steps: int,
        gamma: float,
        norm_obs: bool,
        norm_reward: bool,
        bootstrap_truncation: bool = True,
        norm_stats: str = "run",
    ):
        self.envs, self.num_steps, self.gamma, self.bootstrap_truncation = envs, num_steps, gamma, bootstrap_truncation
        space = envs.single_action_space  # Discrete(n, start=s) takes actions s..s+n-1; the policy indexes 0..n-1
        self.action_start = int(space.start) if isinstance(space, gym.spaces.Discrete) else 0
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


# --- logging, checkpoints (--checkpoint-every, --resume) and failures ----------------------------------------------
class Stats:
    """Each seed's logged quantities (`names`, the script's LOGGED, and the gradient norm), summed over an iteration's
    updates: one row per seed."""

    def __init__(self, names: tuple[str, ...]):
        self.names, self.sums, self.grad_norms, self.num_updates, self.latest = names, 0.0, 0.0, 0, None

    def add(self, logged: torch.Tensor, grad_norm: torch.Tensor) -> None:
        self.latest = logged.view(-1, len(self.names))
        self.sums = self.sums + self.latest
        self.grad_norms = self.grad_norms + grad_norm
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
        self.wandb_pending = [[] for _ in self.seeds]  # W&B points not yet sent (see log)
        self.failed, self.frozen, self.last_good, self.finished_before = {}, {}, None, False

    def start(self, agents, optimizer, rollout, num_iterations: int, generators=()) -> tuple[int, int]:
        """Open the writers; with --resume, first restore everything from the checkpoint (harness.resume). Returns (first
        iteration, step)."""
        self.agents, self.optimizer, self.rollout, self.generators, self.num_iterations = (
            agents,
            optimizer,
            rollout,
            generators,
            num_iterations,
        )
        first_iteration, global_step = resume(self) if self.args.resume else (1, 0)
        if self.finished_before:
            return first_iteration, global_step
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
        if self.wandb:  # held until the next checkpoint: a killed attempt sends nothing that its resume will redo
            self.wandb_pending[k].append({**{f"{group}/{name}": v for name, v in scalars.items()}, "global_step": step})
            if not self.args.checkpoint_every:
                self.send_wandb()

    def send_wandb(self) -> None:
        for run, pending in zip(self.wandb, self.wandb_pending):
            for point in pending:
                run.log(point)
            pending.clear()

    def log_iteration(self, step: int, lr: float, stats: Stats, returns: torch.Tensor, values: torch.Tensor) -> None:
        """Each seed's charts and losses of the iteration that ends at `step` (returns, values: seed-major rows)."""
        sps, K = self.sps(step), len(self.seeds)
        for k, (r, v) in enumerate(zip(returns.view(K, -1), values.view(K, -1))):
            self.log(k, step, "charts", learning_rate=lr, SPS=sps)
            self.log(k, step, "losses", **stats.means(k), explained_variance=explained_variance(r, v))

    def log_mechanism(self, step: int, omega: torch.Tensor, eps: torch.Tensor) -> None:
        """CAPO's omega and eps_t of each seed's batch (its env columns): mean, std, and omega's histogram."""
        for k, (o, e) in enumerate(zip(omega.chunk(len(self.seeds), 1), eps.chunk(len(self.seeds), 1))):
            self.log(k, step, "capo", omega_mean=o.mean().item(), omega_std=o.std().item(), eps_mean=e.mean().item())
            if k not in self.failed:  # 20 bins; the default 1500 cost 1 ms
                self.writers[k].add_histogram("capo/omega", o, step, bins=np.linspace(0, 1, 21))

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
        self.send_wandb()  # what the checkpoint covers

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
        self.send_wandb()
        for run in self.wandb:
            run.finish()
