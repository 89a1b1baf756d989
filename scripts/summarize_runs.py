"""Summarise TensorBoard runs: the final-stage return (the paper's metric) and the speed of each run.

    python scripts/summarize_runs.py runs/CartPole-v1__capo_discrete__1__* runs/CartPole-v1__ppo_discrete__1__*

Final-stage return: the mean episodic return of the episodes that ended in the last 30% of the run's steps.
--scalars adds, per run, the mean of other logged scalars over the same final stage, for example
    python scripts/summarize_runs.py runs/benchmark/CartPole-v1__ppo__seed* --scalars losses/grad_norm losses/value_loss
"""

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from reporting.stats import final_stage_return


@dataclass
class Args:
    runs: tyro.conf.Positional[tuple[Path, ...]]
    """run folders (each holding one run's TensorBoard event file)"""
    final_fraction: float = 0.3
    """the share of training at the end over which returns are averaged"""
    scalars: tuple[str, ...] = ()
    """other scalars to average over the final stage (e.g. losses/grad_norm)"""


def main(args: Args) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    print(
        f"{'run':60s} {'steps':>9s} {'episodes':>8s} {'final-stage return':>18s} {'SPS':>6s}"
        + "".join(f" {s:>20s}" for s in args.scalars)
    )
    for run in args.runs:
        if not run.is_dir():
            sys.exit(f"error: {run} is not a run folder.")
        acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
        acc.Reload()
        if "charts/episodic_return" not in acc.Tags()["scalars"]:
            print(f"{run.name:60s} no finished episode logged")
            continue
        episodes = acc.Scalars("charts/episodic_return")
        steps, returns = np.array([e.step for e in episodes]), np.array([e.value for e in episodes])
        sps = acc.Scalars("charts/SPS")
        total = sps[-1].step
        extra = ""
        for tag in args.scalars:
            if tag not in acc.Tags()["scalars"]:
                sys.exit(f"error: {run} has no scalar {tag} (--scalars).")
            late = [e.value for e in acc.Scalars(tag) if e.step > (1 - args.final_fraction) * total]
            extra += f" {np.mean(late) if late else float('nan'):20.4g}"
        print(
            f"{run.name:60s} {total:9d} {len(returns):8d} {final_stage_return(steps, returns, total, args.final_fraction):18.2f} {sps[-1].value:6.0f}"
            + extra
        )


if __name__ == "__main__":
    main(tyro.cli(Args))
