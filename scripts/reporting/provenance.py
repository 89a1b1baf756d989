"""What the store holds and how it was made, as RESULTS.md closes: the Python versions that made it, its completeness
against the grid (and what is stale), and the wall time of its runs."""

from __future__ import annotations

from reporting.cells import Scored, seed_list
from reporting.settings import Args
from reporting.store import GRID_EXTRAS_ENV


def python_line(runs: dict) -> list[str]:
    """One line naming the Pythons the reported runs were made under (imported runs of other code record none)."""
    made = {}
    for r in runs.values():
        if r["meta"].get("python"):
            made[r["meta"]["python"]] = made.get(r["meta"]["python"], 0) + 1
    if len(made) > 1:
        return [
            "",
            "Runs were made under more than one Python: "
            + ", ".join(f"{v} ({n} runs)" for v, n in sorted(made.items()))
            + ". The code fingerprint is the same under each; a rerun matches in distribution, not bit for bit (README).",
        ]
    return (
        ["", f"Every run that records its Python was made under Python {next(iter(made))} ({sum(made.values())} runs)."]
        if made
        else []
    )


def machine_line(runs: dict) -> list[str]:
    """One line naming the CPUs (model and the vector instructions torch used) the reported runs were trained on, and
    how many runs, recorded before this was kept, name none."""
    made, unrecorded = {}, 0
    for r in runs.values():
        m = r["meta"].get("machine")
        if not isinstance(m, dict):
            unrecorded += 1
            continue
        kind = f"{m.get('cpu')}, {m.get('torch_cpu_capability')}"
        made[kind] = made.get(kind, 0) + 1
    if not made:
        return []
    kinds = ", ".join(f"{k} ({n} runs)" for k, n in sorted(made.items()))
    rest = f"; {unrecorded} runs, made before the CPU was recorded, name none" if unrecorded else ""
    if len(made) > 1:
        return [
            "",
            f"Runs were trained on more than one kind of CPU: {kinds}{rest}. Their kernels can sum in another order, so such runs match in distribution, not bit for bit.",
        ]
    return ["", f"Every run that records its CPU was trained on {kinds}{rest}."]


