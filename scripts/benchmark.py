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
(--resume) instead of starting it over, and its log says so.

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
"""

import dataclasses
import fcntl
import hashlib
import heapq
import importlib.util
import json
import logging
import os
import shlex
import signal
import statistics
import subprocess
import sys
import threading
import time
import tomllib
import types
import typing
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from code_hash import CODE_HASH_SCHEME, local_modules, tree_sha256  # noqa: E402 (after the path)

ROOT = Path(__file__).resolve().parent.parent
PAPER_ENVS = (
    "CartPole-v1",
    "Acrobot-v1",
    "LunarLander-v3",
    "MountainCarContinuous-v0",
    "LunarLanderContinuous-v3",
    "BipedalWalker-v3",
)
# beyond the paper (the mujoco extra): never in its tables or IQM
MUJOCO_ENVS = ("Hopper-v4", "Walker2d-v4", "HalfCheetah-v4", "InvertedPendulum-v4", "Humanoid-v4", "Pusher-v5")
CONTINUOUS = {"MountainCarContinuous-v0", "LunarLanderContinuous-v3", "BipedalWalker-v3", *MUJOCO_ENVS}
ALGOS = ("capo", "ppo", "a2c")
# Ablation arms (scripts/ablations.sh): CAPO with one switch thrown; each uses CAPO's presets.
ABLATIONS = {
    "capo-adv-only": {"adaptive_clip": False},
    "capo-clip-only": {"adaptive_advantage": False},
    "capo-batch-mean": {"omega_source": "batch-mean"},
    "capo-shuffled": {"omega_source": "shuffled"},
}
# Switches of what PPO and CAPO share (issue 10's sensitivity study), appended to an arm as "+name".
# CleanRL (and the paper's d_t): time limits end episodes
# CleanRL's value loss: clipped, and 0.5 x its vf_coef 0.5
SWITCHES = {
    "term": {"truncation": "terminal"},
    "vclip": {"clip_vloss": True, "vf_coef": 0.25},
    "mbnorm": {"norm_adv_scope": "minibatch"},
}  # CleanRL's advantage normalisation scope
# CleanRL's ppo.py; with [env.ref] of the presets:
SWITCHES["ref"] = {**SWITCHES["term"], **SWITCHES["vclip"], **SWITCHES["mbnorm"]}
# CleanRL's ppo_continuous_action.py (ent_coef 0, normalisation statistics per env that see the final observations)
# PPO at each of the two lambda CAPO mixes (issue 26); not on CAPO arms that fuse two GAEs, where --gae-lambda is unused
SWITCHES |= {"lam85": {"gae_lambda": 0.85}, "lam97": {"gae_lambda": 0.97}}
# [env.ref]: what +ref adds on that environment (CleanRL's continuous PPO differs from ppo.py)
PRESET_TABLES = {
    "all": ("capo", "ppo", "a2c"),
    "ppo_capo": ("capo", "ppo"),
    "ppo": ("ppo",),
    "capo": ("capo",),
    "a2c": ("a2c",),
    "ref": ("capo", "ppo"),
}
SET_BY_RUNNER = {
    "env_id",
    "seed",
    "run_dir",
    "run_name",
    "num_threads",
    "total_timesteps",
    "exp_name",
    "save_model",
    "capture_video",
    "num_seeds",
    "checkpoint_every",
    "resume",
}
# a training process's exit code when one or more of its seeds failed (failed.json) and the others finished
SEED_FAILED = 3
EVAL_EPISODES = 10  # episodes of each run's final, deterministic evaluation
# A run's evaluation env (gymnasium's, one env) is seeded EVAL_SEED_OFFSET + its seed. The scripts' training envs are
# seeded below 2^31 - 2^16 (their env_seeds), so an evaluation episode never starts where a training episode did.
EVAL_SEED_OFFSET = 2**31
RUNNING: set[subprocess.Popen] = set()  # training processes in flight, stopped if the sweep is interrupted
START_LOCK, STOPPING = threading.Lock(), threading.Event()  # after a stop, no worker starts another run


@dataclass
class Args:
    algos: tuple[str, ...] = ALGOS
    """algorithms to run: capo, ppo, a2c, or an ablation arm (capo-adv-only, capo-clip-only, capo-batch-mean, capo-shuffled)"""
    envs: tuple[str, ...] = PAPER_ENVS
    """environments (keys of the presets file)"""
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """seeds of each (algorithm, environment)"""
    workers: int = os.cpu_count() or 1
    """processes at once, each with one torch thread"""
    seeds_per_process: int = 6
    """seeds of one (environment, arm) trained together in one process (--num-seeds); 1: a process per run"""
    presets: Path = ROOT / "scripts" / "presets.toml"
    """the per-environment settings"""
    results_dir: Path | None = None
    """where finished runs are recorded; default benchmark/results (committed), or runs/trial-results under --total-timesteps"""
    run_dir: Path | None = None
    """TensorBoard events, checkpoints and a log per process (not committed); default runs/benchmark, or runs/trial-runs under --total-timesteps"""
    total_timesteps: int | None = None
    """override every preset's budget (for quick trials); None keeps the presets'"""
    checkpoint_every: int | None = None
    """steps between checkpoints of each process; default: the presets' checkpoint_every of the environment; 0: none"""
    rerun_stale: bool = False
    """rerun finished runs whose record differs from what would run now (other settings or script version)"""
    dry_run: bool = False
    """print the commands of the runs still to do, run nothing"""
    slurm: Path | None = None
    """write a SLURM array-job script (one task per process: a group of seeds) to this path instead of running"""
    only_index: int | None = None
    """run only the group of seeds with this index (what a SLURM array task does)"""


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


