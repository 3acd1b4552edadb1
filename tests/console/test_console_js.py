"""The console's pure JavaScript modules under Node's own test runner (``node --test``): one
pytest test per ``*.test.mjs`` file here, failing with Node's report. The modules are plain ``.js``
ES modules with no package.json (the browser loads them as they are): Node reads them as such
from 20.19 on (module syntax detection); an older Node skips, saying so."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
JS_TESTS = sorted(HERE.glob("*.test.mjs"))
NODE_AT_LEAST = (20, 19)


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.skip("the console's JavaScript unit tests need Node.js 20.19 or later (apt-get install -y nodejs)")
    version = subprocess.run([node, "--version"], capture_output=True, text=True, timeout=30).stdout.strip()
    found = re.match(r"v(\d+)\.(\d+)", version)
    if found is None or (int(found[1]), int(found[2])) < NODE_AT_LEAST:
        pytest.skip(f"the console's JavaScript unit tests need Node.js 20.19 or later (ES module detection), "
                    f"found {version or 'no version'}")
    return node


@pytest.mark.parametrize("path", JS_TESTS, ids=[p.name for p in JS_TESTS])
def test_javascript_unit_tests_pass_under_node(path: Path) -> None:
    run = subprocess.run([_node(), "--test", str(path)], capture_output=True, text=True, timeout=60, cwd=HERE)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert "# fail 0" in run.stdout and "# pass 0" not in run.stdout, run.stdout[-2000:]
