"""The results store as the report reads it: the paper's own numbers and the grid's constants, each run's record checked
as it is read, its cells, and which runs are stale (scripts/benchmark.py's `staleness`)."""

import json
import re
import sys
from pathlib import Path

from sweep.settings import MUJOCO_ENVS, PAPER_ENVS  # the runner's: one list of each

# The paper's numbers (CAPO_SPEC.md, signs restored): Table 2 final-stage mean and std over its 6 seeds; Tables 3-4
# thresholds and steps.
PAPER_SEEDS = 6


PAPER_TABLE2 = {
    "CartPole-v1": {"capo": (394.58, 4.90), "ppo": (371.73, 13.79), "a2c": (45.93, 6.29)},
    "Acrobot-v1": {"capo": (-81.51, 1.35), "ppo": (-94.77, 3.55), "a2c": (-250.27, 192.86)},
    "LunarLander-v3": {"capo": (83.79, 19.99), "ppo": (130.04, 30.02), "a2c": (-23.79, 11.47)},
    "MountainCarContinuous-v0": {"capo": (81.87, 2.03), "ppo": (83.11, 1.90), "a2c": (18.24, 58.19)},
    "LunarLanderContinuous-v3": {"capo": (88.26, 14.45), "ppo": (78.56, 29.05), "a2c": (-87.49, 25.12)},
    "BipedalWalker-v3": {"capo": (289.55, 12.71), "ppo": (224.97, 37.18), "a2c": (35.07, 78.56)},
}


THRESHOLDS = {
    "CartPole-v1": 380,
    "Acrobot-v1": -100,
    "LunarLander-v3": 100,
    "MountainCarContinuous-v0": 80,
    "LunarLanderContinuous-v3": 50,
    "BipedalWalker-v3": 200,
}


PAPER_STEPS = {
    "CartPole-v1": {"capo": 63e3, "ppo": 72e3},
    "Acrobot-v1": {"capo": 58e3, "ppo": 99e3},
    "LunarLander-v3": {"capo": 451e3, "ppo": 121e3},
    "MountainCarContinuous-v0": {"capo": 27e3, "ppo": 21e3},
    "LunarLanderContinuous-v3": {"capo": 27e3, "ppo": 65e3},
    "BipedalWalker-v3": {"capo": 714e3, "ppo": 1524e3},
}


# RL Zoo's PPO, for comparison with the deterministic evaluation: DLR-RM/rl-baselines3-zoo benchmark.md (one trained
# agent each, deterministic policy, evaluated over ~150k steps), on the -v2 environments, each at its own budget.
RL_ZOO_PPO = {
    "LunarLander-v3": ("LunarLander-v2", 242.119, 31.823, "1M"),
    "LunarLanderContinuous-v3": ("LunarLanderContinuous-v2", 270.863, 32.072, "1M"),
    "BipedalWalker-v3": ("BipedalWalker-v3", 213.299, 129.490, "5M"),
}


# Beyond the paper (issue 25): MuJoCo locomotion under the reference PPO only, never in the paper's tables or its IQM.
BEYOND_ENVS = MUJOCO_ENVS


BEYOND_ARMS = ("ppo+ref", "capo+ref")
# issue 33: HalfCheetah-v4, the MuJoCo cell whose CAPO - PPO excluded 0 at 10 seeds, at 20 seeds (its batch-mean control
# too) and CAPO's halves at 10
BEYOND_SEEDS = {"HalfCheetah-v4": 20, "Humanoid-v4": 20}
# Cells whose seeds 11-20 were added after seeds 1-10 showed CAPO - PPO beyond noise, and how that was decided
EXTENDED_AFTER_LOOK = {
    "HalfCheetah-v4": "added after the hit, decided then",
    "Humanoid-v4": "added after the hit, planned before any of them ran, to be reported whatever they give",
}
BEYOND_ABLATIONS = {
    "HalfCheetah-v4": ("capo-adv-only+ref", "capo-clip-only+ref", "capo-shuffled+ref"),
    "Humanoid-v4": ("capo-adv-only+ref", "capo-clip-only+ref"),
}


# The two settings of the verdict: CAPO and PPO at the paper's literal settings, and both under the reference PPO.
SETTINGS = {"": "paper's settings", "+ref": "reference PPO"}


IN_SETTING = {"": "at the paper's settings", "+ref": "under the reference PPO"}


GRID_EXTRAS_ENV = "CartPole-v1"  # where the grid also reruns the sensitivity and ablation arms already in the store


FOLLOW_UPS = (  # issue 26 (why CAPO loses), seeds 1-10: LunarLander-v3's halves of CAPO under the reference PPO,
    # Acrobot-v1's ablations, PPO at CAPO's own two lambda on the paper's environments other than BipedalWalker-v3
    [("LunarLander-v3", f"{a}+ref") for a in ("capo-adv-only", "capo-clip-only", "capo-shuffled")]
    + [("Acrobot-v1", a) for a in ("capo-adv-only", "capo-clip-only", "capo-batch-mean", "capo-shuffled")]
    + [
        (e, a)
        for e in PAPER_ENVS
        if e != "BipedalWalker-v3"
        for a in ("ppo+lam85", "ppo+lam97", "ppo+lam85+ref", "ppo+lam97+ref")
    ]
)


REQUIRED = {"returns": list, "meta": dict}


REQUIRED_META = {"args": dict, "wall_time_s": (int, float), "sps": (int, float), "git_commit": str}


REQUIRED_EVALUATION = {"episodes": int, "mean": (int, float), "std": (int, float), "returns": list, "env_seed": int}