def parse_arm(arm: str) -> tuple[str, dict]:
    """An arm's base algorithm and the settings its name adds: 'capo-batch-mean+ref' -> ('capo', {...})."""
    head, *switches = arm.split("+")
    if head not in ALGOS and head not in ABLATIONS:
        sys.exit(
            f"error: --algos {arm}{'' if head == arm else ': ' + head} is not one of {', '.join((*ALGOS, *ABLATIONS))}."
        )
    for s in switches:
        if s not in SWITCHES:
            sys.exit(f"error: --algos {arm}: +{s} is not one of {', '.join('+' + k for k in SWITCHES)}.")
    if head == "a2c" and switches:
        sys.exit(f"error: --algos {arm}: the +switches change PPO and CAPO only.")
    if (
        (lam := next((s for s in switches if "gae_lambda" in SWITCHES[s]), None))
        and head in ("capo", *ABLATIONS)
        and head != "capo-clip-only"
    ):
        sys.exit(
            f"error: --algos {arm}: +{lam} sets the single GAE lambda, which {head} does not use (it fuses lambda_s and "
            "lambda_l); it applies to ppo and capo-clip-only."
        )
    settings = dict(ABLATIONS.get(head, {}))
    for s in switches:
        settings.update(SWITCHES[s])
    return ("capo" if head in ABLATIONS else head), settings


def base_algo(algo: str) -> str:
    return parse_arm(algo)[0]


# environment -> whether its actions are continuous, for environments not listed above
ACTION_KINDS: dict[str, bool] = {}


def continuous(env_id: str) -> bool:
    """Whether the environment's actions are a Box: known for the presets' environments, else read off the environment
    (gymnasium makes "module:Env-v0" after importing module). One sentence if it cannot be made."""
    if env_id in CONTINUOUS or env_id in PAPER_ENVS:
        return env_id in CONTINUOUS
    if env_id not in ACTION_KINDS:
        import gymnasium as gym

        try:
            env = gym.make(env_id)
        except Exception as e:  # an unknown id, a module that fails to import, a missing extra: the user's to fix
            sys.exit(f"error: --envs {env_id} cannot be made by gymnasium ({type(e).__name__}: {e}).")
        ACTION_KINDS[env_id] = isinstance(env.action_space, gym.spaces.Box)
        env.close()
    return ACTION_KINDS[env_id]


