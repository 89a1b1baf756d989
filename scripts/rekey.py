"""Move a results store to new code without rerunning it, only on proof that the new code trains as the old did.

    python scripts/rekey.py prove --old COMMIT --jobs 2         # writes benchmark/proofs/<old>-<new>.json
    python scripts/rekey.py apply --proof benchmark/proofs/<old>-<new>.json [--dry-run]

`prove` compares the five scripts at COMMIT with the committed ones at HEAD (and the local modules they import):
1. definitions: each top-level definition of an old script is found in the new script or in a module it imports,
   and its normalised tree (scripts/training/code_hash.py) compared: moved and the same, or changed (then only step 2 speaks
   for it); the old `Rollout.collect` is compared with the scripts' `collect(rollout, agent)`, `self` read as `rollout`;
2. configurations: every distinct settings combination of the store's runs (script and arguments but the seed, the
   budget and the runner's own flags; imported runs of other code aside), and those of --cells, each trained by both
   versions at --num-seeds 1 and 3: one batch with a checkpoint, a --resume to a second batch, then each seed's saved
   model evaluated (scripts/benchmark.py's evaluation, 3 episodes). Same means every parameter, every logged scalar
   but SPS and every evaluation return equal, bit for bit;
3. full runs: for each --full cell, seed 1 trained by both versions at the presets' full budget; same as above.
`apply` re-keys each run the proof covers (made by the old code, its settings among the proof's configurations): its
code hash becomes the new code's (scheme 3), and meta.rekeyed records the proof and the old hash. It refuses to
write anything if any configuration or full run of the proof differs, or if the code now in the tree is not the
proof's new code. Each file is replaced in one atomic rename.
"""

import ast
import contextlib
import dataclasses
import io
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sweep import plan as benchmark_plan  # noqa: E402
from sweep import store as benchmark_store  # noqa: E402
from sweep.settings import ROOT  # noqa: E402
from sweep.settings import Args as SweepArgs  # noqa: E402
from training.code_hash import CODE_HASH_SCHEME, canonical, local_modules, normalised_tree, tree_sha256  # noqa: E402

SCRIPTS = ("capo_discrete.py", "capo_continuous.py", "ppo_discrete.py", "ppo_continuous.py", "a2c.py")
# the seed, the budget, folders, threads, checkpoints: not what trains
NOT_SETTINGS = benchmark_plan.SET_BY_RUNNER - {"env_id"}
EVAL_EPISODES = 3


@dataclass
class Prove:
    """Train every configuration with both versions and write the proof."""

    old: str
    """the commit whose scripts made the stored runs"""
    results_dir: Path = ROOT / "benchmark" / "results"
    """the store whose settings combinations are proven"""
    cells: tuple[str, ...] = ()
    """further ENV:ARM cells to prove (a sweep's still to come), at the presets' settings"""
    full: tuple[str, ...] = (
        "CartPole-v1:capo",
        "CartPole-v1:ppo",
        "CartPole-v1:a2c",
        "MountainCarContinuous-v0:capo",
        "MountainCarContinuous-v0:ppo",
    )
    """ENV:ARM cells trained at their full budget (seed 1) by both versions: one per script"""
    jobs: int = 1
    """processes at once"""
    out: Path | None = None
    """the proof file; default benchmark/proofs/<old>-<new>.json"""


@dataclass
class Apply:
    """Re-key the store's runs that a proof covers."""

    proof: Path
    """a proof written by `prove`"""
    results_dir: Path = ROOT / "benchmark" / "results"
    dry_run: bool = False
    """say what would change; write nothing"""


