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
