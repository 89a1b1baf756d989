"""The code fingerprint of a script: the SHA-256 of what Python runs, the same under every Python 3.11+.

    python scripts/training/code_hash.py capo_discrete.py ppo_discrete.py     # prints "<sha256>  <file>" per file

Scheme 3 (`tree_sha256`) covers the script and every local module it imports (a module file beside it, such as
machinery.py, and in turn the local modules that one imports): the script's normalised code, then for each such
module in the order of its name a line `import NAME` and that module's normalised code. A script that imports no
local module keeps its scheme-2 hash, `code_sha256` of its source alone.

The fingerprint is taken from the script's syntax tree, so comments never reach it; docstrings and other bare strings
(the Args fields' help) are dropped, and the top-level functions and classes are sorted by name after the other
top-level statements, which keep their order. Any other change of the code, one token of an expression included,
changes it.

Why it is stable across Python versions: `ast.dump`'s text is not (3.12 adds `type_params` to every function and
class, 3.13 stops printing empty fields), so the tree is written out here by `canonical`, which names each node by its
class and each field by its name and leaves out every field that is None or an empty list. A field a newer Python adds
is empty wherever the code does not use the syntax it describes, and an empty field is absent from the text whether
the Python printing it knows that field or not. Line numbers and other positions are attributes, not fields, and are
never written. Standard library only, so any interpreter can run it (tests/test_code_hash.py runs it under each one
it finds).
"""

import ast
import hashlib
import sys
from pathlib import Path

DEFINITIONS = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
# recorded beside each hash; 2: the script alone; 1 (unrecorded): sha256(ast.dump(...)), whose text follows the Python version
CODE_HASH_SCHEME = 3


def canonical(node) -> str:
    """A node (or list of nodes, or constant) as text: `Class(field=value, ...)` without the empty fields."""
    if isinstance(node, ast.AST):
        parts = [
            f"{name}={canonical(value)}"
            for name in node._fields
            if (value := getattr(node, name, None)) is not None and not (isinstance(value, list) and not value)
        ]
        return f"{type(node).__name__}({', '.join(parts)})"
    if isinstance(node, list):
        return f"[{', '.join(map(canonical, node))}]"
    return repr(node)  # a constant's value, an identifier, an operator's kind string


def normalised_tree(source: str) -> ast.Module:
    """The script's syntax tree without docstrings or other bare strings, its top-level definitions sorted by name."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(getattr(node, "body", None), list):
            node.body = [
                s
                for s in node.body
                if not (
                    isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) and isinstance(s.value.value, str)
                )
            ] or [ast.Pass()]
    # stable: a redefinition stays after
    tree.body = [s for s in tree.body if not isinstance(s, DEFINITIONS)] + sorted(
        (s for s in tree.body if isinstance(s, DEFINITIONS)), key=lambda s: s.name
    )
    return tree


def normalised_code(source: str) -> str:
    """The code of a script as Python runs it, as version-independent text (the module docstring says what is left out)."""
    return canonical(normalised_tree(source))


def code_sha256(source: str) -> str:
    return hashlib.sha256(normalised_code(source).encode()).hexdigest()


def local_modules(path: Path) -> dict[str, Path]:
    """The modules beside `path` that its code imports (anywhere in it), and theirs in turn, by name."""
    found, todo = {}, [path]
    while todo:
        for node in ast.walk(ast.parse(todo.pop().read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                else []
            )
            for name in names:
                file = path.parent / f"{name.split('.')[0]}.py"
                if file.is_file() and file.resolve() != path.resolve() and name.split(".")[0] not in found:
                    found[name.split(".")[0]] = file
                    todo.append(file)
    return dict(sorted(found.items()))


def tree_sha256(path: Path) -> str:
    """Scheme 3: the script's code with that of every local module it imports (the module docstring says how)."""
    text = normalised_code(path.read_text()) + "".join(
        f"\nimport {name}\n{normalised_code(file.read_text())}" for name, file in local_modules(path).items()
    )
    return hashlib.sha256(text.encode()).hexdigest()


if __name__ == "__main__":
    for name in sys.argv[1:]:
        try:
            print(f"{tree_sha256(Path(name))}  {name}")
        except (OSError, SyntaxError, UnicodeDecodeError) as e:
            sys.exit(f"{name}: cannot be read as Python source ({e.__class__.__name__}: {e}).")
