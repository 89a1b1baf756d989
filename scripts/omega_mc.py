"""Does omega measure what the paper says it measures? CAPO's advantage estimators against Monte Carlo truth (issue 18).

    python scripts/omega_mc.py                  # trains, estimates, writes benchmark/OMEGA.md and benchmark/figures/omega_error.png
    python scripts/omega_mc.py --report-only    # the report again from the stored samples (benchmark/omega/)
    python scripts/omega_mc.py --continuations 8 --estimate 8   # the study's core-minutes first (trains seed 1 only)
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
5. With --continuations M, each sample's M continuations of the batch: each estimator's conditional mean and variance
   (bias and variance apart, omega/bias.py) and each continuation's own (omega, A_s, A_l), kept with the point, for the
   decisive test (omega/aligned.py): the fused estimate with each continuation's own omega against omega permuted
   within the sample's continuations and across samples. A point stored before the triples were kept gets them by a
   rerun of its training, batch and continuations, checked bit for bit against it, its Monte Carlo reused.

The code: this file is the study (main: each environment's settings, each seed's training and the points not yet
stored, then the report); the package scripts/omega/ the rest: settings.py its flags, sim.py the copied environments,
estimator.py steps 2, 3 and 5's continuations (the batch, the estimators, the Monte Carlo truth and the continuations at
one point: measure_point), measures.py, bias.py and aligned.py the measures of steps 4 and 5 and their intervals,
report.py the page (write_report) and its figure (plot).
"""

import contextlib
import io
import json
import math
import os
import shutil
import sys
import threading
import time
import tomllib
import zlib
from dataclasses import fields
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from omega.aligned import TRIPLE, has_triples  # noqa: E402 (each continuation's own omega, A_s and A_l)
from omega.estimator import ESTIMATORS, measure_point  # noqa: E402 (the estimator)
from omega.report import plot, write_report  # noqa: E402 (the page and its figure)
from omega.settings import ARMS, BUDGETS, COUNTS, ENVS, FIRST_POINT, MUJOCO_COUNTS, Args  # noqa: E402
from omega.sim import check_restorable, make_sim, refuse  # noqa: E402 (the copied environments)
from sweep.plan import preset_values  # noqa: E402 (an arm's flags, as the sweep merges them)
from training.loader import load_script  # noqa: E402 (the one loader of the training scripts)


# --- the study: every environment, seed and point --------------------------------------------------------------------
def main(args: Args) -> None:
    torch.set_num_threads(1)
    check_counts(args)
    if args.estimate:
        return estimate(args)
    command = "python scripts/omega_mc.py" + "".join(f" {a}" for a in sys.argv[1:] if a != "--report-only")
    results, settings, cost = {}, {}, {}
    for env_id in args.envs:
        module, flags, train_args, settings[env_id] = env_settings(args, env_id)
        results[env_id] = {p: [] for p in args.points}  # empty at the points an environment is not studied at
        cost[env_id] = {"train": 0.0, "collect": 0.0, "mc": 0.0, "continued": 0.0, "rerun": 0.0}
        for seed in args.seeds:
            paths = {p: point_path(args.store, env_id, seed, p) for p in env_points(args, env_id)}
            if not all(done(args, f) for f in paths.values()):
                compute_points(args, module, env_id, seed, flags, train_args, settings[env_id], paths)
            for p in paths:
                r = stored_point(args, paths[p], train_args, settings[env_id])
                results[env_id][p].append(r)
                for key in cost[env_id]:
                    cost[env_id][key] += float(r.get(f"cpu_{key}", 0.0))
    plot(results, list(results), list(args.points), args.figure)
    text = write_report(args, results, settings, command, cost)
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text(text)
    total = sum(sum(c.values()) for c in cost.values())
    print(f"wrote {args.report} and {args.figure} ({total / 60:.1f} core-minutes)")


def check_counts(args: Args) -> None:
    for p in args.points:
        if not 0 < p <= 1:
            refuse(f"--points {p} must lie in (0, 1].")
    if (args.samples is not None and args.samples < 2) or (args.rollouts is not None and args.rollouts < 2):
        refuse("--samples and --rollouts must be at least 2 (the standard error needs two pairs).")
    if args.continuations == 1 or args.continuations < 0:
        refuse("--continuations must be 0 (none) or at least 2 (a conditional variance needs two).")
    if args.estimate < 0 or (args.estimate and args.report_only):
        refuse("--estimate must be a positive number of samples to time, and cannot go with --report-only.")


