"""Imports run one way (docs/architecture.md, "Layout"): the test parses every module's imports.

- ``policy/`` and ``baselines/`` (the models) import no simulator, file format, training or
  deployment code;
- ``envs/`` and ``data/`` import no model, training or deployment code, and ``envs/`` no
  ``data/`` (``data/`` builds on ``envs/``);
- ``deploy/`` imports no training code and no simulator;
- ``experiments/`` (grids, sweeps, their statistics) may import every room, and no room imports it;
- the shared base (``keys.py``, ``seeds.py``, ``files.py``, ``benchmarking.py``) imports no room;
- nothing in ``rcp_modules`` imports the scripts around it (recipes, export, benchmarks, ...).
"""

from __future__ import annotations

import ast
import importlib.util
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROOMS = {"policy", "baselines", "envs", "data", "train", "deploy", "experiments"}
BASE = {"keys", "seeds", "files", "benchmarking"}
FORBIDDEN = {
    "policy": {"baselines", "envs", "data", "train", "deploy", "experiments"},
    "baselines": {"envs", "data", "train", "deploy", "experiments"},
    "envs": {"policy", "baselines", "data", "train", "deploy", "experiments"},
    "data": {"policy", "baselines", "train", "deploy", "experiments"},
    "deploy": {"train", "envs", "experiments"},
    "train": {"experiments"},
    "experiments": set(),
    **{name: ROOMS for name in BASE},
}
SCRIPT_DIRS = ("recipes", "export", "benchmarks", "scripts", "tests")
IMPORT_FUNCTIONS = {"import_module", "__import__"}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, root: Path) -> Iterator[tuple[int, str]]:
    """``(line, dotted name)`` of every import in a file: top level or inside a function,
    absolute or relative, ``from a import b`` as both ``a`` and ``a.b``, and
    ``importlib.import_module("...")`` with a literal name."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            target = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - (node.level - 1)])
                target = f"{base}.{target}" if target else base
            yield node.lineno, target
            for alias in node.names:
                yield node.lineno, f"{target}.{alias.name}"
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            first = node.args[0]
            if (
                called in IMPORT_FUNCTIONS
                and isinstance(first, ast.Constant)
                and isinstance(first.value, str)
            ):
                yield node.lineno, first.value


def script_modules(root: Path) -> set[str]:
    """Names under which the scripts around the library could be imported."""
    names = set(SCRIPT_DIRS)
    for folder in SCRIPT_DIRS:
        for path in (root / folder).glob("*.py") if (root / folder).is_dir() else []:
            spec = importlib.util.find_spec(path.stem) if path.stem.isidentifier() else None
            if spec is None or root in Path(spec.origin or root).parents:
                names.add(path.stem)
    return names


def layering_violations(root: Path) -> list[str]:
    """Every import in ``root/rcp_modules`` that breaks the layering, as ``file:line: reason``."""
    scripts = script_modules(root)
    violations: dict[tuple[Path, int], str] = {}
    for path in sorted((root / "rcp_modules").rglob("*.py")):
        parts = module_name(path, root).split(".")
        room = parts[1] if len(parts) > 1 else "__init__"
        where = path.relative_to(root)
        if room not in FORBIDDEN and room != "__init__":
            violations[where, 0] = (
                f"{where}: in no room ({', '.join(sorted(ROOMS))}) and not {', '.join(sorted(BASE))}"
            )
            continue
        for line, target in imported_modules(path, root):
            head, *rest = target.split(".")
            if head in scripts:
                reason = f"imports {target} (scripts import the library, not the other way)"
            elif head == "rcp_modules" and rest and rest[0] in FORBIDDEN.get(room, set()):
                reason = f"{room} imports {target}"
            else:
                continue
            violations.setdefault((where, line), f"{where}:{line}: {reason}")
    return list(violations.values())


def test_the_library_follows_the_layering():
    assert layering_violations(ROOT) == []


def test_every_room_has_its_rule():
    found = {p.name for p in (ROOT / "rcp_modules").iterdir() if (p / "__init__.py").is_file()}
    assert found == ROOMS


def write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_check_reports_each_kind_of_wrong_import(tmp_path):
    write(
        tmp_path,
        {
            "rcp_modules/__init__.py": "from rcp_modules.policy.cascade import A\n",
            "rcp_modules/keys.py": "from rcp_modules.policy import tree\n",
            "rcp_modules/policy/__init__.py": "",
            "rcp_modules/policy/cascade.py": (
                "import torch\n"
                "from rcp_modules.keys import ACTION\n"
                "from rcp_modules.policy.tree import CascadeTree\n"
                "from ..envs import RobosuiteEnv\n"
                "def lazy():\n"
                "    from rcp_modules.train.trainer import Trainer\n"
            ),
            "rcp_modules/policy/tree.py": "from rcp_modules import deploy\n",
            "rcp_modules/envs/__init__.py": "",
            "rcp_modules/envs/env.py": "import importlib\nimportlib.import_module('rcp_modules.data.x')\n",
            "rcp_modules/data/__init__.py": "from rcp_modules.envs import env\n",
            "rcp_modules/data/buffer.py": "import rcp_modules.baselines.act\n",
            "rcp_modules/train/__init__.py": "from rcp_modules.deploy import export\n",
            "rcp_modules/train/recipe.py": "import recipes.bc_rcp\nfrom to_onnx import main\n",
            "rcp_modules/train/grid.py": "from rcp_modules.experiments.grid import Grid\n",
            "rcp_modules/experiments/__init__.py": "",
            "rcp_modules/experiments/sweep.py": (
                "from rcp_modules.train.recipe import run\nfrom rcp_modules.deploy import export\n"
            ),
            "rcp_modules/deploy/__init__.py": "",
            "rcp_modules/deploy/export.py": "from . import policy\nfrom rcp_modules.train import recipe\n",
            "rcp_modules/baselines/__init__.py": "",
            "rcp_modules/flat.py": "",
            "export/to_onnx.py": "",
        },
    )
    assert layering_violations(tmp_path) == [
        "rcp_modules/data/buffer.py:1: data imports rcp_modules.baselines.act",
        "rcp_modules/deploy/export.py:2: deploy imports rcp_modules.train",
        "rcp_modules/envs/env.py:2: envs imports rcp_modules.data.x",
        "rcp_modules/flat.py: in no room (baselines, data, deploy, envs, experiments, policy, "
        "train) and not benchmarking, files, keys, seeds",
        "rcp_modules/keys.py:1: keys imports rcp_modules.policy",
        "rcp_modules/policy/cascade.py:4: policy imports rcp_modules.envs",
        "rcp_modules/policy/cascade.py:6: policy imports rcp_modules.train.trainer",
        "rcp_modules/policy/tree.py:1: policy imports rcp_modules.deploy",
        "rcp_modules/train/grid.py:1: train imports rcp_modules.experiments.grid",
        "rcp_modules/train/recipe.py:1: imports recipes.bc_rcp (scripts import the library, not the other way)",
        "rcp_modules/train/recipe.py:2: imports to_onnx (scripts import the library, not the other way)",
    ]
