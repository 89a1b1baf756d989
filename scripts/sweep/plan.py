"""The sweep's plan, for scripts/benchmark.py: the environments, the arms (an algorithm, a CAPO ablation, the
+switches) and the settings each adds, the presets that give each arm its flags on each environment (checked against
the scripts' own settings), and the grid of runs, packed into processes of consecutive seeds."""

from __future__ import annotations

import sys
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path

from sweep.settings import ALGOS, MUJOCO_ENVS, PAPER_ENVS, Args

CONTINUOUS = {"MountainCarContinuous-v0", "LunarLanderContinuous-v3", "BipedalWalker-v3", *MUJOCO_ENVS}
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


ARGS_CLASSES: dict[str, type] = {}


def load_args_class(script: str) -> type:
    """The script's Args dataclass (the module is loaded once per process)."""
    if script not in ARGS_CLASSES:
        from training.loader import load_script  # the one loader of the training scripts

        ARGS_CLASSES[script] = load_script(script).Args
    return ARGS_CLASSES[script]
