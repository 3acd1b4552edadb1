"""Each package's public face is pinned, and nothing outside planner reaches past it.

The faces are ``planner`` (what gcs uses), its layers ``planner.curves`` ... ``planner.evaluation``
(what white-box tests and benchmarks use), ``estimator``, ``sitl_fixtures``, ``gcs.db`` and the
three layers of the vehicle side: ``gcs.link`` (the MAVLink client), ``gcs.flight`` (a flight on
it) and ``gcs.adaptive`` (replanning in flight).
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


LAZY_FACES = {"planner": "_LAYER_OF", "gcs.link": "_MODULE_OF", "gcs.flight": "_MODULE_OF",
              "gcs.adaptive": "_MODULE_OF"}
GCS_FACES = ("gcs.link", "gcs.flight", "gcs.adaptive")


@pytest.mark.parametrize("package", sorted(LAZY_FACES))
def test_a_lazy_face_agrees_with_its_type_checking_imports(package):
    """A lazy face loads its names on first use; its TYPE_CHECKING block is what mypy sees."""
    module = importlib.import_module(package)
    tree = ast.parse((ROOT / package.replace(".", "/") / "__init__.py").read_text())
    typed: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in ast.walk(node):
                if isinstance(sub, ast.ImportFrom):
                    # ``from gcs.link import commands`` names a submodule: its table says gcs.link.commands
                    typed.update({a.name: sub.module if sub.module != package else f"{package}.{a.name}"
                                  for a in sub.names})
    assert typed == getattr(module, LAZY_FACES[package])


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


def test_the_link_imports_nothing_of_planning_flights_or_the_service():
    """gcs/link is the MAVLink client: it reads on its own, below gcs.flight and gcs.adaptive
    (gcs.faces, the lazy-face helper every gcs face uses, is the one other gcs module it may import)."""
    offenders = [f"{p.relative_to(ROOT)}:{line} imports {m}"
                 for p in _python_files("gcs/link") for line, m in _imports(p)
                 if m.split(".")[0] in ("planner", "estimator")
                 or (m.startswith("gcs.") and m != "gcs.faces"
                     and not (m == "gcs.link" or m.startswith("gcs.link.")))]
    offenders += [f"{p.relative_to(ROOT)}:{line} imports {m}"
                  for p in _python_files("gcs/flight") for line, m in _imports(p)
                  if m.split(".")[0] == "planner" or m.startswith(("gcs.adaptive", "gcs.api", "gcs.cli"))]
    assert offenders == [], "\n".join(offenders)


def _from_imports(path: Path) -> list[tuple[int, str, list[str]]]:
    return [(node.lineno, node.module, [a.name for a in node.names])
            for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.ImportFrom) and node.module]


def test_code_outside_a_gcs_face_imports_from_the_face():
    """gcs code and benchmarks import ``from gcs.link import X`` (X on the face), never a module file;
    white-box tests may import a name the face does not export from its module, and only such a name."""
    faces = {name: set(PINNED[name]) for name in GCS_FACES}
    offenders = []
    for path in _python_files("gcs", "benchmarks", "tests"):
        rel = path.relative_to(ROOT)
        for line, module, names in _from_imports(path):
            for face, public in faces.items():
                if str(rel).startswith(face.replace(".", "/") + "/"):
                    continue  # inside the package: its own modules
                if module == face:
                    unknown = [n for n in names if n not in public and rel.parts[0] != "tests"]
                    offenders += [f"{rel}:{line} imports {n} from {face}, which does not export it" for n in unknown]
                elif module.startswith(face + "."):
                    wrong = [n for n in names if n in public or rel.parts[0] != "tests"]
                    offenders += [f"{rel}:{line} imports {n} from {module}: use {face}" for n in wrong]
    assert offenders == [], "\n".join(offenders)


def test_gcs_never_asks_which_autopilot_it_talks_to():
    """What differs between PX4 and ArduPilot is data on ``gcs.link.Flavor``: no ``== "px4"`` in gcs."""
    names = {"px4", "ardupilot"}
    offenders = []
    for path in _python_files("gcs"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                sides = [node.left, *node.comparators]
                if any(isinstance(s, ast.Constant) and s.value in names for s in sides):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    assert offenders == [], "\n".join(offenders)
