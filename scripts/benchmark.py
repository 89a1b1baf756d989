"""Run the paper's grid (algorithms x environments x seeds) with the presets, resumably, into a results store.

    python scripts/benchmark.py --envs CartPole-v1 Acrobot-v1 --seeds 1 2 3
    python scripts/benchmark.py --dry-run             # print the commands
    python scripts/benchmark.py --slurm sweep.sbatch  # write a SLURM array job instead of running

Each finished run writes {results_dir}/{env}/{algo}/seed{k}.json (returns with their steps, CAPO's mechanism
per iteration, metadata) in one atomic rename, so a killed run leaves nothing and is redone on restart; a run
whose file exists is skipped. TensorBoard events and a log per run go under {run_dir} (not committed).
"""
import json
import os
import shlex
import signal
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parent.parent
PAPER_ENVS = ("CartPole-v1", "Acrobot-v1", "LunarLander-v3", "MountainCarContinuous-v0", "LunarLanderContinuous-v3", "BipedalWalker-v3")
CONTINUOUS = {"MountainCarContinuous-v0", "LunarLanderContinuous-v3", "BipedalWalker-v3"}
ALGOS = ("capo", "ppo", "a2c")
# Ablation arms (scripts/ablations.sh): CAPO with one switch thrown; each uses CAPO's presets.
ABLATIONS = {"capo-adv-only": ["--no-adaptive-clip"], "capo-clip-only": ["--no-adaptive-advantage"],
             "capo-batch-mean": ["--omega-source", "batch-mean"], "capo-shuffled": ["--omega-source", "shuffled"]}
RUNNING: set[subprocess.Popen] = set()  # training processes in flight, stopped if the sweep is interrupted


@dataclass
class Args:
    algos: tuple[str, ...] = ALGOS
    """algorithms to run: capo, ppo, a2c, or an ablation arm (capo-adv-only, capo-clip-only, capo-batch-mean, capo-shuffled)"""
    envs: tuple[str, ...] = PAPER_ENVS
    """environments (keys of the presets file)"""
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """seeds of each (algorithm, environment)"""
    workers: int = os.cpu_count() or 1
    """runs at once, each with one torch thread"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the per-environment settings"""
    results_dir: Path = ROOT / "benchmark" / "results"
    """where finished runs are recorded (committed)"""
    run_dir: Path = ROOT / "runs" / "benchmark"
    """TensorBoard events and a log per run (not committed)"""
    total_timesteps: int | None = None
    """override every preset's budget (for quick trials); None keeps the presets'"""
    dry_run: bool = False
    """print the commands of the runs still to do, run nothing"""
    slurm: Path | None = None
    """write a SLURM array-job script (one task per run) to this path instead of running"""
    only_index: int | None = None
    """run only the run with this index in the grid (what a SLURM array task does)"""


@dataclass(frozen=True)
class Run:
    env_id: str
    algo: str
    seed: int
    script: str
    flags: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.env_id}__{self.algo}__seed{self.seed}"


def base_algo(algo: str) -> str:
    return "capo" if algo in ABLATIONS else algo


def script_for(algo: str, env_id: str) -> str:
    return "a2c.py" if algo == "a2c" else f"{base_algo(algo)}_{'continuous' if env_id in CONTINUOUS else 'discrete'}.py"


def preset_flags(preset: dict, algo: str, total_timesteps: int | None) -> list[str]:
    """The command-line flags of one algorithm on one environment: all, then ppo_capo + own table (or a2c's),
    then an ablation arm's switch."""
    tables = ["all", "a2c"] if algo == "a2c" else ["all", "ppo_capo", base_algo(algo)]
    values = {"total_timesteps": total_timesteps or preset["total_timesteps"]}
    for table in tables:
        values.update(preset.get(table, {}))
    flags = []
    for key, value in values.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            flags.append(flag if value else "--no-" + flag[2:])
        else:
            flags += [flag, str(value)]
    return flags + ABLATIONS.get(algo, [])


