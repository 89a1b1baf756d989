"""Compare a rerun's results store with ours, cell by cell: does the rerun reproduce what we stored?

    python scripts/compare_stores.py --theirs runs/my-rerun            # against the committed benchmark/results
    python scripts/compare_stores.py --theirs A --ours B --envs CartPole-v1 --json cmp.json
    python scripts/compare_stores.py --theirs runs/seeds-1-3 --shared-seeds   # only the seeds both stores hold

A cell is one (environment, arm) that both stores hold. Its score per seed is scripts/report.py's final-stage return.
Per cell: the mean of each store, Welch's 95% interval of theirs - ours with n of each, how many seeds are identical
bit for bit (the same returns at the same steps), and whether the interval excludes 0 ("differs beyond noise").
Each cell is tested at 5%, so among M cells that truly agree about 0.05 x M are expected to differ by chance; the
summary says that number beside the count. Cells are compared only when both stores made them with the same script
code and every setting but the seed; any other cell is listed with the reason and not compared.
On one machine with the same library versions a rerun repeats every run bit for bit; on another CPU the floating-point
rounding differs, training amplifies it, and a rerun agrees in distribution only (README, "What a rerun reproduces").
"""

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reporting.cells import fmt  # noqa: E402
from reporting.stats import final_stage_return, welch_ci  # noqa: E402
from reporting.store import read_result, scan_store, settings_key  # noqa: E402
from sweep.settings import ROOT  # noqa: E402

LEVEL = 0.95


@dataclass
class Args:
    theirs: Path
    """the store to check (a rerun's --results-dir)"""
    ours: Path = ROOT / "benchmark" / "results"
    """the store to check it against; default the committed one"""
    envs: tuple[str, ...] | None = None
    """environments to compare; default every one either store holds (a cell in one store only is named, not compared)"""
    algos: tuple[str, ...] | None = None
    """arms to compare; default every one either store holds"""
    shared_seeds: bool = False
    """compare only the seeds both stores hold in a cell (a partial rerun against the same seeds of ours); default
    every seed of each"""
    final_fraction: float = 0.3
    """the share of the budget at the end that the final-stage return averages (as scripts/report.py)"""
    json: Path | None = None
    """also write the comparison as JSON here"""


def load_cell(store: Path, env_id: str, arm: str, seeds: list[int]) -> dict[int, dict]:
    return {s: read_result(store / env_id / arm / f"seed{s}.json") for s in seeds}


def made_by(runs: dict[int, dict]) -> set[str]:
    """What must match between the stores: every setting but the seed, and the script's code hash."""
    return {settings_key(r) + str(r["meta"].get("script_code_sha256")) for r in runs.values()}


def score(r: dict, final_fraction: float) -> float:
    steps_returns = np.array(r["returns"], dtype=float).reshape(-1, 2)
    return final_stage_return(
        steps_returns[:, 0], steps_returns[:, 1], r["meta"]["args"]["total_timesteps"], final_fraction
    )


def compare_cell(theirs: dict[int, dict], ours: dict[int, dict], final_fraction: float) -> dict:
    a = np.array([score(r, final_fraction) for r in theirs.values()])
    b = np.array([score(r, final_fraction) for r in ours.values()])
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    shared = sorted(theirs.keys() & ours.keys())
    identical = sum(theirs[s]["returns"] == ours[s]["returns"] for s in shared)
    out = {
        "n_theirs": len(a),
        "n_ours": len(b),
        "mean_theirs": float(a.mean()) if len(a) else None,
        "mean_ours": float(b.mean()) if len(b) else None,
        "identical_seeds": identical,
        "shared_seeds": len(shared),
    }
    if len(a) < 2 or len(b) < 2:
        return {**out, "difference": None, "interval": None, "beyond_noise": None}
    lo, hi = welch_ci(a, b, LEVEL)
    return {
        **out,
        "difference": float(a.mean() - b.mean()),
        "interval": [lo, hi],
        "beyond_noise": bool(lo > 0 or hi < 0),
    }