def git(*argv: str) -> str:
    return subprocess.run(["git", *argv], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def settings(meta: dict) -> dict:
    """What trains: the script and its arguments but the runner's own (seed, budget, folders, threads, checkpoints)."""
    return {"script": meta["script"], "args": {k: v for k, v in sorted(meta["args"].items()) if k not in NOT_SETTINGS}}


def key(s: dict) -> str:
    return json.dumps(s, sort_keys=True)


def store_runs(results_dir: Path) -> dict[Path, dict]:
    runs = {}
    for path in sorted(results_dir.glob("*/*/seed*.json")):
        try:
            runs[path] = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            sys.exit(f"error: {path} cannot be read ({type(e).__name__}: {e}).")
    return runs


def definitions(source: str) -> dict[str, str]:
    """Each top-level definition and assignment of a module's normalised tree, by name (its node)."""
    out = {}
    for node in normalised_tree(source).body:
        name = getattr(node, "name", None) or (ast.unparse(node.targets[0]) if isinstance(node, ast.Assign) else None)
        if name:
            out[name] = node
    return out


def compare_definitions(old_dir: Path) -> dict:
    """Where each old definition is now, and whether its tree is the same (module docstring, step 1)."""
    rows = []
    for script in SCRIPTS:
        old = definitions((old_dir / script).read_text())
        new = {name: (script, node) for name, node in definitions((ROOT / script).read_text()).items()}
        for file in local_modules(ROOT / script).values():
            new |= {name: (file.name, node) for name, node in definitions(file.read_text()).items() if name not in new}
        if "Rollout" in old:  # the rollout loop moved from the Rollout class into each script
            rollout = old["Rollout"]
            method = next(n for n in rollout.body if getattr(n, "name", None) == "collect")
            rollout.body = [n for n in rollout.body if n is not method]
            method.args.args[0].arg = "rollout"
            method = ast.parse(re.sub(r"\bself\b", "rollout", ast.unparse(method))).body[0]
            old["collect"] = method
        for name, node in old.items():
            where, now = new.get(name, (None, None))
            same = now is not None and canonical(strip_annotations(node, name)) == canonical(
                strip_annotations(now, name)
            )
            rows.append({"script": script, "name": name, "now_in": where, "same": same})
    return {
        "rows": rows,
        "same": sum(r["same"] for r in rows),
        "changed": [f"{r['script']}: {r['name']} ({r['now_in']})" for r in rows if not r["same"]],
    }


def strip_annotations(node, name):
    """collect's new signature annotates its first argument; nothing else is stripped."""
    if name == "collect" and isinstance(node, ast.FunctionDef):
        node.args.args[0].annotation = None
    return node


def cell_settings(cell: str) -> tuple[dict, list[str]]:
    """The settings of an ENV:ARM cell at the presets, and the flags of its seed-1 run at the full budget."""
    env_id, _, arm = cell.partition(":")
    run = benchmark_plan.build_grid(SweepArgs(envs=(env_id,), algos=(arm,), seeds=(1,)))[0]
    return settings({"script": run.script, "args": benchmark_store.full_args(run)}), [
        "--env-id",
        run.env_id,
        "--seed",
        "1",
        *run.flags,
    ]


def train_both_ways(version: Path, config: dict, out: Path) -> None:
    """In this process: K = 1 and 3 seeds of `config`, one batch with a checkpoint, a resume to two, the evaluations."""
    import torch

    from training.loader import load_script

    module = load_script(version / config["script"])
    dump = {}
    with tempfile.TemporaryDirectory() as tmp:
        for K in (1, 3):
            batch = config["args"]["num_envs"] * config["args"]["num_steps"]
            args = module.Args(
                **{
                    **config["args"],
                    "seed": 1,
                    "num_seeds": K,
                    "total_timesteps": batch,
                    "checkpoint_every": batch,
                    "save_model": True,
                    "run_dir": tmp,
                    "run_name": f"K{K}__{{seed}}",
                    "num_threads": 1,
                }
            )
            with contextlib.redirect_stdout(io.StringIO()):
                module.main(args)
                agents = module.main(dataclasses.replace(args, total_timesteps=2 * batch, resume=True))
            dump[K] = {
                "params": [a.state_dict() for a in agents],
                "scalars": scalars(Path(tmp), f"K{K}__"),
                "evaluations": [
                    benchmark_store.evaluate_model(
                        Path(tmp) / f"K{K}__{1 + k}" / f"{args.exp_name}.pt",
                        benchmark_store.EVAL_SEED_OFFSET + 1 + k,
                        EVAL_EPISODES,
                        module,
                    )["returns"]
                    for k in range(K)
                ],
            }
    torch.save(dump, out)


def scalars(run_dir: Path, prefix: str) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {}
    for folder in sorted(run_dir.glob(prefix + "*")):
        acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
        acc.Reload()
        out[folder.name] = {
            t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"] if t != "charts/SPS"
        }
    return out


def same_dump(a, b) -> tuple[bool, int]:
    """Whether two dumps are equal bit for bit, and how many values were compared."""
    import torch

    if isinstance(a, dict) and isinstance(b, dict):
        pairs = [same_dump(a[k], b[k]) for k in a] if a.keys() == b.keys() else [(False, 0)]
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        pairs = [same_dump(x, y) for x, y in zip(a, b)] if len(a) == len(b) else [(False, 0)]
    elif isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        return a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), a.numel()
    else:
        return type(a) is type(b) and (a == b or (a != a and b != b)), 1  # a nan logged by both is the same value
    return all(s for s, _ in pairs), sum(n for _, n in pairs)


