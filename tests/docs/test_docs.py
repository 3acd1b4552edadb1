"""The docs/ that ship with the project: every endpoint and every CLI option is documented,
the generated reference blocks are current, and no document points outside the project."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def _reference():
    spec = importlib.util.spec_from_file_location("docs_reference", DOCS / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


reference = _reference()


def _sections(text: str, level: str) -> dict[str, str]:
    """``{heading: body}`` of the headings at ``level`` ("##", "###")."""
    parts = re.split(rf"^{level} (.+)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def test_every_endpoint_is_in_the_table_and_has_a_section_in_the_guide():
    text = (DOCS / "api.md").read_text()
    table = reference.generated_block(text)
    guide = _sections(text, "###")
    endpoints = reference.api_endpoints()
    assert len(endpoints) >= 30
    missing_table = [f"{m} {p}" for m, p, _ in endpoints if f"| `{m}` | `{p}` |" not in table]
    missing_guide = [f"{m} {p}" for m, p, _ in endpoints if f"{m} {p}" not in guide]
    assert not missing_table, f"docs/api.md table lacks {missing_table}: run python docs/reference.py"
    assert not missing_guide, f"docs/api.md has no '### METHOD path' section for {missing_guide}"
    known = {f"{m} {p}" for m, p, _ in endpoints}
    stale = [h for h in guide if re.match(r"^(GET|POST|PUT|PATCH|DELETE|WS) /", h) and h not in known]
    assert not stale, f"docs/api.md documents endpoints the service does not have: {stale}"


def test_the_api_table_is_current():
    text = (DOCS / "api.md").read_text()
    assert reference.generated_block(text) == reference.api_reference(), "run python docs/reference.py"


def test_every_cli_command_and_option_is_in_cli_md():
    text = (DOCS / "cli.md").read_text()
    sections = _sections(text, "###")
    missing = []
    for name, command in reference.cli_commands():
        body = sections.get(f"gcs {name}")
        if body is None:
            missing.append(f"gcs {name}")
            continue
        for param in command.params:
            for opt in [*param.opts, *param.secondary_opts]:
                if opt.startswith("-") and not re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", body):
                    missing.append(f"gcs {name} {opt}")
            if not param.opts[0].startswith("-"):  # an argument: its metavar or each of its choices
                words = getattr(param.type, "choices", None) or [param.human_readable_name]
                missing += [f"gcs {name} argument {w}" for w in words if str(w).upper() not in body.upper()]
    assert not missing, f"docs/cli.md lacks {missing}: run python docs/reference.py"


def test_the_cli_reference_is_current():
    text = (DOCS / "cli.md").read_text()
    assert reference.generated_block(text) == reference.cli_reference(), "run python docs/reference.py"


@pytest.mark.parametrize("name", ["api.md", "cli.md", "formats.md", "maths.md", "operator.md", "architecture.md", "README.md"])
def test_documents_exist_and_link_only_inside_the_project(name):
    path = DOCS / name
    text = path.read_text()
    assert "../shared" not in text and "DESIGN.md" not in text and "thesis.txt" not in text
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if re.match(r"^[a-z]+://", target):
            continue
        assert (path.parent / target).resolve().exists(), f"{name} links to missing {target}"


def test_anchors_named_in_links_exist():
    """``[x](file.md#anchor)``: the file has a heading that GitHub turns into ``anchor``."""
    def anchors(md: str) -> set[str]:
        heads = re.findall(r"^#+ (.+)$", md, flags=re.M)
        return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}

    for path in [*DOCS.glob("*.md"), ROOT / "README.md"]:
        for target, anchor in re.findall(r"\]\(([^)#\s]*)#([^)\s]+)\)", path.read_text()):
            file = (path.parent / target) if target else path
            if file.suffix == ".md" and file.exists():
                assert anchor in anchors(file.read_text()), f"{path.name}: no #{anchor} in {file.name}"


def test_every_option_shown_on_a_gcs_command_line_exists():
    """A ``gcs CMD ... --opt`` in the README or docs/ names an option CMD really has."""
    commands = dict(reference.cli_commands())
    wrong = []
    for path in [ROOT / "README.md", *DOCS.glob("*.md")]:
        for line in path.read_text().splitlines():
            for match in re.finditer(r"\bgcs ([a-z-]+)([^`|]*)", line):
                command = commands.get(match.group(1))
                if command is None:
                    continue
                known = {o for p in command.params for o in [*p.opts, *p.secondary_opts]} | {"--help"}
                wrong += [f"{path.name}: gcs {match.group(1)} {opt}"
                          for opt in re.findall(r"(?<![\w-])--?[a-zA-Z][\w-]*", match.group(2)) if opt not in known]
    assert not wrong, f"options that --help does not list: {wrong}"


PRODUCT = ["gcs", "planner", "estimator", "sitl_fixtures", "docs", "README.md", "pyproject.toml"]
OUTSIDE = re.compile(r"DESIGN\.md|STYLE\.md|thesis\.txt|\.\./shared")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".json", ".html", ".js", ".css", ".ini", ".mako", ".cfg", ".yaml"}


def _files(*names: str):
    for name in names:
        path = ROOT / name
        if path.is_file():
            yield path
        else:
            yield from (p for p in sorted(path.rglob("*")) if p.is_file() and p.suffix in TEXT_SUFFIXES
                        and "__pycache__" not in p.parts)


def test_no_product_file_refers_outside_the_project():
    """gcs/, planner/, estimator/, sitl_fixtures/, docs/, README.md and pyproject.toml stand alone."""
    hits = [f"{p.relative_to(ROOT)}:{n}: {line.strip()}"
            for p in _files(*PRODUCT)
            for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if OUTSIDE.search(line)]
    assert not hits, "files citing something outside the project:\n" + "\n".join(hits)


def test_tests_and_benchmarks_use_only_the_sitl_and_scenarios_beside_the_checkout():
    """tests/ and benchmarks/ may name ../shared/sitl and ../shared/scenarios (skipping when absent), nothing else."""
    allowed = re.compile(r"\.\./shared/(sitl|scenarios)\b")
    hits = []
    for path in _files("tests", "benchmarks"):
        if path == Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(allowed.sub("", line)):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not hits, "tests/benchmarks citing something outside the project:\n" + "\n".join(hits)


def test_docs_anchors_cited_in_code_exist():
    """A docstring's ``docs/<name>.md#<anchor>`` names a heading that exists in that document."""
    heads = {p.name: {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
                      for h in re.findall(r"^#+ (.+)$", p.read_text(), flags=re.M)} for p in DOCS.glob("*.md")}
    wrong = []
    for path in _files("gcs", "planner", "estimator", "sitl_fixtures", "tests", "benchmarks"):
        for doc, anchor in re.findall(r"docs/([\w-]+\.md)(?:#([\w-]+))?", path.read_text(errors="replace")):
            if doc not in heads or (anchor and anchor not in heads[doc]):
                wrong.append(f"{path.relative_to(ROOT)}: docs/{doc}{'#' + anchor if anchor else ''}")
    assert not wrong, f"citations of missing documents or headings: {wrong}"
