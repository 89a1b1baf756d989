"""PPO with a Categorical policy, CleanRL-style, on the gymnasium 1.x vector API.

The baseline for capo_discrete.py: `diff ppo_discrete.py capo_discrete.py` shows CAPO and nothing else.
    python ppo_discrete.py --env-id CartPole-v1
Read top to bottom: Args, the Agent, the algorithm, the rollout loop (collect), main, then its own
argument checks. What it shares with the other four scripts is in machinery.py (and, for many seeds per process and
checkpoints, the harness.py it imports): copy the three to take it elsewhere.
"""

import functools
import os
import random
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import tyro

from machinery import (
    Experiment,
    Rollout,
    Seeds,
    Stats,
    check,
    common_rules,
    make_envs,
    resolve_env_id,
    seeded,
)

ETA = 1e-8
ACTIONS = (gym.spaces.Discrete,)  # the action spaces this script takes (scripts/evaluate.py reads them too)


@dataclass
class Args:
    env_id: str = "CartPole-v1"
    """the gymnasium environment id (the paper's -v2 ids run their -v3 successors)"""
    total_timesteps: int = 500000
    """total environment steps of the experiment"""
    seed: int = 1
    """seed of python, numpy, torch and the environments"""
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
    norm_stats: Literal["run", "env"] = "run"
    """normalisation statistics shared by a run's envs; or, as gymnasium's wrappers inside each env (CleanRL), one set per env, which also sees each episode's final observation"""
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

    # running it: seeds per process, logging, checkpoints, video (the flags machinery.py reads)
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment, part of the run name"""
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
    track: bool = False
    """log to Weights & Biases as well (pip install -e ".[track]"): one W&B run per seed, named as its TensorBoard run"""
    wandb_project_name: str = "capo"
    """the W&B project of --track"""
    wandb_entity: str | None = None
    """the W&B entity (team) of --track"""


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_dim: int, n_actions: int):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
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


LOGGED = ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac")  # what the minibatch loss logs, in its order


def minibatch_loss(args, newlogprob, entropy, newvalue, logprobs, advantages, returns, values):
    """One seed's loss on one minibatch (Eq. 22), and what is logged of it (LOGGED). With --num-seeds > 1 it is traced
    once: args' values are constants of the trace, so a coefficient changed during training must come in as an input."""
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
        logged = dict(
            policy_loss=pg_loss, value_loss=v_loss, entropy=entropy_loss, approx_kl=approx_kl, clipfrac=clipfrac
        )
    return pg_loss + args.vf_coef * v_loss - args.ent_coef * entropy_loss, torch.stack(
        [logged[n] for n in LOGGED]
    ).detach()