def script_for(algo: str, env_id: str) -> str:
    base = base_algo(algo)
    return "a2c.py" if base == "a2c" else f"{base}_{'continuous' if continuous(env_id) else 'discrete'}.py"


def preset_values(preset: dict, algo: str, total_timesteps: int | None) -> dict:
    """The settings of one arm on one environment: the budget, all, then ppo_capo + own table (or a2c's), then the
    arm's own (an ablation's switch, the +switches), then for a +ref arm the environment's ref table."""
    base, arm_settings = parse_arm(algo)
    tables = ["all", "a2c"] if base == "a2c" else ["all", "ppo_capo", base]
    values = {"total_timesteps": preset["total_timesteps"] if total_timesteps is None else total_timesteps}
    for table in tables:
        values.update(preset.get(table, {}))
    ref = preset.get("ref", {}) if "ref" in algo.split("+")[1:] else {}
    return {**values, **arm_settings, **ref}


def preset_flags(preset: dict, algo: str, total_timesteps: int | None) -> list[str]:
    """preset_values as command-line flags."""
    flags = []
    for key, value in preset_values(preset, algo, total_timesteps).items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            flags.append(flag if value else "--no-" + flag[2:])
        else:
            flags += [flag, str(value)]
    return flags


def accepts(hint, value) -> bool:
    """Whether a TOML value fits an Args field's type (bool is not an int here; an int is a float)."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return value in typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(accepts(h, value) for h in typing.get_args(hint) if h is not type(None))
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, hint) if isinstance(hint, type) else True


def validate_presets(presets: dict, envs: tuple[str, ...], path: Path) -> None:
    """Every key of every table used is a field of the scripts it reaches, of the right type; one sentence if not."""
    for env_id in envs:
        entry = presets[env_id]
        where = f"{path} [{env_id}]"
        if not isinstance(entry, dict):
            sys.exit(f"error: {where} must be a table, not {type(entry).__name__}.")
        budget = entry.get("total_timesteps")
        if not (isinstance(budget, int) and not isinstance(budget, bool) and budget > 0):
            sys.exit(f"error: {where} needs total_timesteps, a positive integer (got {budget!r}).")
        for key, value in entry.items():
            if key in ("total_timesteps", "budget", "checkpoint_every"):
                if key == "budget" and not isinstance(value, str):
                    sys.exit(f"error: {where} budget must be a string (got {value!r}).")
                if key == "checkpoint_every" and not (
                    isinstance(value, int) and not isinstance(value, bool) and value >= 0
                ):
                    sys.exit(f"error: {where} checkpoint_every must be a number of steps, 0 or more (got {value!r}).")
                continue
            if key not in PRESET_TABLES:
                sys.exit(
                    f"error: {where} has an unknown key {key}; expected total_timesteps, budget, checkpoint_every or the tables {', '.join(PRESET_TABLES)}."
                )
            if not isinstance(value, dict):
                sys.exit(f"error: {where} {key} must be a table ([{env_id}.{key}]), not {type(value).__name__}.")
            for field, v in value.items():
                if field in SET_BY_RUNNER:
                    sys.exit(f"error: {path} [{env_id}.{key}] {field} is set by the runner, not by a presets table.")
                # ordered: the same message every run
                for script in dict.fromkeys(script_for(algo, env_id) for algo in PRESET_TABLES[key]):
                    hints = typing.get_type_hints(load_args_class(script))
                    if field not in hints:
                        sys.exit(
                            f"error: {path} [{env_id}.{key}] {field} is not a setting of {script} (see python {script} --help)."
                        )
                    if not accepts(hints[field], v):
                        sys.exit(
                            f"error: {path} [{env_id}.{key}] {field} = {v!r} does not fit {script}'s --{field.replace('_', '-')} "
                            f"({getattr(hints[field], '__name__', hints[field])})."
                        )


def read_presets(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        sys.exit(f"error: --presets {path} cannot be read: {e}")


def build_grid(args: Args) -> list[Run]:
    """Every run of the sweep. An environment without a presets entry (a user's own, `module:Env-v0` included) runs
    at the scripts' defaults; main() says so, and keeps such runs out of the committed store."""
    presets = read_presets(args.presets)
    for algo in args.algos:
        parse_arm(algo)
    validate_presets(presets, tuple(e for e in args.envs if e in presets), args.presets)
    runs = []
    for env_id in args.envs:
        for algo in args.algos:
            script = script_for(algo, env_id)
            # the script's budget
            preset = presets.get(env_id) or {"total_timesteps": load_args_class(script)().total_timesteps}
            flags = tuple(preset_flags(preset, algo, args.total_timesteps))
            runs += [Run(env_id, algo, seed, script, flags) for seed in args.seeds]
    return runs


def pack(runs: list[Run], size: int) -> list[tuple[Run, ...]]:
    """Runs of one (environment, arm) with consecutive seeds, up to `size` together: what one process trains."""
    arms: dict[tuple[str, str], list[Run]] = {}
    for run in runs:  # in the grid's order of environments and arms
        arms.setdefault((run.env_id, run.algo), []).append(run)
    groups: list[list[Run]] = []
    for arm in arms.values():
        for i, run in enumerate(sorted(arm, key=lambda r: r.seed)):
            if i and len(groups[-1]) < size and groups[-1][-1].seed + 1 == run.seed:
                groups[-1].append(run)
            else:
                groups.append([run])
    return [tuple(g) for g in groups]


def group_name(group: tuple[Run, ...]) -> str:
    first = group[0]
    return first.name if len(group) == 1 else f"{first.name}-{group[-1].seed}"


def checkpoint_every(env_id: str, args: Args) -> int:
    if args.checkpoint_every is not None:
        return args.checkpoint_every
    return read_presets(args.presets).get(env_id, {}).get("checkpoint_every", 0)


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


def checkpoint_step(group: tuple[Run, ...], made: list[dict], args: Args) -> int | None:
    """The step of the group's checkpoint if --resume can continue it: the process that wrote it trained the same
    seeds with the same script and settings (its process.json says so). Any other checkpoint is removed."""
    path, started = args.run_dir / group[0].name / "checkpoint.pt", args.run_dir / group[0].name / "process.json"
    if not path.exists():
        return None
    try:
        recorded = json.loads(started.read_text())
    except (FileNotFoundError, UnicodeDecodeError, json.JSONDecodeError):  # no record of its process: not this group's
        recorded = None
    if recorded == {"seeds": [r.seed for r in group], "made": made}:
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


def result_path(run: Run, results_dir: Path) -> Path:
    return results_dir / run.env_id / run.algo / f"seed{run.seed}.json"


def read_events(event_dir: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    # after a resume it reports the purge_step as a "TensorFlow restart"
    logging.getLogger("tensorboard").setLevel(logging.ERROR)
    acc = EventAccumulator(str(event_dir), size_guidance={"scalars": 0})
    acc.Reload()
    scalars = {tag: acc.Scalars(tag) for tag in acc.Tags()["scalars"]}
    sps = scalars.get("charts/SPS")
    out = {
        "sps": sps[-1].value if sps else None,
        "returns": [[e.step, round(e.value, 3)] for e in scalars.get("charts/episodic_return", [])],
    }
    if "capo/omega_mean" in scalars:
        out["mechanism"] = {
            "columns": ["step", "omega_mean", "omega_std", "eps_mean"],
            "rows": [
                [a.step, round(a.value, 5), round(b.value, 5), round(c.value, 5)]
                for a, b, c in zip(scalars["capo/omega_mean"], scalars["capo/omega_std"], scalars["capo/eps_mean"])
            ],
        }
    return out


ARGS_CLASSES: dict[str, type] = {}


def load_args_class(script: str) -> type:
    """The script's Args dataclass (the module is loaded once per process)."""
    if script not in ARGS_CLASSES:
        import evaluate  # scripts/evaluate.py, beside this file: the one loader of the training scripts

        ARGS_CLASSES[script] = evaluate.load_script(script).Args
    return ARGS_CLASSES[script]


def full_args(run: Run) -> dict:
    """Every argument the script runs with: its defaults overridden by the run's flags."""
    return vars(
        tyro.cli(load_args_class(run.script), args=["--env-id", run.env_id, "--seed", str(run.seed), *run.flags])
    )


def script_sha256(script: str) -> str:
    return hashlib.sha256((ROOT / script).read_bytes()).hexdigest()


# the bytes' SHA-256 (the script's and its local modules') -> the code's: parsed once per version
CODE_HASHES: dict[str, str] = {}


def script_code_sha256(script: str) -> str:
    """SHA-256 of the script's normalised code and that of the local modules it imports (scripts/code_hash.py, scheme
    3): the same for code that differs only in comments, docstrings or the order of its functions, under every Python 3.11+."""
    files = [ROOT / script, *local_modules(ROOT / script).values()]
    key = hashlib.sha256(b"".join(f.read_bytes() for f in files)).hexdigest()
    if key not in CODE_HASHES:
        CODE_HASHES[key] = tree_sha256(ROOT / script)
    return CODE_HASHES[key]


def fingerprint(run: Run) -> dict:
    """What determines a run's result: its script (name and code) and every argument it runs with. The bytes' hash
    is recorded too, for information (scripts/report.py reads it); whether a result is current is the code's."""
    return {
        "script": run.script,
        "script_code_sha256": script_code_sha256(run.script),
        "code_hash_scheme": CODE_HASH_SCHEME,
        "script_sha256": script_sha256(run.script),
        "args": full_args(run),
    }


def staleness(run: Run, path: Path) -> str | None:
    """None when the stored result records exactly what would run now; otherwise why not, in a few words: the settings
    that differ first, then the script."""
    try:
        meta = json.loads(path.read_text())["meta"]
    except (OSError, ValueError, KeyError, TypeError):
        return "unreadable or without a record"
    stored = meta.get("args", {}) if isinstance(meta, dict) else None
    if not isinstance(stored, dict):
        return "unreadable or without a record"
    now, reasons = fingerprint(run), []
    diffs = [f"{k} {stored.get(k)!r} -> {v!r}" for k, v in now["args"].items() if stored.get(k) != v]
    diffs += [f"{k} {stored[k]!r} -> absent" for k in sorted(stored.keys() - now["args"].keys())]
    if diffs:
        reasons.append("settings differ: " + ", ".join(diffs))
    if meta.get("script") != run.script:
        reasons.append(f"made by {meta.get('script')}, not {run.script}")
    elif "script_code_sha256" not in meta:
        reasons.append("records no code hash")
    elif meta.get("code_hash_scheme") not in (2, CODE_HASH_SCHEME):  # scheme 3 of a script alone is its scheme-2 hash
        reasons.append(
            "records the code hash of an older kind, which depends on the Python version "
            "(python scripts/migrate_code_hash.py converts a store without rerunning it)"
        )
    elif meta["script_code_sha256"] != now["script_code_sha256"]:
        reasons.append(
            f"made by another version of {run.script} (its code differs; scripts/rekey.py re-keys the runs "
            "of a version proven to train alike)"
        )
    return "; ".join(reasons) or None


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def execute(group: tuple[Run, ...], args: Args) -> tuple[tuple[Run, ...], dict[Run, str], Path]:
    """Train the group's seeds in one process, evaluate each seed's final policy and write its result file atomically.
    Returns (group, {run: why it failed} for the seeds without a result, log path). A process that exits with
    SEED_FAILED loses only the seeds that wrote failed.json; any other non-zero exit, all of them."""
    log_path = args.run_dir / f"{group_name(group)}.log"
    args.run_dir.mkdir(parents=True, exist_ok=True)
    # before the run: the script and presets that are started are the ones recorded
    made = [fingerprint(run) for run in group]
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
    if code == SEED_FAILED and not failed:
        return group, {run: f"exit {code}, but no seed wrote its failed.json" for run in group}, log_path
    if code not in (0, SEED_FAILED):
        return group, {run: f"exit {code}" for run in group}, log_path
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
                "failed_seeds": sorted(r.seed for r in failed),
            },
            "wall_time_s": round(wall, 1),
            "sps": result.pop("sps"),
            "git_commit": git_commit(),
            "versions": {p: metadata.version(p) for p in ("torch", "gymnasium", "numpy")},
            "python": sys.version.split()[0],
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


def evaluate_model(path: Path, env_seed: int, episodes: int = EVAL_EPISODES, module=None) -> dict:
    """scripts/evaluate.py's evaluation of a saved model: the environment it was trained on, the saved
    observation-normalisation statistics frozen, deterministic actions (argmax / Gaussian mean), one env reset once
    with env_seed; the returns of its first `episodes` episodes. `module`: the script that saved it, if not this
    repository's (scripts/rekey.py evaluates another version's models with that version's script)."""
    import evaluate  # scripts/evaluate.py, beside this file
    import gymnasium as gym
    import numpy as np
    import torch

    torch.set_num_threads(1)  # the runner's own torch: the training processes have the cores
    saved = evaluate.read_header(path)
    module = module or evaluate.load_script(saved["script"])
    envs = module.make_envs(saved["env_id"], 1)
    agent, rms = evaluate.load_agent(path, saved, envs, module)
    space = envs.single_action_space  # Discrete(n, start=s): the policy's action i is the env's s + i
    start = int(space.start) if isinstance(space, gym.spaces.Discrete) else 0
    obs, _ = envs.reset(seed=env_seed)
    returns, episode_return = [], 0.0
    while len(returns) < episodes:  # as evaluate.main
        x = torch.from_numpy(rms.normalize(obs) if rms else obs.astype(np.float32))
        obs, reward, terminated, truncated, _ = envs.step(evaluate.policy_action(agent, x, True).numpy() + start)
        episode_return += float(reward[0])
        if terminated[0] or truncated[0]:
            returns.append(episode_return)
            episode_return = 0.0
    envs.close()
    return {
        "episodes": episodes,
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "returns": returns,
        "deterministic": True,
        "env_seed": env_seed,
    }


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
        shlex.join([sys.executable, str(Path(__file__).resolve()), *passthrough, "--workers", "1"])
        + ' --only-index "$SLURM_ARRAY_TASK_ID"',
    ]
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}: {len(groups)} array tasks; submit with: sbatch {shlex.quote(str(path))}")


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