def compare(args: Args) -> tuple[dict, list[str]]:
    for flag, store in (("--theirs", args.theirs), ("--ours", args.ours)):
        if not store.is_dir():
            sys.exit(f"error: {flag} {store} is not a results store (no such directory).")
    envs = args.envs or tuple(
        sorted({p.name for store in (args.theirs, args.ours) for p in store.iterdir() if p.is_dir()})
    )
    theirs, ours = scan_store(args.theirs, envs), scan_store(args.ours, envs)
    cells = [c for c in sorted(theirs.keys() & ours.keys()) if args.algos is None or c[1] in args.algos]
    results, skipped = (
        {},
        [
            f"{e} / {a}: only in {where}"
            for where, only in (("--theirs", theirs.keys() - ours.keys()), ("--ours", ours.keys() - theirs.keys()))
            for e, a in sorted(only)
            if args.algos is None or a in args.algos
        ],
    )
    for env_id, arm in cells:
        seeds_t, seeds_o = theirs[env_id, arm], ours[env_id, arm]
        if args.shared_seeds:
            seeds_t = seeds_o = sorted(set(seeds_t) & set(seeds_o))
            if not seeds_t:
                skipped.append(f"{env_id} / {arm}: no seed in both stores (--shared-seeds); not compared")
                continue
        t, o = load_cell(args.theirs, env_id, arm, seeds_t), load_cell(args.ours, env_id, arm, seeds_o)
        kt, ko = made_by(t), made_by(o)
        if len(kt) > 1 or len(ko) > 1:
            skipped.append(
                f"{env_id} / {arm}: {'--theirs' if len(kt) > 1 else '--ours'} mixes runs made under different settings or code; not compared"
            )
        elif kt != ko:
            skipped.append(f"{env_id} / {arm}: made with other settings or script code in the two stores; not compared")
        else:
            results[f"{env_id} / {arm}"] = compare_cell(t, o, args.final_fraction)
    return results, skipped


def table(results: dict, skipped: list[str]) -> list[str]:
    lines = [
        "| cell | theirs | ours | theirs − ours, Welch 95% | n (theirs, ours) | identical seeds | beyond noise |",
        "|---|---|---|---|---|---|---|",
    ]
    for cell, c in results.items():
        diff = (
            "–"
            if c["difference"] is None
            else f"{c['difference']:+.2f} [{c['interval'][0]:.2f}, {c['interval'][1]:.2f}]"
        )
        verdict = "too few seeds" if c["beyond_noise"] is None else ("**yes**" if c["beyond_noise"] else "no")
        lines.append(
            f"| {cell} | {fmt(c['mean_theirs'])} | {fmt(c['mean_ours'])} | {diff} | {c['n_theirs']}, {c['n_ours']} | "
            f"{c['identical_seeds']} of {c['shared_seeds']} | {verdict} |"
        )
    tested = [c for c in results.values() if c["beyond_noise"] is not None]
    differ = sum(c["beyond_noise"] for c in tested)
    identical = sum(c["identical_seeds"] for c in results.values())
    lines += [
        "",
        f"{len(tested)} cell(s) compared, {differ} differ beyond noise at 5% per cell (if none truly differed, "
        f"about {0.05 * len(tested):.2f} of {len(tested)} would by chance); {identical} of "
        f"{sum(c['shared_seeds'] for c in results.values())} shared seeds identical bit for bit.",
    ]
    if skipped:  # one line: how many cells were left out, by why (--json names each)
        why: dict[str, int] = {}
        for entry in skipped:
            reason = entry.split(": ", 1)[1].removesuffix("; not compared")
            why[reason] = why.get(reason, 0) + 1
        lines.append(
            f"Not compared: {len(skipped)} cell(s): "
            + ", ".join(f"{n} {reason}" for reason, n in why.items())
            + " (--json names each)."
        )
    return lines


def main(args: Args) -> None:
    results, skipped = compare(args)
    if not results and not skipped:
        sys.exit(f"error: --theirs {args.theirs} and --ours {args.ours} hold no cell in common.")
    print("\n".join(table(results, skipped)))
    if args.json is not None:
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"cells": results, "not_compared": skipped}, indent=1))
        tmp.replace(args.json)


if __name__ == "__main__":
    main(tyro.cli(Args))
