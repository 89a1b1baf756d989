"""Import runs made outside the sweep runner (CleanRL's own ppo.py, say) into the results store, so that the report
compares them with ours under the same metric and seeds.

    python scripts/import_runs.py --arm cleanrl-ppo --source "CleanRL ppo.py, gymnasium 0.29.1" --commit fe8d8a0 RUN_DIRS...

Each run folder holds one run's TensorBoard events under CleanRL's scalar names: the episodic returns with their
steps and the SPS come from there, the arguments from its "hyperparameters" text (CleanRL and these scripts write
one). Its env_id and seed name the result file, {results_dir}/{env}/{arm}/seed{k}.json, written atomically and
marked external (the sweep runner's staleness check does not apply to it; the report still refuses to average
imports with different arguments).
"""

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sweep.settings import ROOT  # noqa: E402
from sweep.store import read_events  # noqa: E402


@dataclass
class Args:
    runs: tyro.conf.Positional[tuple[Path, ...]]
    """TensorBoard run folders, one run each"""
    arm: str
    """the arm name the runs are stored under (e.g. cleanrl-ppo)"""
    source: str
    """what made them, in words (program, version, environment)"""
    commit: str = "unknown"
    """the source's commit"""
    results_dir: Path = ROOT / "benchmark" / "results"
    """the results store"""


def value(text: str):
    """A hyperparameter as CleanRL's table writes it ('500000', '0.99', 'True', 'None', 'CartPole-v1')."""
    if text in ("True", "False", "None"):
        return {"True": True, "False": False, "None": None}[text]
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def hyperparameters(run: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"tensors": 0})
    acc.Reload()
    tags = [t for t in acc.Tags().get("tensors", []) if t.startswith("hyperparameters")]
    if not tags:
        sys.exit(f"error: {run} has no hyperparameters text; it was not written by CleanRL or these scripts.")
    text = acc.Tensors(tags[0])[0].tensor_proto.string_val[0].decode()
    # |key|value|, a value may be empty
    rows = [line.split("|")[1:3] for line in text.splitlines()[2:] if line.count("|") >= 3]
    return {k: value(v) for k, v in rows}


def main(args: Args) -> None:
    for run in args.runs:
        if not run.is_dir():
            sys.exit(f"error: {run} is not a run folder.")
        hp = hyperparameters(run)
        for key in ("env_id", "seed", "total_timesteps"):
            if not isinstance(hp.get(key), str if key == "env_id" else int):
                sys.exit(f"error: {run}'s hyperparameters have no valid {key}.")
        result = read_events(run)
        if not result["returns"]:
            sys.exit(f"error: {run} logged no finished episode.")
        sps = result.pop("sps")
        result["meta"] = {
            "env_id": hp["env_id"],
            "algo": args.arm,
            "seed": hp["seed"],
            "args": hp,
            "sps": sps,
            "external": {"source": args.source, "run": run.name},
            "git_commit": args.commit,
            "wall_time_s": round(hp["total_timesteps"] / sps, 1),
        }  # from its last logged SPS
        path = args.results_dir / hp["env_id"] / args.arm / f"seed{hp['seed']}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, separators=(",", ":")))
        os.replace(tmp, path)
        print(f"{run.name} -> {path}")


if __name__ == "__main__":
    main(tyro.cli(Args))
