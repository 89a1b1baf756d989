"""Run the paper's grid (algorithms x environments x seeds) with the presets, resumably, into a results store.

    python scripts/benchmark.py --envs CartPole-v1 Acrobot-v1 --seeds 1 2 3
    python scripts/benchmark.py --dry-run             # print the commands
    python scripts/benchmark.py --slurm sweep.sbatch  # write a SLURM array job instead of running

Each finished run writes {results_dir}/{env}/{algo}/seed{k}.json (returns with their steps, CAPO's mechanism
per iteration, a deterministic evaluation of its final policy, and what made it: resolved arguments, presets entry,
a hash of the script's code, commit) in one atomic rename, so a killed run leaves nothing and is redone on restart.
A run is skipped only when its file records exactly what would run now; a file made with other settings or another
version of the script's code is stale (a comment, a docstring or the order of the script's functions is not its
code), and the sweep refuses to start until it is told to rerun it (--rerun-stale) or pointed at another store. A
budget override (--total-timesteps) writes to runs/trial-results unless --results-dir is given. One sweep at a time
per store (a lock the kernel releases when the sweep's process ends). --dry-run estimates the wall time from the
speeds measured before; a live sweep prints its progress and an ETA after each process.
TensorBoard events, checkpoints and a log per process go under {run_dir} (not committed). Each process writes a
checkpoint every `checkpoint_every` steps (the presets' value for the environment: about 5 minutes of training here);
a sweep restarted after a kill, or a requeued SLURM task, resumes an interrupted process from its checkpoint
(--resume) instead of starting it over, and its log says so; its record keeps each stopped attempt's wall time
(meta.process.earlier_attempts_s) beside its own, so that what a run cost is all in the store.

Seeds of one (environment, arm) train together, up to --seeds-per-process consecutive seeds in one process
(the scripts' --num-seeds); each seed is still its own run with its own result file, and a restart packs only the
seeds still to do. How a run was packed is recorded (meta.process) but is not a setting: a seed trained beside
others is the same algorithm with the same settings, drawing from a random stream shared with its process. A seed
whose training diverges stops alone (its process exits with code 3 and the seed's failed.json says why): the other
seeds of its process are recorded, the failed one is reported and trained again on restart.

Arms: an algorithm (capo, ppo, a2c), a CAPO ablation (capo-adv-only, ...), either followed by "+switch" parts that
change what PPO and CAPO share (the sensitivity study): +term (time limits as terminations), +vclip (CleanRL's
clipped, halved value loss), +mbnorm (advantages normalised per minibatch), +ref (all three: CleanRL's ppo.py), and
+lam85 / +lam97 (PPO's GAE lambda at either of CAPO's two; refused on CAPO arms that fuse two GAEs).
An environment without a presets entry runs at the scripts' defaults, into a --results-dir of the user's only.

This file is the command line and the runner; the package scripts/sweep/ holds the rest: its flags (settings.py), the
plan (arms, presets, grid: plan.py), the store's records and their staleness (store.py), the wall-time estimate
(estimate.py) and the SLURM array job (slurm.py).
"""

import dataclasses
import fcntl
import importlib.util
import json
import os
import platform
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from importlib import metadata
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sweep.estimate import duration, print_estimate, progress_costs  # noqa: E402 (after the path)
from sweep.plan import Run, build_grid, group_name, pack, parse_arm, read_presets, script_for  # noqa: E402
from sweep.settings import MUJOCO_ENVS, ROOT, Args  # noqa: E402
from sweep.slurm import write_slurm  # noqa: E402
from sweep.store import (  # noqa: E402
    EVAL_SEED_OFFSET,
    evaluate_model,
    fingerprint,
    read_events,
    result_path,
    staleness,
)

# a training process's exit code when one or more of its seeds failed (failed.json) and the others finished
SEED_FAILED = 3
RUNNING: set[subprocess.Popen] = set()  # training processes in flight, stopped if the sweep is interrupted
START_LOCK, STOPPING = threading.Lock(), threading.Event()  # after a stop, no worker starts another run


