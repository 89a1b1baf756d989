"""Throughput benchmark: training SPS of each script beside the raw speed of its environments.

    python scripts/throughput.py                                   # every script on every paper env it runs on
    python scripts/throughput.py --envs CartPole-v1 BipedalWalker-v3 --json throughput.json
    python scripts/throughput.py --envs CartPole-v1 --num-seeds 1 6            # aggregate SPS of 1 and of 6 seeds per process

For each (script, environment), at the presets' settings, one process trains for `--iterations` iterations and
times where the wall clock goes: environment stepping, policy inference (act and bootstrap values), the rest of
the rollout loop, advantage computation, and the update (with logging). Beside it, the same vectorised env (same
wrappers and num_envs) steps under random actions. Scripts are measured alternately `--repeats` times in one
process and the median is reported, so ratios such as CAPO/PPO compare like with like on a noisy machine.
With `--num-seeds 1 6`, each script also runs 6 seeds in one process (`--num-seeds 6`); its train SPS is then the
aggregate over the seeds, and `xK1` is its ratio to the same script with one seed.
This is a benchmark that prints figures, not a test.
"""

import contextlib
import dataclasses
import functools
import json
import statistics
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sweep.plan import preset_flags, script_for  # noqa: E402
from sweep.settings import PAPER_ENVS, ROOT  # noqa: E402
from training.loader import load_script  # noqa: E402

PHASES = ("env", "inference", "rollout_other", "advantages", "update")


@dataclass
class Args:
    envs: tuple[str, ...] = PAPER_ENVS
    """environments (keys of the presets file)"""
    algos: tuple[str, ...] = ("capo", "ppo", "a2c")
    """algorithms; each runs the script for the env's action space"""
    backends: tuple[str, ...] = ("gymnasium",)
    """environment backends to measure: gymnasium, envpool"""
    iterations: int = 0
    """training iterations per measurement; 0: enough for about `min_steps` steps"""
    min_steps: int = 16384
    """with --iterations 0, the smallest number of training steps per measurement"""
    num_seeds: tuple[int, ...] = (1,)
    """seeds per process (--num-seeds of the scripts) to measure; train SPS counts the steps of all seeds"""
    raw_steps: int = 8192
    """steps of the random-action env measurement"""
    repeats: int = 3
    """alternating repetitions; the median is reported"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the per-environment settings"""
    json: Path | None = None
    """also write the table as JSON here"""


class Timer:
    """Accumulates the wall time of the functions it wraps, by phase."""

    def __init__(self):
        self.seconds = dict.fromkeys(PHASES, 0.0)
        self.active = set()  # phases being timed now

    def wrap(self, phase, fn):
        @functools.wraps(fn)
        def timed(*a, **k):
            # nested in a timed call (act or evaluate calling get_value): counted there
            if self.active - {"rollout_other"}:
                return fn(*a, **k)
            self.active.add(phase)
            start = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.seconds[phase] += time.perf_counter() - start
                self.active.discard(phase)

        return timed


@contextlib.contextmanager
def instrumented(module, timer: Timer):
    """Patch the script's env factory, agent calls, rollout and advantage functions with timers."""
    saved = {}

    def patch(owner, name, phase):
        if hasattr(owner, name):
            saved[owner, name] = getattr(owner, name)
            setattr(owner, name, timer.wrap(phase, saved[owner, name]))

    make_envs = module.make_envs

    def timed_make_envs(*a, **k):
        envs = make_envs(*a, **k)
        envs.step = timer.wrap("env", envs.step)
        return envs

    saved[module, "make_envs"] = make_envs
    module.make_envs = timed_make_envs
    for cls in (
        getattr(module, n) for n in ("Seeds", "Agent", "DiscreteAgent", "ContinuousAgent") if hasattr(module, n)
    ):
        patch(cls, "act", "inference")
        patch(cls, "get_value", "inference")
        patch(cls, "evaluate", "update")  # the update's forward passes, critic included, are the update's
    patch(module, "collect", "rollout_other")  # the script's rollout loop
    for fn in ("td_residuals", "gae", "temporal_coherence", "ablate_omega", "fuse_advantages"):
        patch(module, fn, "advantages")
    try:
        yield
    finally:
        for (owner, name), fn in saved.items():
            setattr(owner, name, fn)


