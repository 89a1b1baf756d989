"""Which packing of a sweep gives the most runs per hour here: --seeds-per-process K against --workers W.

    python scripts/packing_speed.py --env Humanoid-v4 --algo capo+ref --packings 1x1 1x2 5x1 5x2 10x1 10x2

For each packing KxW, W processes of K seeds each train at once (the sweep's command for the arm, one torch thread
each), twice: for `short` and for `long` iterations per seed. The difference of the two wall times is the cost of the
extra iterations alone (start-up, tracing and the final save cancel): aggregate steps per second over the W x K
seeds at that point of training, and runs per hour of the preset's budget at that speed. Later iterations can be
slower or faster (Humanoid's episodes lengthen), so only the packings' ratios carry over to whole runs. Packings are
measured in turn, once each; repeat the command to see its noise. A benchmark that prints figures, not a test.
"""

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sweep.plan import parse_arm, preset_flags, preset_values, read_presets, script_for  # noqa: E402
from sweep.settings import ROOT  # noqa: E402


@dataclass
class Args:
    env: str = "Humanoid-v4"
    """environment (a key of the presets file)"""
    algo: str = "capo+ref"
    """the arm, as the sweep names it"""
    packings: tuple[str, ...] = ("1x1", "1x2", "5x1", "5x2", "10x1", "10x2")
    """KxW: K seeds per process, W processes at once"""
    short: int = 2
    """iterations per seed of the short measurement"""
    long: int = 6
    """iterations per seed of the long measurement"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the per-environment settings"""
    json: Path | None = None
    """also write the figures as JSON here"""


def parse_packing(text: str) -> tuple[int, int]:
    k, _, w = text.partition("x")
    if not (k.isdigit() and w.isdigit() and int(k) >= 1 and int(w) >= 1):
        sys.exit(f"error: --packings {text}: expected KxW with two positive integers, e.g. 5x2.")
    return int(k), int(w)


def timed(commands: list[list[str]], logs: Path) -> float:
    """Wall seconds until every command, started together, has finished; if one fails, the others are stopped and
    one sentence says which failed and how its log ends."""
    start = time.perf_counter()
    files = [open(logs / f"{i}.log", "w") for i in range(len(commands))]  # a pipe could fill and stall a child
    procs = [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=f) for c, f in zip(commands, files)]
    try:
        for i, p in enumerate(procs):
            if p.wait() != 0:
                last = (logs / f"{i}.log").read_text().strip().splitlines()[-1:] or ["(nothing)"]
                sys.exit(
                    f"error: {Path(commands[i][1]).name} exited with code {p.returncode}; its last line: {last[0]}"
                )
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in files:
            f.close()
    return time.perf_counter() - start


def main(args: Args) -> list[dict]:
    presets = read_presets(args.presets)
    if args.env not in presets:
        sys.exit(f"error: --env {args.env} has no entry in {args.presets}.")
    parse_arm(args.algo)
    if not 1 <= args.short < args.long:
        sys.exit(f"error: --short {args.short} must be at least 1 and below --long {args.long}.")
    values, flags = preset_values(presets[args.env], args.algo, None), preset_flags(presets[args.env], args.algo, None)
    i = flags.index("--total-timesteps")
    del flags[i : i + 2]
    budget, batch = values["total_timesteps"], values.get("num_envs", 1) * values.get("num_steps", 2048)
    script = ROOT / script_for(args.algo, args.env)
    rows = []
    for k, w in [parse_packing(p) for p in args.packings]:  # every packing checked before any is measured
        walls = {}
        with tempfile.TemporaryDirectory() as tmp:
            for n in (args.short, args.long):
                walls[n] = timed(
                    [
                        [sys.executable, str(script), "--env-id", args.env, *flags, "--total-timesteps", str(n * batch)]
                        + ["--seed", str(1 + i * k), "--num-seeds", str(k), "--num-threads", "1"]
                        + ["--run-dir", tmp, "--run-name", f"p{n}_{i}_{{seed}}"]
                        for i in range(w)
                    ],
                    Path(tmp),
                )
        if walls[args.long] <= walls[args.short]:
            sys.exit(
                f"error: {k}x{w}: {args.long} iterations took no longer than {args.short} ({walls[args.long]:.1f} s "
                f"against {walls[args.short]:.1f} s): the machine's noise is larger than the work; raise --long."
            )
        sps = k * w * (args.long - args.short) * batch / (walls[args.long] - walls[args.short])
        rows.append(
            dict(
                env=args.env,
                algo=args.algo,
                seeds_per_process=k,
                workers=w,
                wall_short_s=round(walls[args.short], 1),
                wall_long_s=round(walls[args.long], 1),
                aggregate_sps=round(sps),
                runs_per_hour=round(3600 * sps / budget, 2),
            )
        )
        r = rows[-1]
        print(
            f"{args.env} {args.algo} K={k} W={w}: {r['aggregate_sps']} steps/s over {k * w} seeds, "
            f"{r['runs_per_hour']} runs of {budget} steps per hour (walls {r['wall_short_s']} s, {r['wall_long_s']} s)",
            flush=True,
        )
    best = max(rows, key=lambda r: r["runs_per_hour"])
    print(f"fastest: --seeds-per-process {best['seeds_per_process']} --workers {best['workers']}")
    if args.json:
        args.json.write_text(json.dumps(dict(iterations=[args.short, args.long], rows=rows), indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