def read_result(path: Path) -> dict:
    """A result file, or one sentence on what is wrong with it."""
    try:
        r = json.loads(path.read_text())
    except json.JSONDecodeError:
        sys.exit(f"error: {path} is not valid JSON; delete it and rerun that run.")
    for fields, where in ((REQUIRED, r), (REQUIRED_META, r.get("meta") if isinstance(r, dict) else None)):
        for field, kind in fields.items():
            if not isinstance(where, dict) or not isinstance(where.get(field), kind):
                sys.exit(
                    f"error: {path} has no valid {'meta.' if fields is REQUIRED_META else ''}{field}; it was not written by "
                    "scripts/benchmark.py or scripts/import_runs.py; delete it and rerun that run."
                )
    if not isinstance(r["meta"]["args"].get("total_timesteps"), int):
        sys.exit(f"error: {path} has no valid meta.args.total_timesteps; delete it and rerun that run.")
    if "evaluation" in r:
        e = r["evaluation"]
        if not (
            isinstance(e, dict)
            and all(isinstance(e.get(k), kind) for k, kind in REQUIRED_EVALUATION.items())
            and e["deterministic"] is True
            and e["episodes"] == len(e["returns"]) > 0
        ):
            sys.exit(
                f"error: {path} has an evaluation that is not a deterministic one of {{episodes, mean, std, returns, "
                "env_seed}; delete it and rerun that run."
            )
    return r


def scan_store(results_dir: Path, envs: tuple[str, ...]) -> dict[tuple[str, str], list[int]]:
    """(environment, arm) -> the seeds with a result file, for every arm folder in the store."""
    cells = {}
    for env_id in envs:
        for arm_dir in sorted(p for p in (results_dir / env_id).glob("*") if p.is_dir()):
            seeds = sorted(int(m[1]) for p in arm_dir.iterdir() if (m := re.fullmatch(r"seed(\d+)\.json", p.name)))
            if seeds:
                cells[env_id, arm_dir.name] = seeds
    return cells


def settings_key(r: dict) -> str:
    """What must be equal across the seeds of one cell: the script (or the imported source) and every argument but the
    seed. A run made by another version of the script is named stale instead (stale_runs)."""
    m = r["meta"]
    return json.dumps(
        [m.get("script"), (m.get("external") or {}).get("source"), {k: v for k, v in m["args"].items() if k != "seed"}],
        sort_keys=True,
    )


def check_cells(runs: dict) -> None:
    """Refuse to average seeds made under different settings in one cell."""
    cells = {}
    for (env_id, algo, seed), r in runs.items():
        cells.setdefault((env_id, algo), {}).setdefault(settings_key(r), []).append(seed)
    for (env_id, algo), groups in cells.items():
        if len(groups) > 1:
            seeds = "; ".join(", ".join(map(str, sorted(s))) for s in groups.values())
            sys.exit(
                f"error: {env_id} / {algo} mixes runs made with different settings or script versions (seeds {seeds}); "
                "rerun the stale ones (python scripts/benchmark.py ... --rerun-stale) before reporting."
            )


def current_first(runs: dict, stale: dict) -> dict:
    """A cell with current runs averages those only (its stale seeds are named, not averaged: a sweep half way
    through); a cell whose every run is stale is reported as it was made, its seeds named stale, unless its runs
    were made under different settings: then it is not averaged at all (its seeds are still listed as stale)."""
    current = {(e, a) for (e, a, seed) in runs if seed not in stale.get((e, a), {})}
    keys = {}
    for (e, a, _), r in runs.items():
        keys.setdefault((e, a), set()).add(settings_key(r))
    return {
        (e, a, seed): r
        for (e, a, seed), r in runs.items()
        if seed not in stale.get((e, a), {}) or ((e, a) not in current and len(keys[e, a]) == 1)
    }


def stale_runs(runs: dict, presets: Path, results_dir: Path) -> dict[tuple[str, str], dict[int, str]]:
    """(environment, arm) -> {seed: why} for the runs whose record differs from what scripts/benchmark.py would run
    now at the run's own budget (sweep.store.staleness). Imported runs (meta.external) are not the runner's."""
    from sweep.plan import build_grid
    from sweep.settings import Args as SweepArgs
    from sweep.store import staleness

    out, grids = {}, {}
    for (env_id, algo, seed), r in sorted(runs.items()):
        m = r["meta"]
        if "external" in m:
            continue
        key = (env_id, algo, m["args"]["total_timesteps"])
        if key not in grids:
            try:
                grids[key] = {
                    run.seed: run
                    for run in build_grid(
                        SweepArgs(
                            algos=(algo,),
                            envs=(env_id,),
                            seeds=tuple(s for e, a, s in runs if (e, a) == (env_id, algo)),
                            presets=presets,
                            total_timesteps=key[2],
                        )
                    )
                }
            except SystemExit:  # the arm or environment is no longer in the presets: every such run is stale
                grids[key] = {}
        run = grids[key].get(seed)
        why = staleness(run, results_dir / env_id / algo / f"seed{seed}.json") if run else "no longer in the presets"
        if why:
            out.setdefault((env_id, algo), {})[seed] = why
    return out


def grid_seeds(env_id: str, arm: str) -> tuple[int, ...]:
    """Issue 17's grid: seeds 1-10 of every arm, except on BipedalWalker-v3: 1-6, and 1-10 for capo and ppo."""
    return tuple(range(1, 7)) if env_id == "BipedalWalker-v3" and arm not in ("capo", "ppo") else tuple(range(1, 11))
