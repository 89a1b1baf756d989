"""What each script looks like to a reader: its reading order, its imports (no private torch API, no blanket warning
filter, nothing experimental at the top), and the torch that CI installs, as pyproject.toml declares it."""

import ast
import re
from pathlib import Path

import pytest
from conftest import SCRIPTS

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", SCRIPTS)
def test_reading_order(name):
    """Args (the environment, the budget and the seed first), the Agent, the algorithm's functions, the rollout loop, a
    main of at most 150 lines as ruff formats it (110 before the format: the same statements, one argument a line where
    a call runs past 120 columns), then the script's own argument checks: at most 560 lines; the machinery is
    machinery.py's."""
    source = (ROOT / f"{name}.py").read_text()
    tree = ast.parse(source)
    top = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    assert top["main"].end_lineno - top["main"].lineno + 1 <= 150 and len(source.splitlines()) <= 560
    order = [n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    assert (
        order.index("Args")
        < order.index("td_residuals")
        < order.index("collect")
        < order.index("main")
        < order.index("check_args")
    )
    assert not {"Seeds", "Experiment", "Rollout", "RunningMeanStd", "EnvpoolVecEnv"} & set(order)
    assert [n.target.id for n in top["Args"].body if isinstance(n, ast.AnnAssign)][:3] == [
        "env_id",
        "total_timesteps",
        "seed",
    ]
    names = [t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)]
    assert len(names) == len(set(names)), "a module constant is defined twice"


@pytest.mark.parametrize("name", SCRIPTS)
def test_no_private_torch_api_no_blanket_warning_filter_no_experimental_import_at_the_top(name):
    source = (ROOT / f"{name}.py").read_text()
    assert not re.search(r"torch\._[a-z]", source)
    assert not re.search(r"simplefilter\(\"ignore\"\)", source)
    top_imports = [n for n in ast.parse(source).body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not any("experimental" in ast.unparse(n) for n in top_imports)


def test_pyproject_declares_the_torch_ci_installs():
    pinned = re.search(r"torch==([\d.]+)", (ROOT / ".ci" / "run").read_text()).group(1)
    spec = re.search(r'"torch([^"]*)"', (ROOT / "pyproject.toml").read_text()).group(1)
    from packaging.specifiers import SpecifierSet

    assert pinned in SpecifierSet(spec) and "2.1.0" not in SpecifierSet(spec)


# --- the tools ---------------------------------------------------------------------------------------------------
PACKAGES = ("training", "sweep", "reporting", "omega")  # bottom first: each imports only those before it


def tool_imports() -> dict[str, set[str]]:
    """Each module of the tools' packages (as 'package.module') -> the tool modules it imports: other package modules,
    and entry points (scripts/*.py), anywhere in its body, TYPE_CHECKING blocks and function bodies included."""
    scripts = ROOT / "scripts"
    entries = {p.stem for p in scripts.glob("*.py")}
    graph = {}
    for package in PACKAGES:
        for path in sorted((scripts / package).glob("*.py")):
            names = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module:
                    names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
                elif isinstance(node, ast.Import):
                    names |= {a.name for a in node.names}
            modules = {f"{p}.{m.stem}" for p in PACKAGES for m in (scripts / p).glob("*.py")}
            graph[f"{package}.{path.stem}"] = {n for n in names if n in modules or n in entries}
    return graph


def test_the_tools_import_one_way_and_never_their_entry_points():
    graph = tool_imports()
    assert len(graph) >= 20 and "sweep.plan" in graph["sweep.store"]  # the graph is read, not empty
    rank = {p: i for i, p in enumerate(PACKAGES)}
    for module, deps in graph.items():
        entry_points = sorted(d for d in deps if "." not in d)
        assert not entry_points, f"{module} imports the entry point(s) {entry_points}: settings travel as arguments"
        for dep in deps:
            assert rank[dep.split(".")[0]] <= rank[module.split(".")[0]], f"{module} imports {dep}, a package above it"
    # no circle among the modules: a topological order exists
    done, todo = set(), dict(graph)
    while todo:
        ready = [m for m, deps in todo.items() if deps - {m} <= done]
        assert ready, f"import circle among {sorted(todo)}"
        done |= set(ready)
        for m in ready:
            del todo[m]


def test_no_tool_module_is_over_500_lines():
    lengths = {
        p.relative_to(ROOT).as_posix(): len(p.read_text().splitlines()) for p in (ROOT / "scripts").rglob("*.py")
    }
    assert len(lengths) >= 30
    assert {f: n for f, n in lengths.items() if n > 500} == {}
