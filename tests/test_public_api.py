"""What the scripts around the library import from it is public by name and documented, and the
library's modules and functions stay small (docs/architecture.md, "Layout" and "Sizes")."""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

from tests.test_layering import ROOT

SCRIPT_DIRS = ("benchmarks", "scripts", "export", "recipes")
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60


def script_imports(root: Path) -> dict[tuple[str, str], list[str]]:
    """``(module, name) -> [script, ...]`` for every ``from rcp_modules... import name`` in the
    scripts around the library, top level or inside a function."""
    found: dict[tuple[str, str], list[str]] = {}
    for folder in SCRIPT_DIRS:
        for path in sorted((root / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "rcp_modules"
                ):
                    for alias in node.names:
                        where = str(path.relative_to(root))
                        found.setdefault((node.module, alias.name), []).append(where)
    return found


def test_what_the_scripts_import_is_public_and_documented():
    problems = []
    for (module_name, name), scripts in sorted(script_imports(ROOT).items()):
        module = importlib.import_module(module_name)
        value = getattr(module, name, None)
        if inspect.ismodule(value):
            continue  # ``from rcp_modules.train import recipe``: the module is the API
        if name not in getattr(module, "__all__", ()):
            problems.append(f"{module_name}.{name} (imported by {scripts[0]}) is not in __all__")
        if (inspect.isclass(value) or inspect.isfunction(value)) and not inspect.getdoc(value):
            problems.append(f"{module_name}.{name} has no docstring")
    assert problems == []


def size_exceptions(architecture: str) -> set[str]:
    """``path`` and ``path:function`` entries of docs/architecture.md's "Sizes" table."""
    section = architecture.split("### Sizes", 1)[1].split("\n## ", 1)[0]
    return {
        f"{path}:{name}" if name else path
        for path, name in re.findall(
            r"^\| `(rcp_modules/[\w/]+\.py)`(?: `([\w.]+)`)? \|", section, re.M
        )
    }


def oversized(root: Path) -> set[str]:
    """Modules over :data:`MAX_MODULE_LINES` lines and functions over :data:`MAX_FUNCTION_LINES`,
    as ``path`` and ``path:Class.function``."""
    found = set()
    for path in sorted((root / "rcp_modules").rglob("*.py")):
        where = str(path.relative_to(root))
        source = path.read_text()
        if len(source.splitlines()) > MAX_MODULE_LINES:
            found.add(where)
        tree = ast.parse(source)
        for parent in ast.walk(tree):
            for node in ast.iter_child_nodes(parent):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    prefix = f"{parent.name}." if isinstance(parent, ast.ClassDef) else ""
                    if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                        found.add(f"{where}:{prefix}{node.name}")
    return found


def test_modules_and_functions_stay_small_or_say_why():
    documented = size_exceptions((ROOT / "docs" / "architecture.md").read_text())
    found = oversized(ROOT)
    assert found - documented == set(), "split these, or say why in docs/architecture.md"
    assert documented - found == set(), "these are small now: drop them from the table"


def test_the_size_check_finds_long_modules_and_functions(tmp_path):
    package = tmp_path / "rcp_modules"
    package.mkdir()
    body = "".join(f"        x = {i}\n" for i in range(MAX_FUNCTION_LINES))
    (package / "long.py").write_text(f"class A:\n    def f(self):\n{body}")
    (package / "many.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (package / "fine.py").write_text("def g():\n    return 1\n")
    assert oversized(tmp_path) == {"rcp_modules/long.py:A.f", "rcp_modules/many.py"}
    table = "### Sizes\n\n| where | lines |\n|---|---|\n| `rcp_modules/long.py` `A.f` | 61 |\n"
    assert size_exceptions(table + "\n## Next\n| `rcp_modules/many.py` | 401 |\n") == {
        "rcp_modules/long.py:A.f"
    }


def test_config_resolution_loads_no_simulator():
    """``rcp_modules.train.run_config`` (and so ``benchmarks/latency.py`` and ``export/``'s
    config path) imports neither robosuite nor this project's env package."""
    import subprocess
    import sys

    code = (
        "import sys, rcp_modules.train.run_config; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'robosuite' "
        "or m.startswith('rcp_modules.envs')))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "[]"