def run_pair(job: tuple, old_dir: Path, tmp: Path) -> dict:
    """One configuration (or full run) by both versions, in their own processes; the outcome."""
    kind, name, payload = job
    outs, start = [], time.time()
    for version in (old_dir, ROOT):
        out = tmp / f"{kind}-{name}-{'old' if version == old_dir else 'new'}.pt"
        if kind == "config":
            cmd = [sys.executable, __file__, "one", str(version), json.dumps(payload), str(out)]
        else:
            cmd = [sys.executable, __file__, "full", str(version), json.dumps(payload), str(out)]
        done = subprocess.run(
            cmd, capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        )
        if done.returncode != 0:
            return {
                "name": name,
                "outcome": f"FAILED under {'old' if version == old_dir else 'new'}: {done.stderr.strip()[-400:]}",
            }
        outs.append(out)
    import torch

    same, values = same_dump(torch.load(outs[0], weights_only=False), torch.load(outs[1], weights_only=False))
    return {
        "name": name,
        "outcome": "same" if same else "DIFFER",
        "values": values,
        "seconds": round(time.time() - start, 1),
    }


def train_full(version: Path, flags: list[str], out: Path) -> None:
    """Seed 1 of a cell at its full budget, by the version's script, in this process."""
    import torch
    import tyro as cli

    from training.loader import load_script

    module = load_script(version / flags[0])
    with tempfile.TemporaryDirectory() as tmp:
        with contextlib.redirect_stdout(io.StringIO()):
            agents = module.main(cli.cli(module.Args, args=[*flags[1:], "--run-dir", tmp, "--run-name", "full"]))
        torch.save({"params": [a.state_dict() for a in agents], "scalars": scalars(Path(tmp), "full")}, out)


