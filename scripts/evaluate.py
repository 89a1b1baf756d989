"""Evaluate a model saved by any of the five scripts (`--save-model`), and optionally record it.

    python scripts/evaluate.py --model runs/CartPole-v1__capo_discrete__1__1765000000/capo_discrete.pt
    python scripts/evaluate.py --model PATH --episodes 20 --no-deterministic --capture-video

Rebuilds the environment the model was trained on (recorded in the file) with the saved observation-normalisation
statistics frozen, runs the episodes (deterministic: argmax / Gaussian mean; --no-deterministic samples), prints
mean ± std of return and length, and writes them to PATH with the suffix .eval.json.
"""

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training.loader import load_agent, load_script, policy_action, read_header  # noqa: E402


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


def main(args: Args) -> dict:
    if args.episodes < 1:
        sys.exit(f"error: --episodes must be at least 1 (got {args.episodes}).")
    saved = read_header(args.model)
    module = load_script(saved["script"])
    env_id = module.resolve_env_id(args.env_id) if args.env_id else saved["env_id"]
    video_dir = args.video_dir or Path("videos") / f"eval__{args.model.stem}"
    envs = module.make_envs(env_id, 1, str(video_dir) if args.capture_video else None, actions=module.ACTIONS)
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