def completeness_section(args: Args, s: Scored, expected: dict, stale: dict, presets: dict) -> list[str]:
    """Per environment and arm: the seeds expected, present, stale and missing, so that no run is left out silently."""
    if args.seeds is not None:
        grid = f"Expected (--seeds): seeds {seed_list(args.seeds)} of {', '.join(args.algos)} and of every arm in the store."
    else:
        grid = (
            f"Expected: issue 17's grid. Seeds 1-10 of {', '.join(args.algos)} on every environment (on BipedalWalker-v3 "
            f"seeds 1-6, and 1-10 of capo and ppo); on {GRID_EXTRAS_ENV} also the sensitivity and ablation arms in the "
            "store; and wherever CAPO − PPO excludes 0 in a setting, `capo-batch-mean` of that setting at capo's seeds "
            "(the batch-mean control); and issue 26's follow-ups at seeds 1-10: on LunarLander-v3 `capo-adv-only+ref`, "
            "`capo-clip-only+ref`, `capo-shuffled+ref`; on Acrobot-v1 the four ablation arms; on the paper's environments "
            "other than BipedalWalker-v3 `ppo+lam85`, `ppo+lam97` and their `+ref` (FOLLOW_UPS). Imported arms are not the runner's, "
            "and other arms in the store are outside the grid."
        )
    order = {a: i for i, a in enumerate(args.algos)}
    cells = sorted(
        set(expected) | set(s.cells), key=lambda c: (args.envs.index(c[0]), order.get(c[1], len(order)), c[1])
    )
    lines = [
        "",
        "## Completeness against the grid",
        "",
        grid,
        "",
        "| environment | arm | expected | present | stale | missing | steps |",
        "|---|---|---|---|---|---|---|",
    ]
    missing = {}
    for env_id, arm in cells:
        want, have, old = expected.get((env_id, arm)), s.seeds(env_id, arm), stale.get((env_id, arm), {})
        if want:
            # a stale seed is listed as stale, not also as missing
            missing_seeds = sorted(set(want) - set(have) - set(old))
            if missing_seeds:
                missing[env_id, arm] = missing_seeds
        budget = {s.runs[env_id, arm, seed]["meta"]["args"]["total_timesteps"] for seed in have}
        preset = presets.get(env_id, {}).get("total_timesteps")
        steps = ", ".join(f"{b}" + (f" (presets: {preset})" if preset and b != preset else "") for b in sorted(budget))
        want_text = seed_list(want) if want else "imported" if s.external(env_id, arm) else "outside the grid"
        lines.append(
            f"| {env_id} | {arm} | {want_text} | {seed_list(have) or 'none'} | {seed_list(old) or 'none'} | "
            f"{seed_list(missing.get((env_id, arm), [])) or 'none'} | {steps} |"
        )
    lines += ["", "### Missing runs", ""]
    if missing:
        lines += ["| environment | arm | missing seeds |", "|---|---|---|"]
        lines += [f"| {e} | {a} | {seed_list(m)} |" for (e, a), m in missing.items()]
    else:
        lines.append("none")
    lines += [
        "",
        "### Stale runs",
        "",
        "Runs whose record (script version, settings) differs from what `scripts/benchmark.py` "
        "would run now; they are reported as they were made, and `--rerun-stale` replaces them.",
        "",
    ]
    if stale:
        lines += ["| environment | arm | seeds | why |", "|---|---|---|---|"]
        for (env_id, arm), whys in sorted(stale.items(), key=lambda kv: cells.index(kv[0])):
            reasons = {}
            for seed, why in whys.items():
                reasons.setdefault(why, []).append(seed)
            why = "; ".join(r if len(reasons) == 1 else f"{r} ({seed_list(seeds)})" for r, seeds in reasons.items())
            lines.append(f"| {env_id} | {arm} | {seed_list(whys)} | {why} |")
    else:
        lines.append("none")
    return lines


def process_wall(proc: dict) -> float:
    """A process's wall time in seconds: its last attempt's, plus those of the stopped attempts it resumed."""
    return proc["wall_time_s"] + sum(proc.get("earlier_attempts_s", []))


def wall_time_section(args: Args, s: Scored, stale: dict, heading: str = "## Wall time") -> list[str]:
    """Per environment, what its reported runs cost: the processes that made them (seeds packed per process,
    meta.process) and their summed wall time, each process on one core; stale runs' processes apart, beside them."""
    processes = {}
    for (env_id, arm, seed), r in s.runs.items():
        m = r["meta"]
        if "external" in m:
            continue
        proc = m.get("process") or {"seeds": [seed], "wall_time_s": m["wall_time_s"]}
        old = seed in stale.get((env_id, arm), {})
        processes[env_id, arm, tuple(proc["seeds"]), m["git_commit"], old] = (
            process_wall(proc),
            proc.get("resumed_from_step"),
        )
    lines = [
        "",
        heading,
        "",
        "The reported runs' processes (one torch thread each; a sweep runs `--workers` of them "
        "at once) and their summed wall time. A process resumed from a checkpoint counts the attempts it resumed "
        "too where its record lists them (meta.process.earlier_attempts_s); one recorded before that, from its "
        "resume only. "
        "Stale runs' processes (made by earlier scripts or settings) are counted apart.",
        "",
        "| environment | processes | runs | summed wall time (core-hours) | of them resumed | stale runs: processes, core-hours |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in (*args.envs, *args.beyond_envs):  # those s has runs of
        mine = [(k, v) for k, v in processes.items() if k[0] == env_id and not k[4]]
        old = [v for k, v in processes.items() if k[0] == env_id and k[4]]
        if mine or old:
            lines.append(
                f"| {env_id} | {len(mine)} | {sum(len(k[2]) for k, _ in mine)} | {sum(v[0] for _, v in mine) / 3600:.2f} | "
                f"{sum(v[1] is not None for _, v in mine)} | {len(old)}, {sum(v[0] for v in old) / 3600:.2f} |"
            )
    return lines