def prove(args: Prove) -> None:
    new = git("rev-parse", "HEAD")
    try:
        old = git("rev-parse", "--verify", f"{args.old}^{{commit}}")
    except subprocess.CalledProcessError:
        sys.exit(f"error: --old {args.old} is not a commit of this repository.")
    files = [*SCRIPTS, *{f.name for s in SCRIPTS for f in local_modules(ROOT / s).values()}]
    if git("status", "--porcelain", "--", *files):
        sys.exit(
            f"error: {', '.join(files)} differ from HEAD: commit them first, so that the proof names the code it proves."
        )
    runs = store_runs(args.results_dir)
    configs = {}
    for r in runs.values():
        meta = r.get("meta", {})
        if "external" not in meta and meta.get("script") in SCRIPTS:
            configs.setdefault(key(settings(meta)), settings(meta))
    for cell in args.cells:
        s = cell_settings(cell)[0]
        configs.setdefault(key(s), s)
    fulls = {cell: cell_settings(cell) for cell in args.full}
    print(
        f"proving {new[:12]} against {old[:12]}: {len(configs)} configurations x 2 seeds counts, {len(fulls)} full runs",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old_dir = tmp / "old"
        old_dir.mkdir()
        subprocess.run(f"git archive {old} | tar -x -C {shlex.quote(str(old_dir))}", shell=True, cwd=ROOT, check=True)
        trees = compare_definitions(old_dir)
        old_hashes = {s: tree_sha256(old_dir / s) for s in SCRIPTS}
        jobs = [("config", f"c{i:03d}", c) for i, c in enumerate(configs.values())]
        jobs += [("full", cell.replace(":", "_"), [s["script"], *flags]) for cell, (s, flags) in fulls.items()]
        jobs.sort(key=lambda j: j[0] != "full")  # the long ones first: the pool ends together
        results = {}
        with ThreadPoolExecutor(args.jobs) as pool:
            for job, outcome in zip(jobs, pool.map(lambda j: run_pair(j, old_dir, tmp), jobs)):
                results[job[1]] = outcome
                print(f"{job[1]} {outcome['outcome']} ({outcome.get('seconds', '-')} s)", flush=True)
    listed = [{**c, "outcome": results[f"c{i:03d}"]} for i, c in enumerate(configs.values())]
    full = [
        {
            "cell": cell,
            "command": shlex.join(["python", s["script"], *flags]),
            "outcome": results[cell.replace(":", "_")],
        }
        for cell, (s, flags) in fulls.items()
    ]
    differ = [c for c in listed if c["outcome"]["outcome"] != "same"] + [
        f for f in full if f["outcome"]["outcome"] != "same"
    ]
    proof = {
        "command": shlex.join(["python", "scripts/rekey.py", "prove", *sys.argv[2:]]),
        "old_commit": old,
        "new_commit": new,
        "made": time.strftime("%Y-%m-%d %H:%M:%S"),
        "python": sys.version.split()[0],
        "old_hashes": old_hashes,
        "new_hashes": {s: tree_sha256(ROOT / s) for s in SCRIPTS},
        "definitions": trees,
        "configurations": listed,
        "full_runs": full,
        "all_same": not differ,
    }
    out = args.out or ROOT / "benchmark" / "proofs" / f"{old[:12]}-{new[:12]}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(proof, indent=1) + "\n")
    os.replace(tmp_out, out)
    print(
        f"{len(listed)} configurations and {len(full)} full runs: {'all the same' if not differ else f'{len(differ)} differ'}; "
        f"{trees['same']} of {len(trees['rows'])} definitions keep their tree; wrote {out}"
    )
    sys.exit(1 if differ else 0)


def apply(args: Apply) -> None:
    try:
        proof = json.loads(args.proof.read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"error: --proof {args.proof} cannot be read ({type(e).__name__}: {e}).")
    if not proof.get("all_same"):
        sys.exit(f"error: --proof {args.proof} records configurations that differ; nothing is re-keyed.")
    now = {s: tree_sha256(ROOT / s) for s in SCRIPTS}
    if now != proof["new_hashes"]:
        sys.exit(
            f"error: --proof {args.proof} proves other code than the scripts now here ({', '.join(s for s in SCRIPTS if now[s] != proof['new_hashes'][s])})."
        )
    proven = {key({"script": c["script"], "args": c["args"]}) for c in proof["configurations"]}
    proof_name = (
        str(args.proof.resolve().relative_to(ROOT)) if args.proof.resolve().is_relative_to(ROOT) else str(args.proof)
    )
    todo, left = [], []
    for path, r in store_runs(args.results_dir).items():
        meta = r.get("meta", {})
        if "external" in meta or meta.get("script") not in SCRIPTS:
            continue
        if meta.get("script_code_sha256") == now[meta["script"]]:
            continue  # current already
        if meta.get("script_code_sha256") != proof["old_hashes"][meta["script"]] or key(settings(meta)) not in proven:
            left.append(
                f"{path.relative_to(args.results_dir)}: not made by the proof's old code with a proven setting; left as it is"
            )
            continue
        meta["rekeyed"] = [
            *meta.get("rekeyed", []),
            {
                "proof": proof_name,
                "old_script_code_sha256": meta["script_code_sha256"],
                "old_code_hash_scheme": meta.get("code_hash_scheme"),
            },
        ]
        meta["script_code_sha256"], meta["code_hash_scheme"] = now[meta["script"]], CODE_HASH_SCHEME
        todo.append((path, r))
    for line in left:
        print(line)
    print(
        f"{len(todo)} run(s) {'would be ' if args.dry_run else ''}re-keyed by {proof_name}; {len(left)} left as they are"
    )
    if args.dry_run:
        return
    for path, r in todo:
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(r, separators=(",", ":")))
        os.replace(tmp, path)


if __name__ == "__main__":
    if sys.argv[1:2] == ["one"]:
        train_both_ways(Path(sys.argv[2]), json.loads(sys.argv[3]), Path(sys.argv[4]))
    elif sys.argv[1:2] == ["full"]:
        train_full(Path(sys.argv[2]), json.loads(sys.argv[3]), Path(sys.argv[4]))
    else:
        command = tyro.extras.subcommand_cli_from_dict({"prove": Prove, "apply": Apply})
        prove(command) if isinstance(command, Prove) else apply(command)