def train_once(
    module, flags: list[str], env_id: str, iterations: int, min_steps: int, num_seeds: int = 1
) -> tuple[float, dict]:
    args = tyro.cli(module.Args, args=["--env-id", env_id, *flags])
    batch = args.num_envs * args.num_steps
    n = iterations or max(2, -(-min_steps // batch))
    timer = Timer()
    with tempfile.TemporaryDirectory() as tmp, instrumented(module, timer), contextlib.redirect_stdout(None):
        args = dataclasses.replace(args, total_timesteps=n * batch, run_dir=tmp, num_threads=1, num_seeds=num_seeds)
        start = time.perf_counter()
        module.main(args)
        wall = time.perf_counter() - start
    s = timer.seconds
    # collect's own time includes env and inference (timed inside it); get_value at bootstrap counts as inference
    s["rollout_other"] -= s["env"] + s["inference"]
    s["update"] = wall - s["rollout_other"] - s["env"] - s["inference"] - s["advantages"]
    return num_seeds * n * batch / wall, {p: s[p] / wall for p in PHASES}


def raw_env_sps(module, env_id: str, num_envs: int, steps: int, backend: str) -> float:
    envs = module.make_envs(env_id, num_envs, backend=backend)
    envs.reset(seed=0)
    space = envs.single_action_space
    space.seed(0)
    actions = [np.stack([space.sample() for _ in range(num_envs)]) for _ in range(256)]
    n = max(1, steps // num_envs)
    start = time.perf_counter()
    for i in range(n):
        envs.step(actions[i % 256])
    sps = n * num_envs / (time.perf_counter() - start)
    envs.close()
    return sps


def main(args: Args) -> list[dict]:
    torch.set_num_threads(1)
    presets = tomllib.loads(args.presets.read_text())
    for env_id in args.envs:
        if env_id not in presets:
            sys.exit(f"error: --envs {env_id} has no entry in {args.presets}.")
    rows = []
    for env_id in args.envs:
        jobs = []
        for algo in args.algos:
            for backend, k in ((b, k) for b in args.backends for k in args.num_seeds):
                flags = preset_flags(presets[env_id], algo, None) + ["--env-backend", backend]
                i = flags.index("--total-timesteps")
                del flags[i : i + 2]
                jobs.append(
                    ((algo, backend, k), script_for(algo, env_id), load_script(script_for(algo, env_id)), flags)
                )
        samples = {algo: [] for algo, *_ in jobs}
        for algo, _, module, flags in jobs:  # warm-up: first calls into torch and tensorboard are slow
            train_once(module, flags, env_id, 2, 0, algo[2])
        for _ in range(args.repeats):
            for algo, _, module, flags in jobs:  # alternate, so drifts in machine speed hit every script alike
                samples[algo].append(train_once(module, flags, env_id, args.iterations, args.min_steps, algo[2]))
        for algo, script, module, flags in jobs:
            sps = statistics.median(s for s, _ in samples[algo])
            shares = {p: statistics.median(sh[p] for _, sh in samples[algo]) for p in PHASES}
            num_envs = tyro.cli(module.Args, args=["--env-id", env_id, *flags]).num_envs
            raw = statistics.median(
                raw_env_sps(module, env_id, num_envs * algo[2], args.raw_steps, algo[1]) for _ in range(args.repeats)
            )
            rows.append(
                dict(
                    env=env_id,
                    script=script,
                    backend=algo[1],
                    num_seeds=algo[2],
                    num_envs=num_envs,
                    train_sps=round(sps),
                    raw_env_sps=round(raw),
                    train_over_raw=round(sps / raw, 3),
                    shares={p: round(v, 3) for p, v in shares.items()},
                )
            )
        for backend in args.backends:
            for k in args.num_seeds:
                by_algo = {
                    r["script"].split("_")[0]: r
                    for r in rows
                    if (r["env"], r["backend"], r["num_seeds"]) == (env_id, backend, k)
                }
                if "capo" in by_algo and "ppo" in by_algo:
                    by_algo["capo"]["capo_over_ppo"] = round(
                        by_algo["capo"]["train_sps"] / by_algo["ppo"]["train_sps"], 3
                    )
        for r in rows:
            one = next(
                (
                    o
                    for o in rows
                    if o["env"] == r["env"]
                    and o["script"] == r["script"]
                    and o["backend"] == r["backend"]
                    and o["num_seeds"] == 1
                ),
                None,
            )
            if one is not None and r["num_seeds"] > 1:
                r["over_one_seed"] = round(r["train_sps"] / one["train_sps"], 3)

    header = (
        f"{'env':26s} {'script':20s} {'backend':9s} {'seeds':>5s} {'train SPS':>9s} {'raw env SPS':>11s} {'train/raw':>9s} {'CAPO/PPO':>8s} {'xK1':>6s}  "
        + " ".join(f"{p:>13s}" for p in PHASES)
    )
    print(header)
    for r in rows:
        print(
            f"{r['env']:26s} {r['script']:20s} {r['backend']:9s} {r['num_seeds']:5d} {r['train_sps']:9d} {r['raw_env_sps']:11d} {r['train_over_raw']:9.3f} "
            f"{r.get('capo_over_ppo', ''):>8} {r.get('over_one_seed', ''):>6}  "
            + " ".join(f"{r['shares'][p]:13.1%}" for p in PHASES)
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
