"""The SLURM array job of a sweep, for scripts/benchmark.py --slurm PATH: one array task per group of seeds (one
process), each task the same sweep narrowed to its group (--only-index); a requeued task resumes from its checkpoint."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from sweep.plan import Run, group_name
from sweep.settings import ROOT, Args

RUNNER = Path(__file__).resolve().parents[1] / "benchmark.py"  # what each array task runs


def write_slurm(path: Path, groups: list[tuple[Run, ...]], args: Args) -> None:
    passthrough = [
        "--algos",
        *args.algos,
        "--envs",
        *args.envs,
        "--seeds",
        *map(str, args.seeds),
        "--seeds-per-process",
        str(args.seeds_per_process),
        *(["--checkpoint-every", str(args.checkpoint_every)] if args.checkpoint_every is not None else []),
        "--presets",
        str(args.presets),
        "--results-dir",
        str(args.results_dir),
        "--run-dir",
        str(args.run_dir),
    ]
    if args.total_timesteps is not None:
        passthrough += ["--total-timesteps", str(args.total_timesteps)]
    if args.rerun_stale:
        passthrough.append("--rerun-stale")
    out_dir = args.run_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)  # sbatch opens --output before the script runs and creates no folder
    lines = [
        "#!/bin/bash",
        "#SBATCH --job-name=capo-sweep",
        f"#SBATCH --array=0-{len(groups) - 1}",
        "#SBATCH --cpus-per-task=1",
        f'#SBATCH --output="{out_dir}/slurm-%A_%a.out"',
        "#SBATCH --open-mode=append",
        "#SBATCH --requeue",
        "# one array task per group of seeds (one process); a task trains only its seeds whose results are not current,",
        "# and a requeued (preempted) task resumes its process from the checkpoint it left",
        "# groups by index:",
    ]
    lines += [f"#   {i}: {group_name(group)}" for i, group in enumerate(groups)]
    lines += [
        "set -euo pipefail",
        f"mkdir -p {shlex.quote(str(out_dir))}",
        f"cd {shlex.quote(str(ROOT))}",
        shlex.join([sys.executable, str(RUNNER), *passthrough, "--workers", "1"])
        + ' --only-index "$SLURM_ARRAY_TASK_ID"',
    ]
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}: {len(groups)} array tasks; submit with: sbatch {shlex.quote(str(path))}")