def main(args: Args) -> None:
    if args.workers < 1:
        sys.exit(f"error: --workers must be at least 1 (got {args.workers}).")
    if args.seeds_per_process < 1:
        sys.exit(f"error: --seeds-per-process must be at least 1 (got {args.seeds_per_process}).")
    if bad := [s for s in args.seeds if not 0 <= s < 2**32]:
        sys.exit(f"error: --seeds {bad[0]} is outside [0, 2^32 - 1], the seeds numpy takes.")
    if args.total_timesteps is not None and args.total_timesteps < 1:
        sys.exit(
            f"error: --total-timesteps must be a positive number of steps (got {args.total_timesteps}); leave it out for the presets' budgets."
        )
    args = dataclasses.replace(
        args,
        algos=tuple(dict.fromkeys(args.algos)),
        envs=tuple(dict.fromkeys(args.envs)),
        seeds=tuple(dict.fromkeys(args.seeds)),
    )  # a repeated seed would be one run twice
    # a trial keeps out of the store and out of the store's runs and checkpoints
    trial = args.total_timesteps is not None
    if args.run_dir is None:
        args = dataclasses.replace(args, run_dir=ROOT / "runs" / ("trial-runs" if trial else "benchmark"))
    if args.results_dir is None:
        args = dataclasses.replace(
            args, results_dir=ROOT / "runs" / "trial-results" if trial else ROOT / "benchmark" / "results"
        )
        if trial:
            print(
                f"note: --total-timesteps overrides the presets' budgets, so results go to {args.results_dir}, "
                "not the committed store (give --results-dir to choose)."
            )
    if (need := [e for e in args.envs if e in MUJOCO_ENVS]) and importlib.util.find_spec("mujoco") is None:
        sys.exit(f'error: --envs {need[0]} needs MuJoCo, which is not installed: pip install -e ".[mujoco]".')
    unpreset = [e for e in args.envs if e not in read_presets(args.presets)]
    if unpreset and args.results_dir.resolve() == (ROOT / "benchmark" / "results").resolve():
        sys.exit(
            f"error: --envs {unpreset[0]} has no entry in {args.presets}, and the committed store takes only the presets' "
            "environments: give --results-dir for its runs (or --presets with an entry for it)."
        )
    grid = build_grid(args)
    for env_id in unpreset:
        print(
            f"note: {env_id} has no entry in {args.presets}: its runs use the scripts' defaults "
            f"({', '.join(dict.fromkeys(script_for(a, env_id) for a in args.algos))}), plus what each arm's name sets."
        )
    if args.slurm is not None:
        return write_slurm(args.slurm, pack(grid, args.seeds_per_process), args)
    if args.only_index is not None:
        groups = pack(grid, args.seeds_per_process)
        if not 0 <= args.only_index < len(groups):
            sys.exit(
                f"error: --only-index {args.only_index} is outside the {len(groups)} groups of seeds of this grid."
            )
        grid = list(groups[args.only_index])
    existing = [run for run in grid if result_path(run, args.results_dir).exists()]
    stale = {run: why for run in existing if (why := staleness(run, result_path(run, args.results_dir)))}
    if stale and not args.rerun_stale:
        print(f"{len(stale)} finished run(s) in {args.results_dir} do not match what would run now:", file=sys.stderr)
        for run, why in list(stale.items())[:20]:
            print(f"  {run.name}: {why}", file=sys.stderr)
        if len(stale) > 20:
            print(f"  ... and {len(stale) - 20} more", file=sys.stderr)
        sys.exit(
            f"error: {len(stale)} stale run(s) in {args.results_dir}; rerun them with --rerun-stale, or use another --results-dir."
        )
    todo = [run for run in grid if run not in existing or run in stale]
    groups = pack(todo, args.seeds_per_process)
    # seeds in order: a partial sweep has every arm at the same n
    groups.sort(key=lambda g: args.seeds.index(g[0].seed))
    print(
        f"{len(grid)} runs, {len(existing) - len(stale)} already finished, {len(stale)} stale, {len(todo)} to do in {len(groups)} process(es)"
    )
    if groups:
        print_estimate(groups, args)
    if args.dry_run:
        for group in groups:
            print(shlex.join(command(group, args)))
        return

    # SLURM array tasks (--only-index) share the store on purpose, each task its own group of seeds: no lock there
    locks = [] if args.only_index is not None else [lock(args.results_dir), lock(args.run_dir)]
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a kill stops like Ctrl-C: nothing half-written
    failures, start = [], time.time()
    pool = ThreadPoolExecutor(args.workers)
    try:
        futures = {
            pool.submit(run_safely, group, args): cost for group, cost in zip(groups, progress_costs(groups, args))
        }
        done, done_cost, total_cost = 0, 0.0, sum(futures.values())
        for future in as_completed(futures):
            group, failed, log_path = future.result()
            for run in group:
                done += 1
                why = failed.get(run)
                print(
                    f"[{done}/{len(todo)}] {run.name}: {'ok' if why is None else f'FAILED ({why})'}  log {log_path}",
                    flush=True,
                )
                if why is not None:
                    failures.append((run, why, log_path))
            done_cost += futures[future]
            elapsed = time.time() - start
            eta = elapsed * (total_cost - done_cost) / done_cost if done_cost else None
            print(
                f"progress: {done}/{len(todo)} runs done, {duration(elapsed)} elapsed, ETA {'unknown' if eta is None else duration(eta)}",
                flush=True,
            )
    except KeyboardInterrupt:
        with START_LOCK:  # no worker is between "may I start?" and Popen now, and none will start after this
            STOPPING.set()
            running = list(RUNNING)
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in running:
            proc.terminate()
        for proc in running:
            proc.wait()
        pool.shutdown(wait=True)
        release(locks)
        sys.exit("interrupted: finished runs are recorded; run the same command again to do the rest.")
    pool.shutdown()
    release(locks)
    print(f"sweep wall time {time.time() - start:.0f} s")
    if failures:
        print(f"{len(failures)} run(s) failed:")
        for run, why, log_path in failures:
            print(f"  {run.name} ({why}): {log_path}")
        sys.exit(1)