def collect(rollout: Rollout, agent):
    """The rollout loop: num_steps steps of every env under `agent` (a Seeds), normalising as it goes (machinery's
    Rollout keeps the statistics and the env state between calls). Returns the batch as a dict of (num_steps, num_envs)
    tensors, `episode_ends` and `next_values` among them (Eq. 9-13 read both), and the finished episodes as (seed index,
    step index, return, length)."""
    T, n = rollout.num_steps, rollout.envs.num_envs
    # numpy buffers and lists of tensors: indexing torch tensors per step costs more than the math
    obs = np.zeros((T, n) + rollout.envs.single_observation_space.shape, dtype=np.float32)
    rewards, final_values = np.zeros((T, n), dtype=np.float32), np.zeros((T, n), dtype=np.float32)
    terminated, truncated = np.zeros((T, n), dtype=bool), np.zeros((T, n), dtype=bool)
    actions, logprobs, values, episodes = [], [], [], []
    with torch.no_grad():
        for t in range(T):
            obs[t] = rollout.next_obs
            action, logprob, value = agent.act(torch.from_numpy(rollout.next_obs))
            actions.append(action), logprobs.append(logprob), values.append(value)
            next_obs, reward, term, trunc, infos = rollout.envs.step(
                action.numpy() + rollout.action_start if rollout.action_start else action.numpy()
            )
            rewards[t] = rollout.scale_reward(reward, term)
            # --truncation terminal: a time limit ends the episode as a termination does
            if not rollout.bootstrap_truncation:
                term = term | trunc
            terminated[t], truncated[t] = term, trunc
            rollout.episode_return += reward
            rollout.episode_length += 1
            done = term | trunc
            if done.any():
                ends = np.flatnonzero(done)
                for i in ends:
                    episodes.append((rollout.seed_of[i], t, rollout.episode_return[i], rollout.episode_length[i]))
                rollout.episode_return[done], rollout.episode_length[done] = 0, 0
                if rollout.per_env and rollout.obs_rms is not None:  # as a NormalizeObservation inside the env sees it
                    rollout.obs_rms.update(np.stack(infos["final_obs"][ends]), ends)
                cut = np.flatnonzero(trunc & ~term)
                if len(cut):  # time limit: bootstrap from the true final observation, not the reset one
                    final_obs = rollout.normalize_obs(np.stack(infos["final_obs"][cut]), update=False, columns=cut)
                    final_values[t, cut] = agent.get_value(torch.from_numpy(final_obs), rollout.seed_of[cut]).numpy()
            rollout.next_obs = rollout.normalize_obs(next_obs, update=True)
        values.append(agent.get_value(torch.from_numpy(rollout.next_obs)))
    values = torch.stack(values)
    terminated, truncated = torch.from_numpy(terminated), torch.from_numpy(truncated)
    next_values = torch.where(truncated & ~terminated, torch.from_numpy(final_values), values[1:])
    batch = dict(
        obs=torch.from_numpy(obs),
        actions=torch.stack(actions),
        logprobs=torch.stack(logprobs),
        rewards=torch.from_numpy(rewards),
        values=values[:-1],
        next_values=next_values,
        terminated=terminated.float(),
        episode_ends=(terminated | truncated).float(),
    )
    return batch, episodes


