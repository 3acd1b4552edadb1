"""Each package's public face is pinned, and nothing outside planner reaches past it.

The faces are ``planner`` (what gcs uses), its layers ``planner.curves`` ... ``planner.evaluation``
(what white-box tests and benchmarks use), ``estimator``, ``sitl_fixtures`` and ``gcs.db``.
``public_surface.json`` beside this file is the pinned list: changing a face means changing it
too, on purpose. A module inside a layer (``planner/curves/certify.py``) is private: code outside
planner imports its names from the layer's face, and gcs only from ``planner`` itself.
"""

import ast
import importlib
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PINNED = json.loads((Path(__file__).with_name("public_surface.json")).read_text())


@pytest.mark.parametrize("package", sorted(PINNED))
def test_the_face_exports_exactly_the_pinned_names(package):
    module = importlib.import_module(package)
    assert sorted(module.__all__) == PINNED[package], (
        f"{package}.__all__ changed: update tests/house/public_surface.json if that is intended")
    missing = [name for name in module.__all__ if not hasattr(module, name)]
    assert missing == [], f"{package} lists names it does not have: {missing}"


def test_the_lazy_planner_face_agrees_with_its_type_checking_imports():
    """planner/__init__ loads its names on first use; its TYPE_CHECKING block is what mypy sees."""
    import planner

    tree = ast.parse((ROOT / "planner" / "__init__.py").read_text())
    typed: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in ast.walk(node):
                if isinstance(sub, ast.ImportFrom):
                    typed.update({a.name: sub.module for a in sub.names})
    assert typed == planner._LAYER_OF


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
    return out


def _python_files(*tops: str) -> list[Path]:
    return sorted(p for top in tops for p in (ROOT / top).rglob("*.py"))


def test_nothing_outside_planner_imports_a_private_planner_module():
    layers = {name for name in PINNED if name.startswith("planner.")}
    offenders = []
    for path in _python_files("gcs", "sitl_fixtures", "estimator", "benchmarks", "tests", "docs"):
        rel = path.relative_to(ROOT)
        for line, module in _imports(path):
            if not module.startswith("planner."):
                continue
            if module in layers and rel.parts[0] in ("tests", "benchmarks"):
                continue  # white-box tests and benchmarks may use a layer's face
            offenders.append(f"{rel}:{line} imports {module}")
    assert offenders == [], "\n".join(offenders)


def test_estimator_and_sitl_fixtures_import_nothing_of_planner_or_gcs():
    offenders = [f"{p.relative_to(ROOT)}:{line} imports {m}"
                 for p in _python_files("estimator", "sitl_fixtures")
                 for line, m in _imports(p) if m.split(".")[0] in ("planner", "gcs")]
    offenders += [f"{p.relative_to(ROOT)}:{line} imports {m}"
                  for p in _python_files("planner") for line, m in _imports(p) if m.split(".")[0] == "gcs"]
    assert offenders == [], "\n".join(offenders)


def test_planner_layers_import_only_the_layers_above_them():
    order = ["errors", "curves", "formats", "program", "patterns", "planning", "replanning", "evaluation"]
    offenders = []
    for path in _python_files("planner"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if len(parts) < 3:
            continue
        mine = order.index(parts[1])
        for line, module in _imports(path):
            pieces = module.split(".")
            if pieces[0] == "planner" and len(pieces) > 1 and pieces[1] in order and order.index(pieces[1]) > mine:
                offenders.append(f"{'/'.join(parts)}.py:{line} ({parts[1]}) imports {module}")
    assert offenders == [], "\n".join(offenders)