def lock(directory: Path) -> tuple[int, Path]:
    """Hold {directory}/.sweep.lock for the rest of this process (the kernel's flock, let go when the process ends,
    however it ends); one sentence naming the holder if another sweep holds it. Returns the descriptor and path."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / ".sweep.lock"
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # not truncated: the holder's pid stays readable
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = lock_holder(fd)
            os.close(fd)
            sys.exit(f"error: another sweep (pid {pid}) is using {directory}; wait for it to finish or stop it.")
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        # a finishing sweep removed this file between our open and our lock: the lock is the file now there
        os.close(fd)
    os.ftruncate(fd, 0)  # for the message of a sweep refused while this one holds it
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd, path


def lock_holder(fd: int) -> str:
    """The pid the holder wrote into the lock file, which it does just after taking the lock."""
    for _ in range(20):
        pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
        if pid:
            return pid
        time.sleep(0.05)
    return "unknown"


def release(locks: list[tuple[int, Path]]) -> None:
    """Remove the lock files, then let go of the locks (a sweep that opened a file about to be removed sees it was)."""
    for fd, path in locks:
        path.unlink(missing_ok=True)
        os.close(fd)


def run_safely(group: tuple[Run, ...], args: Args) -> tuple[tuple[Run, ...], dict[Run, str], Path]:
    """execute, with an exception in the runner itself reported as the group's failure, not a silent drain."""
    try:
        return execute(group, args)
    except Exception as e:
        return (
            group,
            {run: f"runner error: {type(e).__name__}: {e}" for run in group},
            args.run_dir / f"{group_name(group)}.log",
        )


