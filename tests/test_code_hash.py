"""The store's code fingerprint (scripts/training/code_hash.py) is the same under every Python found here, still changes for a
one-token change, and an old store converts to it (scripts/migrate_code_hash.py) only from the scripts that made it."""

import glob
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import migrate_code_hash  # noqa: E402

from sweep import plan as benchmark_plan  # noqa: E402
from sweep import store as benchmark_store  # noqa: E402
from training import code_hash  # noqa: E402

SCRIPTS = ["capo_discrete.py", "capo_continuous.py", "ppo_discrete.py", "ppo_continuous.py", "a2c.py"]
# Syntax the scripts use and more: decorators, annotations, defaults, f-strings with specs and conversions, comprehensions,
# lambdas, the walrus, match, try/except, starred and keyword arguments, a class with a docstring and a field's help.
SNIPPET = '''"""A module docstring."""
from dataclasses import dataclass


@dataclass
class Args:
    """Doc."""
    lr: float = 3e-4
    """help"""
    ids: tuple[str, ...] = ("a", "b")


def f(x: int, *rest, scale: float = 2.0, **kw) -> str:
    if (n := len(rest)) > 1 and x not in {1, 2}:
        return f"{x!r:>8} {n:.3f} {{braces}}" + "".join(str(r) for r in rest if r)
    match x:
        case [a, *_]:
            return str(a)
        case {"k": v}:
            return v
    try:
        y = [i ** 2 for i in range(x)][-1:] or None
    except (ValueError, KeyError) as e:
        raise RuntimeError("no") from e
    return (lambda z: z * scale)(y)
'''


def interpreters() -> dict[str, str]:
    """{version: path} of every CPython 3.11+ found: this one, pyenv's installed versions, python3.N on PATH."""
    candidates = [sys.executable]
    pyenv = (
        subprocess.run(["pyenv", "root"], capture_output=True, text=True).stdout.strip()
        if shutil.which("pyenv")
        else ""
    )
    candidates += sorted(
        glob.glob(os.path.join(pyenv or os.path.expanduser("~/.pyenv"), "versions", "3.*", "bin", "python"))
    )
    candidates += [p for n in range(11, 20) if (p := shutil.which(f"python3.{n}"))]
    found = {}
    for path in candidates:
        r = subprocess.run(
            [path, "-c", "import sys; print(sys.version.split()[0], sys.version_info >= (3, 11))"],
            capture_output=True,
            text=True,
        )
        if r.returncode == 0 and r.stdout.split()[1] == "True":
            found.setdefault(r.stdout.split()[0], path)
    return found


INTERPRETERS = interpreters()


