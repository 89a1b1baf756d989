"""What only the harness of the five training scripts needs, beside machinery.py and imported through it (the scripts
import machinery alone): many seeds in one process (Seeds: one vmapped Agent, its calls recorded by traced), a
checkpoint's random states, its writing and --resume's checks of it, and envpool's adapter. A reader of the
algorithm can skip this file; to take one algorithm elsewhere, copy its script, machinery.py and this file.
"""

import copy
import functools
import os
import random
import sys
import time
import warnings

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn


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

    def columns(self, fn, x: torch.Tensor, *per_seed) -> torch.Tensor:
        """fn(seed k's env columns of a rollout tensor x, per_seed[0][k], ...) for each seed, side by side again."""
        return torch.cat([fn(c, *a) for c, *a in zip(x.chunk(self.num_seeds, 1), *per_seed)], 1)

    def seed_major(self, x: torch.Tensor) -> torch.Tensor:
        """A rollout tensor (num_steps, K num_envs, ...) as rows (K num_steps num_envs, ...): seed by seed, each in its
        single run's order (CleanRL's reshape((-1,) + shape) with one seed)."""
        return (
            x.flatten(0, 1)
            if self.num_seeds == 1
            else x.unflatten(1, (self.num_seeds, -1)).transpose(0, 1).flatten(0, 2)
        )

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


# --- checkpoints (--checkpoint-every, --resume) ----------------------------------------------------------------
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


def resume(exp) -> tuple[int, int]:
    """--resume: the Experiment's agents, optimizer, rollout statistics, random states, generators, failures and W&B
    ids as its checkpoint left them. Returns (first iteration, step); a finished run sets exp.finished_before."""
    state = load_checkpoint(exp.checkpoint, exp.args, exp.script)
    with torch.no_grad():
        for name, p in exp.agents.params.items():
            p.copy_(state["params"][name])
    exp.optimizer.load_state_dict(state["optimizer"])
    exp.rollout.restore(state["rollout"], state["global_step"])
    set_rng_state(state["rng"])
    for g, s in zip(exp.generators, state["generators"]):
        g.set_state(s)
    first_iteration, global_step, exp.lr_anchor = (
        state["iteration"] + 1,
        state["global_step"],
        state["lr_anchor"],
    )
    exp.failed, exp.wandb_ids = {int(k): v for k, v in state["failed"].items()}, state["wandb_ids"]
    exp.frozen = {k: {name: p[k].clone() for name, p in exp.agents.params.items()} for k in exp.failed}
    # a failure after the checkpoint, in the attempt that was killed, is undone
    for k, folder in enumerate(exp.folders):
        if k not in exp.failed and os.path.exists(os.path.join(folder, "failed.json")):
            os.remove(os.path.join(folder, "failed.json"))
    if state["num_iterations"] != exp.num_iterations:  # a new budget: anneal from the last rate used, never up
        exp.lr_anchor = (state["iteration"], exp.lr_fraction(state["iteration"], state["num_iterations"]))
    if state["iteration"] >= state["num_iterations"] and first_iteration > exp.num_iterations:
        print(f"{', '.join(exp.run_names)}: finished at step {global_step}; nothing to resume.")
        exp.finished_before = True
        return first_iteration, global_step
    print(
        f"resuming {', '.join(exp.run_names)} at step {global_step} (iteration {first_iteration} of {exp.num_iterations}); environments restart from a reset."
    )
    made = [
        int(f.split(".")[3])
        for d in exp.folders
        if os.path.isdir(d)
        for f in os.listdir(d)
        if f.startswith("events.out.tfevents.")
    ]
    # TensorBoard reads event files in the order of their names,
    time.sleep(max(0.0, max(made, default=0) + 1 - time.time()))
    # which begin with the second they were made: this run's (with the purge) must come after the killed run's
    return first_iteration, global_step


# --- envpool's vector env, with gymnasium's autoreset ------------------------------------------------------------
class EnvpoolVecEnv:
    """envpool's vector env with gymnasium's SAME_STEP autoreset semantics: a finished env is reset within the
    step that ended it and its final observation is in infos["final_obs"], so the rollout treats both alike.
    One envpool per seed, side by side as one vector env. envpool seeds its env i with base + i: the base of a
    seed's pool is the seed of its first environment, and a reset with seeds makes the pools anew (envpool's own
    reset takes none), except the first reset with the seeds the pools were made with."""

    def __init__(self, env_id: str, num_envs: int, bases: list[int]):
        try:
            import envpool
        except ImportError:
            sys.exit('error: --env-backend envpool needs the envpool package: pip install -e ".[envpool]".')
        if env_id not in envpool.list_all_envs():
            sys.exit(f"error: --env-id {env_id} is not provided by envpool; use --env-backend gymnasium.")
        self.make = lambda base: envpool.make(env_id, env_type="gymnasium", num_envs=num_envs, seed=base)
        self.bases = bases  # the seed of each pool's first env
        self.pools, self.fresh = [self.make(base) for base in self.bases], True
        self.num_envs, self.single_observation_space, self.single_action_space = (
            num_envs * len(bases),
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