def execute(group: tuple[Run, ...], args: Args) -> tuple[tuple[Run, ...], dict[Run, str], Path]:
    """Train the group's seeds in one process, evaluate each seed's final policy and write its result file atomically.
    Returns (group, {run: why it failed} for the seeds without a result, log path). A process that exits with
    SEED_FAILED loses only the seeds that wrote failed.json; any other non-zero exit, all of them."""
    log_path = args.run_dir / f"{group_name(group)}.log"
    args.run_dir.mkdir(parents=True, exist_ok=True)
    # before the run: the script, presets, commit and machine that are started are the ones recorded, whatever the
    # checkout is moved to while it trains
    made, commit, host = [fingerprint(run) for run in group], git_commit(), machine()
    resumed_from = checkpoint_step(group, made, args)
    if resumed_from is None:
        # a killed attempt's events, failure or model, or a checkpoint left by another packing, would mix with this one's
        for run, fp in zip(group, made):
            folder = args.run_dir / run.name
            for old in [
                *folder.glob("events.*"),
                *(
                    folder / name
                    for name in ("checkpoint.pt", "process.json", "failed.json", f"{fp['args']['exp_name']}.pt")
                ),
            ]:
                old.unlink(missing_ok=True)
        (args.run_dir / group[0].name).mkdir(exist_ok=True)
        (args.run_dir / group[0].name / "process.json").write_text(
            json.dumps({"seeds": [r.seed for r in group], "made": made})
        )
    # the wall time of the attempts this one resumes, each stopped after its last checkpoint (none on a fresh start)
    earlier = process_record(group, args).get("attempts_s", [])
    start = time.time()
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    preset = read_presets(args.presets).get(group[0].env_id)
    cmd = command(group, args, resume=resumed_from is not None)
    # a resumed process's log follows its first attempt's
    with open(log_path, "w" if resumed_from is None else "a") as log:
        with START_LOCK:
            if STOPPING.is_set():
                return group, {run: "not started" for run in group}, log_path
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
            RUNNING.add(proc)
        code = proc.wait()
        RUNNING.discard(proc)
    wall = time.time() - start
    failed = {
        run: seed_failure(args.run_dir / run.name / "failed.json")
        for run in group
        if code == SEED_FAILED and (args.run_dir / run.name / "failed.json").exists()
    }
    why = "" if code == 0 or code == SEED_FAILED and failed else f"exit {code}"
    if why:  # no seed recorded: a resume continues from the checkpoint, and counts this attempt's time too
        write_process_record(group, args, {"attempts_s": [*earlier, round(wall, 1)]})
        if code == SEED_FAILED:
            why += ", but no seed wrote its failed.json"
        return group, {run: why for run in group}, log_path
    for run, fp in zip(group, made):
        if run in failed:
            continue
        try:
            evaluation = evaluate_model(
                args.run_dir / run.name / f"{fp['args']['exp_name']}.pt", EVAL_SEED_OFFSET + run.seed
            )
        # evaluate.py's checks end in sys.exit: here they are this seed's failure, not the sweep's
        except (Exception, SystemExit) as e:
            failed[run] = f"evaluation failed: {e.code if isinstance(e, SystemExit) else f'{type(e).__name__}: {e}'}"
            continue
        result = read_events(args.run_dir / run.name)
        result["evaluation"] = evaluation
        result["meta"] = {
            "env_id": run.env_id,
            "algo": run.algo,
            "seed": run.seed,
            **fp,
            "preset": preset,
            "arm_settings": parse_arm(run.algo)[1],
            "command": shlex.join(["python", run.script, *cmd[2:]]),
            "process": {
                "seeds": [r.seed for r in group],
                "wall_time_s": round(wall, 1),
                "resumed_from_step": resumed_from,
                "earlier_attempts_s": earlier,
                "failed_seeds": sorted(r.seed for r in failed),
            },
            "wall_time_s": round(wall, 1),
            "sps": result.pop("sps"),
            "git_commit": commit,
            "versions": {p: metadata.version(p) for p in ("torch", "gymnasium", "numpy")},
            "python": sys.version.split()[0],
            "machine": host,
        }
        path = result_path(run, args.results_dir)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, separators=(",", ":")))
        os.replace(tmp, path)
    # recorded as far as it got: a rerun of the failed seeds is another packing, started afresh
    for name in ("checkpoint.pt", "process.json"):
        (args.run_dir / group[0].name / name).unlink(missing_ok=True)
    return group, failed, log_path