def main(args: Args) -> list[Agent]:
    """Trains --num-seeds runs; returns their agents, one per seed."""
    check_args(args)
    env_id = resolve_env_id(args.env_id)
    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = args.total_timesteps // batch_size
    exp = Experiment(args, env_id, os.path.basename(__file__))  # run names, writers, checkpoints, failed seeds

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.num_threads)

    envs = make_envs(env_id, args.num_envs, exp.video_dir, args.env_backend, exp.seeds, ACTIONS)
    rollout = Rollout(
        envs,
        seeds=exp.seeds,
        num_steps=args.num_steps,
        gamma=args.gamma,
        norm_obs=args.norm_obs,
        norm_reward=args.norm_reward,
        bootstrap_truncation=args.truncation == "bootstrap",
        norm_stats=args.norm_stats,
    )
    obs_dim, n_actions = int(np.prod(envs.single_observation_space.shape)), int(envs.single_action_space.n)
    # each seed starts as its single run
    agents = Seeds([seeded(s, lambda: Agent(obs_dim, n_actions)) for s in exp.seeds])
    optimizer = torch.optim.Adam(agents.parameters(), lr=args.learning_rate, eps=1e-5, foreach=True)
    first_iteration, global_step = exp.start(agents, optimizer, rollout, num_iterations)

    normalize_batch = agents.per_seed(lambda a: normalize_advantages(a, args.adv_clip))
    loss_per_seed = agents.per_seed(functools.partial(minibatch_loss, args))
    for iteration in range(first_iteration, num_iterations + 1):
        # 1 - (iteration - 1) / num_iterations, unless resumed with a new budget
        frac = exp.lr_fraction(iteration, num_iterations)
        optimizer.param_groups[0]["lr"] = lr = frac * args.learning_rate if args.anneal_lr else args.learning_rate

        batch, episodes = collect(rollout, agents)
        exp.log_episodes(episodes, global_step)
        global_step += batch_size  # steps of each seed

        # the seeds' envs are extra columns here: the advantage math never mixes columns
        deltas = td_residuals(batch["rewards"], batch["values"], batch["next_values"], batch["terminated"], args.gamma)
        advantages = gae(deltas, batch["episode_ends"], args.gamma, args.gae_lambda)
        returns = advantages + batch["values"]

        # flatten the batch: (num_steps, num_envs) -> rows, seed by seed
        b_obs, b_actions, b_logprobs, b_advantages, b_returns, b_values = map(
            agents.seed_major,
            (batch["obs"], batch["actions"], batch["logprobs"], advantages, returns, batch["values"]),
        )
        if args.norm_adv and args.norm_adv_scope == "batch":  # Eq. 15, over the whole batch
            b_advantages = normalize_batch(b_advantages).flatten()

        # ALGO LOGIC: optimise the policy and value network
        stats = Stats(LOGGED)
        for epoch in range(args.update_epochs):
            for mb in agents.minibatch_indices(batch_size, minibatch_size):  # each seed its own permutation
                newlogprob, entropy, newvalue = agents.evaluate(b_obs[mb], b_actions[mb])
                loss, logged = loss_per_seed(
                    newlogprob,
                    entropy,
                    newvalue,
                    b_logprobs[mb],
                    b_advantages[mb],
                    b_returns[mb],
                    b_values[mb],
                )
                exp.check_finite(loss, agents, iteration, global_step)  # a seed whose loss is not finite stops here
                optimizer.zero_grad()
                loss.sum().backward()  # each seed's parameters get its own loss's gradient
                grad_norm = agents.clip_grad_norm_(args.max_grad_norm)  # per seed, before clipping
                optimizer.step()
                stats.add(logged, grad_norm)
            if args.target_kl is not None and stats.last("approx_kl") > args.target_kl:  # one seed: see check_args
                break
        exp.after_update(agents, iteration, global_step)  # seeds with non-finite parameters stop, frozen

        exp.log_iteration(global_step, lr, stats, b_returns, b_values)
        exp.progress(iteration, num_iterations, global_step)
        exp.maybe_checkpoint(iteration, global_step)

    envs.close()
    return exp.finish(agents, global_step)


def check_args(args: Args) -> None:
    """Stop with one sentence naming the flag when settings are inconsistent: the checks every script makes
    (machinery.common_rules), then this script's own."""
    batch_size = args.num_envs * args.num_steps
    check(
        common_rules(args)
        + [
            (args.num_minibatches >= 1, f"--num-minibatches must be at least 1 (got {args.num_minibatches})."),
            (args.update_epochs >= 1, f"--update-epochs must be at least 1 (got {args.update_epochs})."),
            (
                batch_size % max(args.num_minibatches, 1) == 0,
                f"--num-minibatches {args.num_minibatches} does not divide the batch of {batch_size} (num_envs x num_steps).",
            ),
            (args.target_kl is None or args.target_kl > 0, f"--target-kl must be positive (got {args.target_kl})."),
            (
                args.num_seeds == 1 or args.target_kl is None,
                "--target-kl ends each run's epochs at its own point; it needs --num-seeds 1.",
            ),
            (args.adv_clip is None or args.adv_clip > 0, f"--adv-clip must be positive (got {args.adv_clip})."),
            (args.adv_clip is None or args.norm_adv, "--adv-clip clips normalised advantages; it needs --norm-adv."),
            (
                args.norm_adv_scope == "batch" or batch_size // max(args.num_minibatches, 1) > 1,
                "--norm-adv-scope minibatch needs minibatches of at least 2 samples.",
            ),
            (args.norm_stats in ("run", "env"), f"--norm-stats must be run or env (got {args.norm_stats})."),
            (0 <= args.gae_lambda <= 1, f"--gae-lambda must lie in [0, 1] (got {args.gae_lambda})."),
            (0 < args.clip_coef < 1, f"--clip-coef must lie in (0, 1) (got {args.clip_coef})."),
        ]
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
