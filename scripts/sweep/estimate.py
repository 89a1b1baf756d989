"""The sweep's wall-time estimate, for scripts/benchmark.py (--dry-run prints it, a live sweep's ETA weighs its
processes by it): each process's training time from the speeds measured before (the store's own runs, then
scripts/throughput.py's measurements), scaled to its number of seeds by the measured packing gains, and when the last
process ends on --workers slots."""

from __future__ import annotations

import heapq
import json
import statistics
from pathlib import Path

from sweep.plan import ABLATIONS, SWITCHES, Run, script_for
from sweep.settings import ROOT, Args


def budget(run: Run) -> int:
    return int(run.flags[run.flags.index("--total-timesteps") + 1])  # preset_flags always gives it


def store_speeds(cell: Path) -> dict[int, float]:
    """k -> the mean per-seed steps per second of a store cell's runs that shared a process with k seeds (meta.sps is
    each seed's; meta.process.seeds says how many shared its process; imported runs are not counted)."""
    store: dict[int, list[float]] = {}
    for path in sorted(cell.glob("seed*.json")):
        try:
            meta = json.loads(path.read_text())["meta"]
            sps, k = float(meta["sps"]), len((meta.get("process") or {}).get("seeds") or [None])
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
        if sps > 0 and "external" not in meta:
            store.setdefault(k, []).append(sps)
    return {k: sum(v) / len(v) for k, v in store.items()}


def measured_speeds(
    env_id: str, algo: str, results_dir: Path, throughput_dir: Path
) -> list[tuple[str, dict[int, float]]]:
    """Per-seed steps per second of (env_id, algo) by the number of seeds that shared a process, from each source in
    the order they are trusted: the store's own results; for an arm whose name changes a number and not the work (a
    GAE-lambda switch, a CAPO ablation), the store's results of the arm without it (ppo+lam85+ref runs as fast as
    ppo+ref, capo-batch-mean+ref as capo+ref); then scripts/throughput.py's measurements of its script (train_sps is
    the whole process's: divided by its seeds)."""
    sources = [("the store", store_speeds(results_dir / env_id / algo))]
    head, *switches = algo.split("+")
    same_cost = "+".join(
        ["capo" if head in ABLATIONS else head, *(s for s in switches if "gae_lambda" not in SWITCHES[s])]
    )
    if same_cost != algo:
        sources.append((f"the store's {same_cost}", store_speeds(results_dir / env_id / same_cost)))
    script = script_for(algo, env_id)
    for name in ("throughput_seeds.json", "throughput_mujoco.json", "throughput.json"):
        try:
            rows = [
                r
                for r in json.loads((throughput_dir / name).read_text())
                if (r.get("env"), r.get("script"), r.get("backend")) == (env_id, script, "gymnasium")
                and r.get("train_sps", 0) > 0
            ]
        except (OSError, ValueError, AttributeError, TypeError):  # absent or not throughput.py's: no speeds from it
            rows = []
        sources.append(
            (
                f"{throughput_dir.name}/{name}",
                {r.get("num_seeds", 1): r["train_sps"] / r.get("num_seeds", 1) for r in rows},
            )
        )
    return sources


def packing_gains(throughput_dir: Path) -> dict[int, float]:
    """k -> a process of k seeds' total speed over one seed's alone (scripts/throughput.py --num-seeds 1 k, which writes
    `over_one_seed`), the median over every environment and script measured at k; {1: 1.0} at least."""
    try:
        rows = json.loads((throughput_dir / "throughput_seeds.json").read_text())
        ratios = [(int(r["num_seeds"]), float(r["over_one_seed"])) for r in rows if r.get("over_one_seed")]
    except (OSError, ValueError, AttributeError, TypeError, KeyError):
        ratios = []
    gains = {1: 1.0}
    for k in sorted({k for k, _ in ratios}):
        gains[k] = statistics.median(g for n, g in ratios if n == k)
    return gains


def per_seed_factor(k: int, gains: dict[int, float]) -> float:
    """One seed's speed in a process of k seeds over its speed alone: the total gain, interpolated linearly in k
    between the measured sizes (held beyond the largest), shared by k seeds."""
    below, above = max(n for n in gains if n <= k), min((n for n in gains if n >= k), default=max(gains))
    if above <= below:
        return gains[below] / k
    return (gains[below] + (gains[above] - gains[below]) * (k - below) / (above - below)) / k