def seed_failure(path: Path) -> str:
    """What a failed seed's failed.json says, in a few words."""
    try:
        f = json.loads(path.read_text())
        return f"seed {f['seed']} failed at step {f['global_step']} (iteration {f['iteration']}): {f['reason']}"
    except (OSError, ValueError, KeyError, TypeError) as e:
        return f"failed; its {path} cannot be read ({type(e).__name__}: {e})"


def checkpoint_step(group: tuple[Run, ...], made: list[dict], args: Args) -> int | None:
    """The step of the group's checkpoint if --resume can continue it: the process that wrote it trained the same
    seeds with the same script and settings (its process.json says so). Any other checkpoint is removed."""
    path = args.run_dir / group[0].name / "checkpoint.pt"
    if not path.exists():
        return None
    recorded = process_record(group, args)  # {} where there is none, or it cannot be read: not this group's
    if [recorded.get("seeds"), recorded.get("made")] == [[r.seed for r in group], made]:
        import torch

        try:
            return torch.load(path, weights_only=True)["global_step"]
        except Exception as e:  # this group's checkpoint, unreadable now: kept, for a person to look at
            raise RuntimeError(
                f"{path} was written by this group's process but cannot be read ({type(e).__name__}: {e}); "
                "it is kept: delete it to train the group from the start."
            ) from e
    print(f"note: {path} was not written by this group's process (other seeds, settings or script); it starts over.")
    path.unlink()
    return None


def process_record(group: tuple[Run, ...], args: Args) -> dict:
    """The group's process.json (the seeds and fingerprints its checkpoint was made with, and the wall time of the
    attempts stopped after it), or {} where there is none or it cannot be read."""
    try:
        recorded = json.loads((args.run_dir / group[0].name / "process.json").read_text())
    except (FileNotFoundError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return recorded if isinstance(recorded, dict) else {}


def write_process_record(group: tuple[Run, ...], args: Args, update: dict) -> None:
    path = args.run_dir / group[0].name / "process.json"
    if recorded := process_record(group, args):
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({**recorded, **update}))
        os.replace(tmp, path)


def command(group: tuple[Run, ...], args: Args, resume: bool = False) -> list[str]:
    """One process for the group's seeds; each seed's events go to {run_dir}/{its run name}."""
    run = group[0]
    several = [] if len(group) == 1 else ["--num-seeds", str(len(group))]
    name = run.name if len(group) == 1 else f"{run.env_id}__{run.algo}__seed{{seed}}"
    every = checkpoint_every(run.env_id, args)
    return [
        sys.executable,
        str(ROOT / run.script),
        "--env-id",
        run.env_id,
        "--seed",
        str(run.seed),
        *run.flags,
        *several,
        "--num-threads",
        "1",
        "--run-dir",
        str(args.run_dir),
        "--run-name",
        name,
        "--save-model",
        *(["--checkpoint-every", str(every)] if every else []),
        *(["--resume"] if resume else []),
    ]


def checkpoint_every(env_id: str, args: Args) -> int:
    if args.checkpoint_every is not None:
        return args.checkpoint_every
    return read_presets(args.presets).get(env_id, {}).get("checkpoint_every", 0)


def machine() -> dict:
    """The CPU that trained a run: its model, its cores and the vector instructions torch's kernels take on it (AVX2,
    AVX512, ...). Floating-point sums can differ between kernels, so a rerun is bit for bit alike only where these match."""
    import torch

    try:
        cpu = next(x.split(":", 1)[1].strip() for x in open("/proc/cpuinfo") if x.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or platform.machine() or "unknown"
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "torch_cpu_capability": torch.backends.cpu.get_cpu_capability()}


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


if __name__ == "__main__":
    main(tyro.cli(Args))
