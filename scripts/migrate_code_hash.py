"""Convert a results store's code hashes to the version-stable kind (scripts/training/code_hash.py) without rerunning anything.

    python scripts/migrate_code_hash.py                          # benchmark/results
    python scripts/migrate_code_hash.py --results-dir DIR --dry-run

For each run that records the older hash (sha256 of `ast.dump`, whose text follows the Python version), the tool reads
the script the run was made by, as it was at the run's recorded commit (`git show COMMIT:SCRIPT`), recomputes the old
hash from it and, only where that equals the recorded one, records the new hash of the same source (and keeps the old
one under meta.code_hash_migrated). It checks every run first and writes nothing if any is refused: a run whose
script cannot be found at its commit, whose old hash does not match what it recomputes, or that was made under
another Python minor version than the one running the tool (the old hash can only be recomputed under its own).
Runs that record no code hash are stale already and are left as they are, as are imported runs of other code.
Each file is replaced in one atomic rename.
"""

import ast
import hashlib
import json
import os
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training.code_hash import CODE_HASH_SCHEME, code_sha256, normalised_tree  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Args:
    results_dir: Path = ROOT / "benchmark" / "results"
    """the store to convert"""
    dry_run: bool = False
    """check every run and say what would change; write nothing"""


def old_code_sha256(source: str) -> str:
    """The hash stores recorded before scheme 2: sha256 of ast.dump of the same normalised tree (Python-version dependent)."""
    return hashlib.sha256(ast.dump(normalised_tree(source)).encode()).hexdigest()


def source_at(commit: str, script: str, cache: dict) -> str | None:
    if (commit, script) not in cache:
        r = subprocess.run(["git", "show", f"{commit}:{script}"], cwd=ROOT, capture_output=True, text=True)
        cache[commit, script] = r.stdout if r.returncode == 0 else None
    return cache[commit, script]


def plan(results_dir: Path) -> tuple[list[tuple[Path, dict]], list[str], list[str]]:
    """(files to rewrite with their new data, refusals, notes on runs left as they are)."""
    here = ".".join(map(str, sys.version_info[:2]))
    todo, refused, left, sources, hashes = [], [], [], {}, {}
    for path in sorted(results_dir.rglob("seed*.json")):
        name = path.relative_to(results_dir)
        try:
            data = json.loads(path.read_text())
            meta = data["meta"]
        except (OSError, ValueError, KeyError, TypeError):
            refused.append(f"{name}: cannot be read as a result file.")
            continue
        if meta.get("code_hash_scheme") in (2, CODE_HASH_SCHEME):  # version-stable already
            continue
        if "script_code_sha256" not in meta:
            left.append(
                f"{name}: records no code hash ({'imported from other code' if not meta.get('script') else 'stale already'}); left as it is."
            )
            continue
        script, commit, made_under = meta.get("script"), meta.get("git_commit", "unknown"), str(meta.get("python", "?"))
        if ".".join(made_under.split(".")[:2]) != here:
            refused.append(
                f"{name}: made under Python {made_under}, and its old hash can only be recomputed under Python "
                f"{'.'.join(made_under.split('.')[:2])} (this is {sys.version.split()[0]})."
            )
            continue
        source = source_at(commit, script, sources)
        if source is None:
            refused.append(f"{name}: its script {script} cannot be found at its recorded commit {commit}.")
            continue
        if (commit, script) not in hashes:
            hashes[commit, script] = old_code_sha256(source), code_sha256(source)
        old, new = hashes[commit, script]
        if old != meta["script_code_sha256"]:
            refused.append(
                f"{name}: {script} at commit {commit[:12]} hashes to {old[:12]}, not the recorded "
                f"{meta['script_code_sha256'][:12]}, so the run was not made by that file."
            )
            continue
        meta["code_hash_migrated"] = {"old_script_code_sha256": old, "by": shlex.join(["python", *sys.argv])}
        meta["script_code_sha256"], meta["code_hash_scheme"] = new, 2  # the script alone, as a scheme-1 run's file was
        todo.append((path, data))
    return todo, refused, left


def main(args: Args) -> None:
    if not args.results_dir.is_dir():
        sys.exit(f"error: --results-dir {args.results_dir} is not a directory.")
    todo, refused, left = plan(args.results_dir)
    for line in left:
        print(f"note: {line}")
    if refused:
        print("\n".join(f"refused: {line}" for line in refused))
        sys.exit(f"error: {len(refused)} run(s) refused; nothing was changed.")
    for path, data in [] if args.dry_run else todo:
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(data, separators=(",", ":")))
        os.replace(tmp, path)
    print(
        f"{len(todo)} run(s) {'would be' if args.dry_run else ''} converted to code hash scheme 2, "
        f"{len(left)} left as they are, in {args.results_dir}.".replace("  ", " ")
    )


if __name__ == "__main__":
    main(tyro.cli(Args))
