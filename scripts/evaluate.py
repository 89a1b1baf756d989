"""Evaluate a model saved by any of the five scripts (`--save-model`), and optionally record it.

    python scripts/evaluate.py --model runs/CartPole-v1__capo_discrete__1__1765000000/capo_discrete.pt
    python scripts/evaluate.py --model PATH --episodes 20 --no-deterministic --capture-video

Rebuilds the environment the model was trained on (recorded in the file) with the saved observation-normalisation
statistics frozen, runs the episodes (deterministic: argmax / Gaussian mean; --no-deterministic samples), prints
mean ± std of return and length, and writes them to PATH with the suffix .eval.json.
"""

import importlib.util
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ("capo_discrete.py", "capo_continuous.py", "ppo_discrete.py", "ppo_continuous.py", "a2c.py")
# the action spaces each script takes
ACTIONS = {
    "capo_discrete.py": (gym.spaces.Discrete,),
    "ppo_discrete.py": (gym.spaces.Discrete,),
    "capo_continuous.py": (gym.spaces.Box,),
    "ppo_continuous.py": (gym.spaces.Box,),
    "a2c.py": (gym.spaces.Discrete, gym.spaces.Box),
}


@dataclass
class Args:
    model: Path
    """a .pt file written by --save-model"""
    episodes: int = 10
    """number of episodes to run"""
    deterministic: bool = True
    """act by the argmax / Gaussian mean; --no-deterministic samples from the policy"""
    capture_video: bool = False
    """record the episodes to {video_dir}"""
    video_dir: Path | None = None
    """where videos go; default videos/eval__{model file stem}"""
    seed: int = 0
    """seed of the evaluation environment and of the sampled actions"""
    env_id: str | None = None
    """evaluate on another environment than the one recorded in the model (it must have the same spaces)"""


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


def main(args: Args) -> dict:
    if args.episodes < 1:
        sys.exit(f"error: --episodes must be at least 1 (got {args.episodes}).")
    saved = read_header(args.model)
    module = load_script(saved["script"])
    env_id = module.resolve_env_id(args.env_id) if args.env_id else saved["env_id"]
    video_dir = args.video_dir or Path("videos") / f"eval__{args.model.stem}"
    envs = module.make_envs(env_id, 1, str(video_dir) if args.capture_video else None, actions=ACTIONS[saved["script"]])
    agent, rms = load_agent(args.model, saved, envs, module)
    torch.manual_seed(args.seed)

    space = envs.single_action_space  # Discrete(n, start=s): the policy's action i is the env's s + i
    start = int(space.start) if isinstance(space, gym.spaces.Discrete) else 0
    obs, _ = envs.reset(seed=args.seed)
    returns, lengths, ep_return, ep_length = [], [], 0.0, 0
    while len(returns) < args.episodes:
        x = torch.from_numpy(rms.normalize(obs) if rms else obs.astype(np.float32))
        obs, reward, terminated, truncated, _ = envs.step(policy_action(agent, x, args.deterministic).numpy() + start)
        ep_return, ep_length = ep_return + float(reward[0]), ep_length + 1
        if terminated[0] or truncated[0]:
            returns.append(ep_return)
            lengths.append(ep_length)
            ep_return, ep_length = 0.0, 0
    envs.close()

    result = {
        "model": str(args.model),
        "env_id": env_id,
        "script": saved["script"],
        "episodes": args.episodes,
        "deterministic": args.deterministic,
        "seed": args.seed,
        "returns": returns,
        "lengths": lengths,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "std_length": float(np.std(lengths)),
    }
    print(
        f"{env_id}: return {result['mean_return']:.2f} ± {result['std_return']:.2f}, "
        f"length {result['mean_length']:.1f} ± {result['std_length']:.1f} over {args.episodes} episodes "
        f"({'deterministic' if args.deterministic else 'stochastic'})"
    )
    out = args.model.with_suffix(".eval.json")
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