def build_grid(args: Args) -> list[Run]:
    try:
        presets = tomllib.loads(args.presets.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        sys.exit(f"error: --presets {args.presets} cannot be read: {e}")
    for algo in args.algos:
        if algo not in ALGOS and algo not in ABLATIONS:
            sys.exit(f"error: --algos {algo} is not one of {', '.join((*ALGOS, *ABLATIONS))}.")
    for env_id in args.envs:
        if env_id not in presets:
            sys.exit(f"error: --envs {env_id} has no entry in {args.presets}.")
    return [Run(env_id, algo, seed, script_for(algo, env_id), tuple(preset_flags(presets[env_id], algo, args.total_timesteps)))
            for env_id in args.envs for algo in args.algos for seed in args.seeds]


def command(run: Run, args: Args) -> list[str]:
    return [sys.executable, str(ROOT / run.script), "--env-id", run.env_id, "--seed", str(run.seed), *run.flags,
            "--num-threads", "1", "--run-dir", str(args.run_dir), "--run-name", run.name]


def result_path(run: Run, results_dir: Path) -> Path:
    return results_dir / run.env_id / run.algo / f"seed{run.seed}.json"


def read_events(event_dir: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(event_dir), size_guidance={"scalars": 0})
    acc.Reload()
    scalars = {tag: acc.Scalars(tag) for tag in acc.Tags()["scalars"]}
    sps = scalars.get("charts/SPS")
    out = {"sps": sps[-1].value if sps else None, "returns": [[e.step, round(e.value, 3)] for e in scalars.get("charts/episodic_return", [])]}
    if "capo/omega_mean" in scalars:
        out["mechanism"] = {"columns": ["step", "omega_mean", "omega_std", "eps_mean"],
                            "rows": [[a.step, round(a.value, 5), round(b.value, 5), round(c.value, 5)] for a, b, c in
                                     zip(scalars["capo/omega_mean"], scalars["capo/omega_std"], scalars["capo/eps_mean"])]}
    return out


def full_args(run: Run) -> dict:
    """Every argument the script ran with: its defaults overridden by the run's flags."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(run.script[:-3], ROOT / run.script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return vars(tyro.cli(module.Args, args=["--env-id", run.env_id, "--seed", str(run.seed), *run.flags]))


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def execute(run: Run, args: Args) -> tuple[Run, int, Path]:
    """Run one training job; on success write its result file atomically. Returns (run, exit code, log path)."""
    event_dir, log_path = args.run_dir / run.name, args.run_dir / f"{run.name}.log"
    args.run_dir.mkdir(parents=True, exist_ok=True)
    for old in event_dir.glob("events.*"):  # a killed attempt's events would mix with this one's
        old.unlink()
    start = time.time()
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(command(run, args), stdout=log, stderr=subprocess.STDOUT, env=env)
        RUNNING.add(proc)
        code = proc.wait()
        RUNNING.discard(proc)
    if code != 0:
        return run, code, log_path
    wall = time.time() - start
    result = read_events(event_dir)
    run_args = full_args(run)
    result["meta"] = {"env_id": run.env_id, "algo": run.algo, "seed": run.seed, "script": run.script,
                      "args": run_args, "command": shlex.join(["python", run.script, *command(run, args)[2:]]),
                      "wall_time_s": round(wall, 1), "sps": result.pop("sps"), "git_commit": git_commit(),
                      "versions": {p: metadata.version(p) for p in ("torch", "gymnasium", "numpy")},
                      "python": sys.version.split()[0]}
    path = result_path(run, args.results_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, separators=(",", ":")))
    os.replace(tmp, path)
    return run, 0, log_path


def write_slurm(path: Path, grid: list[Run], args: Args) -> None:
    passthrough = ["--algos", *args.algos, "--envs", *args.envs, "--seeds", *map(str, args.seeds),
                   "--presets", str(args.presets), "--results-dir", str(args.results_dir), "--run-dir", str(args.run_dir)]
    if args.total_timesteps is not None:
        passthrough += ["--total-timesteps", str(args.total_timesteps)]
    lines = ["#!/bin/bash", "#SBATCH --job-name=capo-sweep", f"#SBATCH --array=0-{len(grid) - 1}", "#SBATCH --cpus-per-task=1",
             f"#SBATCH --output={args.run_dir}/slurm-%A_%a.out", "# one array task per run; a task whose result exists exits at once",
             "# runs by index:"]
    lines += [f"#   {i}: {run.name}" for i, run in enumerate(grid)]
    lines += ["set -euo pipefail", f"cd {shlex.quote(str(ROOT))}",
              shlex.join([sys.executable, str(Path(__file__).resolve()), *passthrough, "--workers", "1"]) + ' --only-index "$SLURM_ARRAY_TASK_ID"']
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}: {len(grid)} array tasks; submit with: sbatch {path}")


def main(args: Args) -> None:
    if args.workers < 1:
        sys.exit(f"error: --workers must be at least 1 (got {args.workers}).")
    grid = build_grid(args)
    if args.slurm is not None:
        return write_slurm(args.slurm, grid, args)
    if args.only_index is not None:
        if not 0 <= args.only_index < len(grid):
            sys.exit(f"error: --only-index {args.only_index} is outside the grid of {len(grid)} runs.")
        grid = grid[args.only_index : args.only_index + 1]
    todo = [run for run in grid if not result_path(run, args.results_dir).exists()]
    print(f"{len(grid)} runs, {len(grid) - len(todo)} already finished, {len(todo)} to do")
    if args.dry_run:
        for run in todo:
            print(shlex.join(command(run, args)))
        return

    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a kill stops like Ctrl-C: nothing half-written
    failures, start = [], time.time()
    pool = ThreadPoolExecutor(args.workers)
    try:
        futures = [pool.submit(execute, run, args) for run in todo]
        for done, future in enumerate(as_completed(futures), 1):
            run, code, log_path = future.result()
            status = "ok" if code == 0 else f"FAILED (exit {code})"
            print(f"[{done}/{len(todo)}] {run.name}: {status}  log {log_path}", flush=True)
            if code != 0:
                failures.append((run, code, log_path))
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list(RUNNING):
            proc.terminate()
        sys.exit("interrupted: finished runs are recorded; run the same command again to do the rest.")
    pool.shutdown()
    print(f"sweep wall time {time.time() - start:.0f} s")
    if failures:
        print(f"{len(failures)} run(s) failed:")
        for run, code, log_path in failures:
            print(f"  {run.name} (exit {code}): {log_path}")
        sys.exit(1)


if __name__ == "__main__":
    main(tyro.cli(Args))
