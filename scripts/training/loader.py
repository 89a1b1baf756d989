"""The training scripts as the tools load them: a script as a module, a saved model and its frozen statistics, the
policy's action. One loader for scripts/evaluate.py, the sweep (each run's Args and final evaluation), the ω study
and the proofs."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ("capo_discrete.py", "capo_continuous.py", "ppo_discrete.py", "ppo_continuous.py", "a2c.py")


def load_script(script: str | Path):
    """A training script as a module: one of SCRIPTS by name, or any version's by path. The script's own folder goes
    first on sys.path, so that it imports the machinery.py beside it (one version of the scripts per process)."""
    path = Path(script) if Path(script).is_absolute() else ROOT / script
    machinery = sys.modules.get("machinery")
    if machinery is not None and Path(machinery.__file__).parent != path.parent:
        raise RuntimeError(f"{path} needs the machinery.py beside it; this process has imported {machinery.__file__}.")
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_agent(path: Path, saved: dict, envs, module):
    """The saved agent and frozen observation statistics, built for envs' spaces; one sentence if they do not fit."""
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    space = envs.single_action_space
    discrete = space.shape == ()
    n = int(space.n) if discrete else int(np.prod(space.shape))
    cls = getattr(module, "Agent", None) or (module.DiscreteAgent if discrete else module.ContinuousAgent)
    agent = cls(obs_dim, n)
    try:
        agent.load_state_dict(saved["model"])
    except (RuntimeError, KeyError):
        sys.exit(
            f"error: --model {path} does not match the environment's spaces (observations {obs_dim}, actions {n})."
        )
    rms = None
    if saved["obs_rms"] is not None:
        # the one beside the script
        stats = getattr(module, "RunningMeanStd", None) or importlib.import_module("machinery").RunningMeanStd
        rms = stats(envs.single_observation_space.shape)
        rms.mean, rms.var, rms.count = (
            saved["obs_rms"]["mean"].numpy(),
            saved["obs_rms"]["var"].numpy(),
            saved["obs_rms"]["count"],
        )
        if rms.mean.shape != envs.single_observation_space.shape:
            sys.exit(
                f"error: --model {path} has observation statistics of shape {rms.mean.shape}, the environment {envs.single_observation_space.shape}."
            )
    return agent.eval(), rms


def policy_action(agent, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
    with torch.no_grad():
        if not deterministic:
            return agent.act(obs)[0]
        return agent.actor_mean(obs) if hasattr(agent, "actor_mean") else agent.actor(obs).argmax(-1)


def read_header(path: Path) -> dict:
    """The saved file's dictionary, or one sentence on why it is not a model of these scripts."""
    if not path.is_file():
        sys.exit(f"error: --model {path} does not exist.")
    try:
        saved = torch.load(path, weights_only=True)
    except Exception:
        sys.exit(f"error: --model {path} is not a model file (torch.load with weights_only=True cannot read it).")
    if (
        not isinstance(saved, dict)
        or not {"model", "args", "env_id", "obs_rms", "script"} <= saved.keys()
        or saved["script"] not in SCRIPTS
    ):
        sys.exit(f"error: --model {path} was not saved by one of {', '.join(SCRIPTS)} (--save-model).")
    return saved