# --- wall-time estimates --------------------------------------------------------------------------------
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
    the order they are trusted: the store's own results; for an arm with a GAE-lambda switch, which changes a number
    and not the work, the store's results of the arm without it (ppo+lam85+ref runs as fast as ppo+ref); then
    scripts/throughput.py's measurements of its script (train_sps is the whole process's: divided by its seeds)."""
    sources = [("the store", store_speeds(results_dir / env_id / algo))]
    head, *switches = algo.split("+")
    if any("gae_lambda" in SWITCHES[s] for s in switches):
        same_cost = "+".join([head, *(s for s in switches if "gae_lambda" not in SWITCHES[s])])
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


def progress_costs(groups: list[tuple[Run, ...]], args: Args) -> list[float]:
    """Each group's share of the sweep's work for the ETA: its estimated seconds; a group of unknown speed counts its
    steps at the known groups' mean seconds per step (or all count steps, if no speed is known)."""
    steps = [budget(g[0]) * len(g) for g in groups]
    seconds = [s for s, _ in group_seconds(groups, args.results_dir)]
    known = [(s, n) for s, n in zip(seconds, steps) if s is not None]
    per_step = sum(s for s, _ in known) / sum(n for _, n in known) if known else 1.0
    return [s if s is not None else n * per_step for s, n in zip(seconds, steps)]


if __name__ == "__main__":
    main(tyro.cli(Args))