# --- the study's cost before it runs (--estimate) --------------------------------------------------------------------
def estimate(args: Args) -> None:
    """Time each environment's first seed at every point on --estimate K samples, and print the study's projected CPU."""
    k, m, rows = args.estimate, args.continuations, []
    for env_id in args.envs:
        module, flags, train_args, setting = env_settings(args, env_id)
        seed, points = args.seeds[0], env_points(args, env_id)
        states = train(module, env_id, seed, setting["budget"], points, flags, args.work_dir / "train")
        rollouts, h = setting["rollouts"], setting["h"]
        timed = [
            measure_point(
                module, env_id, states[p], train_args, k, rollouts, h, point_seed(seed, env_id, args.points.index(p)), m
            )
            for p in points
        ]
        train_cpu = float(states[points[0]].get("cpu_train", math.nan))  # nan: kept before runs recorded it
        samples = min(setting["samples"], train_args.num_envs * train_args.num_steps)  # as measure_point draws them
        cost = projected(timed, train_cpu, len(args.seeds), samples)
        rows.append((env_id, setting, cost))
    print(
        f"Estimated CPU of the study at {len(args.seeds)} seed(s), points {', '.join(f'{p:g}' for p in args.points)} "
        f"and M = {m} continuations, in core-minutes: each environment's seed {args.seeds[0]} trained (its time counted "
        f"for every seed) and each point timed at {k} samples, scaled to the study's samples per point."
    )
    print("| environment | samples × rollouts | training | batches | Monte Carlo | continuations | total |")
    print("|---|---|---|---|---|---|---|")
    total = {key: 0.0 for key in ("train", "collect", "mc", "continued")}
    for env_id, setting, cost in rows:
        print(
            f"| {env_id} | {setting['samples']} × {setting['rollouts']} | "
            + " | ".join(f"{cost[key] / 60:.1f}" for key in total)
            + f" | {sum(cost.values()) / 60:.1f} |"
        )
        total = {key: total[key] + cost[key] for key in total}
    print(f"| all | | {' | '.join(f'{v / 60:.1f}' for v in total.values())} | {sum(total.values()) / 60:.1f} |")
    print(
        f"Without continuations {(sum(total.values()) - total['continued']) / 3600:.2f} core-hours; the continuations add "
        f"{total['continued'] / 3600:.2f}, in proportion to M (each continuation of a sample runs to its batch's end). "
        "Linear in the samples, so rough at small K; nan: a training run kept before its CPU was recorded."
    )


def projected(timed: list[dict], train_cpu: float, seeds: int, samples: int) -> dict:
    """The study's CPU seconds by stage from one seed's points timed at fewer samples: per seed its training, each
    point's batch (which does not grow with the samples), and its Monte Carlo and continuations per sample x samples."""
    per = lambda key: sum(float(r.get(key, 0.0)) / len(r["omega"]) for r in timed) * samples  # noqa: E731
    return {
        "train": seeds * train_cpu,
        "collect": seeds * sum(float(r["cpu_collect"]) for r in timed),
        "mc": seeds * per("cpu_mc"),
        "continued": seeds * per("cpu_continued"),
    }