def hashes_under(python: str, files: list[Path]) -> dict[str, str]:
    r = subprocess.run(
        [python, str(ROOT / "scripts" / "training" / "code_hash.py"), *map(str, files)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return {Path(name).name: digest for digest, name in (line.split("  ") for line in r.stdout.splitlines())}


def test_the_canonical_text_names_every_non_empty_field_and_nothing_else():
    assert code_hash.normalised_code("x = f(1, k='a')  # note\n") == (
        "Module(body=[Assign(targets=[Name(id='x', ctx=Store())], value=Call(func=Name(id='f', ctx=Load()), "
        "args=[Constant(value=1)], keywords=[keyword(arg='k', value=Constant(value='a'))]))])"
    )
    # no type_params (3.12+), no type_ignores, no Constant kind: empty fields are left out under every Python
    assert "type_params" not in code_hash.normalised_code(SNIPPET) and "kind=" not in code_hash.normalised_code(SNIPPET)


def test_the_fingerprint_is_the_same_under_every_python_found(tmp_path):
    files = [tmp_path / "snippet.py", tmp_path / "one_token.py", *(ROOT / s for s in SCRIPTS)]
    files[0].write_text(SNIPPET)
    files[1].write_text(SNIPPET.replace("z * scale", "z / scale"))
    by_version = {v: hashes_under(p, files) for v, p in INTERPRETERS.items()}
    first = next(iter(by_version.values()))
    for version, hashes in by_version.items():
        assert hashes == first, f"Python {version} hashes differently from {next(iter(by_version))}"
    assert first["snippet.py"] != first["one_token.py"]  # a one-token change of an expression, under every Python
    # pinned: a change of the scheme would make every stored run stale, so it must be seen here first
    assert first["snippet.py"] == "ed9bad23c6291d7e1517308975c7c120de7799f8f4d230a866a2901c4ac7b4cf"
    for s in SCRIPTS:
        assert first[s] == benchmark_store.script_code_sha256(s)


def test_comments_docstrings_and_definition_order_are_not_code_one_token_is():
    moved = SNIPPET.replace('"""A module docstring."""', "# only a comment").replace('    """help"""\n', "")
    head, fdef = moved.split("\n\n\ndef f", 1)
    cls = head[head.index("@dataclass") :]
    reordered = head[: head.index("@dataclass")] + "def f" + fdef + "\n\n" + cls + "\n"
    assert code_hash.code_sha256(reordered) == code_hash.code_sha256(SNIPPET) and reordered != SNIPPET
    for a, b in [
        ("x not in {1, 2}", "x in {1, 2}"),
        ("3e-4", "3e-5"),
        ("i ** 2", "i ** 3"),
        ("[-1:]", "[-2:]"),
        ("!r", "!s"),
        ('"b")', '"c")'),
        ("raise RuntimeError", "raise ValueError"),
    ]:
        assert code_hash.code_sha256(SNIPPET.replace(a, b, 1)) != code_hash.code_sha256(SNIPPET), (a, b)


# --- the migration --------------------------------------------------------------------------------------------
def old_store(tmp_path) -> tuple[Path, Path, str]:
    """A git repository holding a script at one commit, the migration tool, and a store of one run of that script
    recorded with the old hash: (tool, store's run file, commit)."""
    repo = tmp_path / "repo"
    (repo / "scripts").mkdir(parents=True)
    (repo / "scripts" / "training").mkdir()
    for name in ("training/code_hash.py", "migrate_code_hash.py"):
        shutil.copy(ROOT / "scripts" / name, repo / "scripts" / name)
    (repo / "train.py").write_text(SNIPPET)

    def git(*a):
        return subprocess.run(["git", "-C", str(repo), *a], capture_output=True, text=True, check=True).stdout.strip()

    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "a script")
    commit = git("rev-parse", "HEAD")
    (repo / "train.py").write_text(SNIPPET.replace("z * scale", "z - scale"))  # the working tree has moved on since
    run = repo / "store" / "Env-v0" / "ppo" / "seed1.json"
    run.parent.mkdir(parents=True)
    meta = {
        "script": "train.py",
        "script_code_sha256": migrate_code_hash.old_code_sha256(SNIPPET),
        "git_commit": commit,
        "python": sys.version.split()[0],
        "args": {"seed": 1},
    }
    run.write_text(json.dumps({"returns": [[1, 2.0]], "meta": meta}))
    return repo / "scripts" / "migrate_code_hash.py", run, commit


def migrate(tool: Path, store: Path, *flags):
    return subprocess.run(
        [sys.executable, str(tool), "--results-dir", str(store), *flags], capture_output=True, text=True, timeout=120
    )


def test_the_migration_records_the_new_hash_of_the_script_at_the_runs_commit(tmp_path):
    tool, run, commit = old_store(tmp_path)
    before = run.read_bytes()
    assert "would be converted" in migrate(tool, run.parents[2], "--dry-run").stdout and run.read_bytes() == before
    r = migrate(tool, run.parents[2])
    assert r.returncode == 0 and "1 run(s) converted to code hash scheme 2" in r.stdout, r.stdout + r.stderr
    data = json.loads(run.read_text())
    assert data["returns"] == [[1, 2.0]] and data["meta"]["args"] == {"seed": 1}
    # the committed source, not the working tree's
    assert data["meta"]["script_code_sha256"] == code_hash.code_sha256(SNIPPET)
    assert data["meta"]["code_hash_scheme"] == 2
    assert data["meta"]["code_hash_migrated"]["old_script_code_sha256"] == migrate_code_hash.old_code_sha256(SNIPPET)
    assert "0 run(s) converted" in migrate(tool, run.parents[2]).stdout  # a converted store is left alone


@pytest.mark.parametrize(
    "tamper, says",
    [
        (
            lambda m: m.update(git_commit="0" * 40),
            "its script train.py cannot be found at its recorded commit 0000000000000000000000000000000000000000.",
        ),
        (lambda m: m.update(script_code_sha256="ab" * 32), "so the run was not made by that file."),
        (
            lambda m: m.update(python="3.10.4"),
            "made under Python 3.10.4, and its old hash can only be recomputed under Python 3.10",
        ),
    ],
)
def test_the_migration_refuses_a_run_it_cannot_check_and_changes_nothing(tmp_path, tamper, says):
    tool, run, _ = old_store(tmp_path)
    good = run.parent / "seed2.json"
    shutil.copy(run, good)
    data = json.loads(run.read_text())
    tamper(data["meta"])
    run.write_text(json.dumps(data))
    before = {p: p.read_bytes() for p in (run, good)}
    r = migrate(tool, run.parents[2])
    assert r.returncode == 1 and says in r.stdout and "1 run(s) refused; nothing was changed." in r.stderr, (
        r.stdout + r.stderr
    )
    assert "Traceback" not in r.stderr and {p: p.read_bytes() for p in (run, good)} == before


def test_a_run_with_the_old_hash_is_stale_and_says_how_to_convert_it(tmp_path):
    run = benchmark_plan.Run("CartPole-v1", "ppo", 1, "ppo_discrete.py", ())
    meta = {**benchmark_store.fingerprint(run)}
    path = tmp_path / "seed1.json"
    path.write_text(json.dumps({"meta": meta}))
    assert benchmark_store.staleness(run, path) is None
    del meta["code_hash_scheme"]
    path.write_text(json.dumps({"meta": meta}))
    assert "python scripts/migrate_code_hash.py" in benchmark_store.staleness(run, path)


def test_scheme_3_covers_the_local_modules_a_script_imports_and_their_own(tmp_path):
    (tmp_path / "helper.py").write_text("from deeper import g\n" + SNIPPET)
    (tmp_path / "deeper.py").write_text("def g():\n    return 1\n")
    (tmp_path / "train.py").write_text("import json\nfrom helper import f\n\nprint(json.dumps(f(1)))\n")
    (tmp_path / "alone.py").write_text(SNIPPET)
    train = tmp_path / "train.py"
    # json is not local
    assert code_hash.local_modules(train) == {"deeper": tmp_path / "deeper.py", "helper": tmp_path / "helper.py"}
    # a script alone keeps its scheme-2 hash
    assert code_hash.tree_sha256(tmp_path / "alone.py") == code_hash.code_sha256(SNIPPET)
    before = code_hash.tree_sha256(train)
    (tmp_path / "helper.py").write_text("from deeper import g\n" + SNIPPET.replace('"""help"""', "# a comment"))
    assert code_hash.tree_sha256(train) == before  # docstrings and comments of a module are not code either
    (tmp_path / "deeper.py").write_text("def g():\n    return 2\n")
    assert code_hash.tree_sha256(train) != before  # one token two imports away
    assert code_hash.local_modules(ROOT / "capo_discrete.py") == {
        "harness": ROOT / "harness.py",
        "machinery": ROOT / "machinery.py",
    }


def test_a_run_of_other_code_says_that_a_proof_can_rekey_it(tmp_path):
    run = benchmark_plan.Run("CartPole-v1", "ppo", 1, "ppo_discrete.py", ())
    meta = {**benchmark_store.fingerprint(run), "script_code_sha256": "ab" * 32, "code_hash_scheme": 2}
    path = tmp_path / "seed1.json"
    path.write_text(json.dumps({"meta": meta}))
    assert benchmark_store.staleness(run, path) == (
        "made by another version of ppo_discrete.py (its code differs; scripts/rekey.py "
        "re-keys the runs of a version proven to train alike)"
    )