def seed_speed(
    sources: list[tuple[str, dict[int, float]]], k: int, gains: dict[int, float] | None = None
) -> tuple[float | None, str | None]:
    """The per-seed speed of a process of k seeds and, unless the store measured it at k, where it comes from: a
    measurement at k from the first source that has one, else the one at the nearest k measured, scaled from its
    size to k by the measured packing gains (per_seed_factor)."""
    for name, speeds in sources:
        if k in speeds:
            return speeds[k], None if name == "the store" else name
    gains = gains or {1: 1.0}
    for name, speeds in sources:
        if speeds:
            near = min(speeds, key=lambda n: (abs(n - k), n))
            scale = per_seed_factor(k, gains) / per_seed_factor(near, gains)
            return speeds[near] * scale, f"{name} at {near} seed(s) per process, x {scale:.2f} for {k}"
    return None, "unknown"


def group_seconds(
    groups: list[tuple[Run, ...]], results_dir: Path, throughput_dir: Path = ROOT / "benchmark"
) -> list[tuple[float | None, str | None]]:
    """Each group's estimated training time (its budget at the per-seed speed of a process of its size) and the
    fallback its speed comes from (None: measured in the store at that size; "unknown": no speed, no estimate)."""
    sources, out, gains = {}, [], packing_gains(throughput_dir)
    for group in groups:
        key = (group[0].env_id, group[0].algo)
        if key not in sources:
            sources[key] = measured_speeds(*key, results_dir, throughput_dir)
        sps, fallback = seed_speed(sources[key], len(group), gains)
        out.append((budget(group[0]) / sps if sps else None, fallback))
    return out


def makespan(seconds: list[float], workers: int) -> float:
    """When the last of these processes ends if each, in this order, starts on the first of `workers` slots to free
    up (what the sweep's pool does): a process is not split across slots, so 3 equal ones on 2 slots take 2 lengths."""
    slots = [0.0] * workers
    for s in seconds:
        heapq.heapreplace(slots, slots[0] + s)
    return max(slots)


def wall_estimate(
    groups: list[tuple[Run, ...]], results_dir: Path, workers: int, throughput_dir: Path = ROOT / "benchmark"
) -> dict:
    """The groups' estimated wall time at `workers` processes at once, in the sweep's order: {"total": s, "envs":
    {env: s, each environment's groups run alone}, "fallbacks": [(group, source)], "unknown": [groups]}, seconds of
    the groups with a speed only."""
    out, known = {"total": 0.0, "envs": {}, "fallbacks": [], "unknown": []}, []
    for group, (seconds, fallback) in zip(groups, group_seconds(groups, results_dir, throughput_dir)):
        if seconds is None:
            out["unknown"].append(group)
            continue
        known.append((group[0].env_id, seconds))
        if fallback:
            out["fallbacks"].append((group, fallback))
    out["total"] = makespan([s for _, s in known], workers)
    for env_id in dict.fromkeys(e for e, _ in known):
        out["envs"][env_id] = makespan([s for e, s in known if e == env_id], workers)
    return out


def duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes} min" if minutes < 60 else f"{minutes // 60} h {minutes % 60} min"


def print_estimate(groups: list[tuple[Run, ...]], args: Args) -> None:
    est = wall_estimate(groups, args.results_dir, args.workers)
    parts = [
        f"{env} {duration(est['envs'][env]) if env in est['envs'] else 'unknown'}"
        for env in dict.fromkeys(g[0].env_id for g in groups)
    ]
    print(
        f"estimated wall time at --workers {args.workers}: {duration(est['total'])}"
        f"{' for the runs of known speed' if est['unknown'] else ''} ({', '.join(parts)})"
    )
    notes: dict[tuple, int] = {}  # one line per (environment, arm, seeds per process, source), not per group
    for group, source in [*est["fallbacks"], *((g, None) for g in est["unknown"])]:
        key = (group[0].env_id, group[0].algo, len(group), source)
        notes[key] = notes.get(key, 0) + len(group)
    for (env_id, algo, k, source), runs in notes.items():
        what = f"estimated from {source} (fallback)" if source else "unknown: no measured speed, not in the estimate"
        print(f"  {env_id} {algo}, {runs} run(s) at {k} seed(s) per process: {what}")


def progress_costs(groups: list[tuple[Run, ...]], args: Args) -> list[float]:
    """Each group's share of the sweep's work for the ETA: its estimated seconds; a group of unknown speed counts its
    steps at the known groups' mean seconds per step (or all count steps, if no speed is known)."""
    steps = [budget(g[0]) * len(g) for g in groups]
    seconds = [s for s, _ in group_seconds(groups, args.results_dir)]
    known = [(s, n) for s, n in zip(seconds, steps) if s is not None]
    per_step = sum(s for s, _ in known) / sum(n for _, n in known) if known else 1.0
    return [s if s is not None else n * per_step for s, n in zip(seconds, steps)]