def env_settings(args: Args, env_id: str):
    """An environment's training script, its presets' flags, its training Args and its row of the report's settings
    (budget, samples, rollouts and h among them)."""
    name = script_for(env_id)
    module = load_script(name)
    if not args.report_only:
        check_restorable(env_id)
    flags = preset_flags(args.presets, env_id, module)
    try:
        preset_budget = (
            tomllib.load(open(args.presets, "rb")).get(env_id, {}).get("total_timesteps", module.Args.total_timesteps)
        )
    except OSError:
        preset_budget = module.Args.total_timesteps
    budget = args.budget or BUDGETS.get(env_id, preset_budget)
    sim = make_sim(env_id)
    counts = MUJOCO_COUNTS if sim.mujoco else COUNTS
    samples, rollouts = args.samples or counts[0], args.rollouts or counts[1]
    train_args = module.Args(env_id=env_id, total_timesteps=budget, **flags)
    h = horizon(train_args.gamma, args.cut)
    setting = dict(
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
    return module, flags, train_args, setting


def script_for(env_id: str) -> str:
    if env_id not in gym.registry:
        refuse(f"--envs {env_id} is not a registered gymnasium environment.")
    space = gym.make(env_id).action_space
    return "capo_discrete.py" if isinstance(space, gym.spaces.Discrete) else "capo_continuous.py"


def preset_flags(presets: Path, env_id: str, module) -> dict:
    """CAPO's flags for env_id, as scripts/benchmark.py merges them for its arm (ARMS, else capo): the presets' [all],
    [ppo_capo] and [capo] tables, then for capo+ref the reference switches and the [env.ref] table."""
    try:
        with open(presets, "rb") as f:
            entry = tomllib.load(f).get(env_id, {})
    except (OSError, tomllib.TOMLDecodeError) as e:
        refuse(f"--presets {presets} cannot be read: {e}")
    names = {f.name for f in fields(module.Args)} - {"total_timesteps"}
    return {k: v for k, v in preset_values(entry, ARMS.get(env_id, "capo"), 0).items() if k in names}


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


def compute_points(args: Args, module, env_id: str, seed: int, flags: dict, train_args, setting: dict, paths: dict):
    """Train one seed and measure its points that have no stored results yet, each written as it is done."""
    if args.report_only:
        refuse(
            f"--report-only: {paths[args.points[0]].parent} lacks the results of {env_id} seed {seed}; run without it first."
        )
    budget, samples, rollouts, h = (setting[k] for k in ("budget", "samples", "rollouts", "h"))
    points = tuple(paths)
    states = train(module, env_id, seed, budget, points, flags, args.work_dir / "train")
    train_cpu = float(states[points[0]].get("cpu_train", 0.0))  # kept with the run since issue 34, else uncounted
    run_folder = args.work_dir / "train" / run_name(env_id, seed)
    for p in points:
        if done(args, paths[p]):
            continue
        stored = load_point(paths[p]) if paths[p].exists() else None
        r = measure_point(
            module, env_id, states[p], train_args, samples, rollouts, h, point_seed(seed, env_id, args.points.index(p)),
            args.continuations, truth=stored,
        )  # fmt: skip
        if stored is not None:  # the point without its triples: the same batch and continuations, now kept
            save_point(paths[p], with_triples(paths[p], stored, r, train_cpu / len(points)))
            print(f"{env_id} seed {seed} {p:.0%}: the continuations' triples added, the rest as stored", flush=True)
            continue
        r.update(
            train_return=np.float64(training_return(run_folder, int(r["global_step"]))),
            cpu_train=np.float64(train_cpu / len(points)),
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


def done(args: Args, path: Path) -> bool:
    """A point is done when stored, with each continuation's triple where the study continues its samples (a point
    stored before the triples were kept gets them added: its batch and continuations again, its Monte Carlo reused)."""
    if not path.exists():
        return False
    return args.report_only or not args.continuations or has_triples(load_point(path))


# what a rerun must give as the stored point had it, bit for bit, before its triples are added to it
REPEATED = ("delta", "omega", *ESTIMATORS, *(f"{n}_batch_mean" for n in ESTIMATORS), "t", "column", "global_step")
REPEATED += ("episode_returns", *(f"{p}_{n}" for p in ("E", "Var") for n in ("omega", *ESTIMATORS)))


def with_triples(path: Path, stored: dict, r: dict, train_cpu: float) -> dict:
    """The stored point with the rerun's triples added, refused unless the rerun repeated it bit for bit (the same
    training, batch and continuations); the rerun's CPU (its training share, batch and continuations) as cpu_rerun."""
    if int(stored.get("continued", 0)) != int(r["continued"]):
        refuse(
            f"{path} was computed with continued {int(stored.get('continued', 0))}, not {int(r['continued'])}; remove it to recompute."
        )
    for key in REPEATED:
        if key not in stored or not np.array_equal(np.asarray(stored[key]), np.asarray(r[key]), equal_nan=True):
            refuse(
                f"{path}: the rerun does not repeat the stored point ({key} differs), so its continuations' triples "
                "cannot be added to it; remove the file to recompute the point whole."
            )
    rerun = float(r["cpu_collect"]) + float(r["cpu_continued"]) + train_cpu
    return {**stored, **{k: r[k] for k in TRIPLE}, "cpu_rerun": np.float64(rerun)}


def stored_point(args: Args, path: Path, train_args, setting: dict) -> dict:
    """A point's stored results, refused where they were computed with other counts than this run's."""
    samples = setting["samples"]
    r = load_point(path)
    if len(r["omega"]) != min(samples, train_args.num_envs * train_args.num_steps):
        refuse(f"{path} holds {len(r['omega'])} samples, not --samples {samples}; remove it to recompute.")
    made = {
        "budget": setting["budget"],
        "rollouts": setting["rollouts"],
        "h": setting["h"],
        "continued": args.continuations,
    }
    for key, value in made.items():
        if int(r.get(key, 0)) != value:
            refuse(f"{path} was computed with {key} {int(r[key])}, not {value}; remove it to recompute.")
    return r


# --- training, with the checkpoints of one run kept ------------------------------------------------------------------
def train(module, env_id: str, seed: int, budget: int, points: tuple[float, ...], flags: dict, run_dir: Path) -> dict:
    """One CAPO run (the script's main, one process, one seed) and its parameters at each point: {fraction: state}.
    A point is the first checkpoint at or after fraction x budget steps."""
    name = run_name(env_id, seed)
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
    started = time.process_time()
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
    cpu = time.process_time() - started  # the run's CPU, kept with each point: a study that reuses the run counts it
    out = {}
    for p, target in targets.items():
        steps = [s for s in watcher.captured if s >= target]
        if not steps:
            refuse(f"the training run {name} wrote no checkpoint at or after step {target}.")
        state = {**watcher.captured[min(steps)], "fraction": p, "budget": budget, "cpu_train": cpu}
        torch.save(state, kept[p])
        out[p] = state
    return out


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


# --- a point's random seed and its results on disk -------------------------------------------------------------------
def point_seed(seed: int, env_id: str, k: int) -> int:
    """The random seed of point k's batch and Monte Carlo rollouts (k its place in --points, also for an environment
    studied at some of them only): fixed by the training seed, the environment's name and the point, never by the
    environment's place in --envs, so that a study split over processes (scripts/beyond_paper.sh) draws what one
    process of all its environments would. The classic-control environments keep their place in ENVS (the numbers of
    the first OMEGA.md); others take the CRC-32 of their id. A point run with other --points than it was stored with
    draws another batch: adding its triples is then refused, not mixed (with_triples)."""
    stream = ENVS.index(env_id) if env_id in ENVS else zlib.crc32(env_id.encode())
    return int(np.random.SeedSequence([seed, stream, k]).generate_state(1)[0]) % 2**31


def env_points(args: Args, env_id: str) -> tuple[float, ...]:
    """The points of --points an environment is studied at: all, or those at or after its FIRST_POINT."""
    return tuple(p for p in args.points if p >= FIRST_POINT.get(env_id, 0.0))


def run_name(env_id: str, seed: int) -> str:
    return f"{env_id}__omega__{seed}"


def point_path(store: Path, env_id: str, seed: int, point: float) -> Path:
    return store / f"{env_id}__{seed}__{round(point * 1000):04d}.json"


def save_point(path: Path, r: dict) -> None:
    """Write a point's results whole or not at all (a killed run leaves no half-written file to resume from), one
    field per line; floats as Python writes them, which read back bit for bit."""
    part = path.with_name(path.name + ".part")
    fields = (f"{json.dumps(k)}: {as_json(np.asarray(v))}" for k, v in r.items())
    part.write_text("{\n" + ",\n".join(fields) + "\n}\n")
    os.replace(part, path)


def as_json(v: np.ndarray) -> str:
    """An array as JSON: float32 (the continuations' triples) at float32's shortest digits that read back exactly, as
    nested lists; the rest as Python writes it."""
    if v.dtype != np.float32:
        return json.dumps(v.tolist())
    if not np.isfinite(v).all():
        raise ValueError("a float32 array to store holds a non-finite value")
    if v.ndim == 0:
        return str(v[()])
    return "[" + ", ".join(str(x) if v.ndim == 1 else as_json(x) for x in v) + "]"


def load_point(path: Path) -> dict:
    """A point's results as save_point wrote them: lists as numpy arrays (int64 or float64), numbers as numpy scalars."""
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        refuse(f"{path} cannot be read as a point's results ({e}); remove it to recompute.")
    as_numpy = lambda v: np.asarray(v, dtype=np.float64 if v == [] else None)  # noqa: E731 (an empty list: float64)
    r = {k: as_numpy(v) if isinstance(v, list) else np.asarray(v)[()] for k, v in stored.items()}
    return {k: v.astype(np.float32) if k in TRIPLE else v for k, v in r.items()}


if __name__ == "__main__":
    main(tyro.cli(Args))
