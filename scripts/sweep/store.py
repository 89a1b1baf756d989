"""The results store's records, for scripts/benchmark.py: where a run's result file lies, what a result holds
besides its record (the scalars of its TensorBoard events, the deterministic evaluation of its final policy), what
made a run (its fingerprint: the script, its code's hash, every argument it runs with), and whether a stored result
is still what would run now (its staleness)."""

import hashlib
import json
import logging
from pathlib import Path

import tyro

from sweep.plan import Run, load_args_class
from sweep.settings import ROOT
from training.code_hash import CODE_HASH_SCHEME, local_modules, tree_sha256

EVAL_EPISODES = 10  # episodes of each run's final, deterministic evaluation
# A run's evaluation env (gymnasium's, one env) is seeded EVAL_SEED_OFFSET + its seed. The scripts' training envs are
# seeded below 2^31 - 2^16 (their env_seeds), so an evaluation episode never starts where a training episode did.
EVAL_SEED_OFFSET = 2**31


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


def evaluate_model(path: Path, env_seed: int, episodes: int = EVAL_EPISODES, module=None) -> dict:
    """scripts/evaluate.py's evaluation of a saved model: the environment it was trained on, the saved
    observation-normalisation statistics frozen, deterministic actions (argmax / Gaussian mean), one env reset once
    with env_seed; the returns of its first `episodes` episodes. `module`: the script that saved it, if not this
    repository's (scripts/rekey.py evaluates another version's models with that version's script)."""
    import gymnasium as gym
    import numpy as np
    import torch

    from training.loader import load_agent, load_script, policy_action, read_header

    torch.set_num_threads(1)  # the runner's own torch: the training processes have the cores
    saved = read_header(path)
    module = module or load_script(saved["script"])
    envs = module.make_envs(saved["env_id"], 1)
    agent, rms = load_agent(path, saved, envs, module)
    space = envs.single_action_space  # Discrete(n, start=s): the policy's action i is the env's s + i
    start = int(space.start) if isinstance(space, gym.spaces.Discrete) else 0
    obs, _ = envs.reset(seed=env_seed)
    returns, episode_return = [], 0.0
    while len(returns) < episodes:  # as evaluate.main
        x = torch.from_numpy(rms.normalize(obs) if rms else obs.astype(np.float32))
        obs, reward, terminated, truncated, _ = envs.step(policy_action(agent, x, True).numpy() + start)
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
    """SHA-256 of the script's normalised code and that of the local modules it imports (training/code_hash.py, scheme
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
