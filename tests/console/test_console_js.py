"""The console's pure JavaScript modules under Node's own test runner (``node --test``): one
pytest test per ``*.test.mjs`` file here, failing with Node's report."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
JS_TESTS = sorted(HERE.glob("*.test.mjs"))


@pytest.mark.parametrize("path", JS_TESTS, ids=[p.name for p in JS_TESTS])
def test_javascript_unit_tests_pass_under_node(path: Path) -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("the console's JavaScript unit tests need Node.js 20.19 or later (ES module detection) (apt-get install -y nodejs)")
    run = subprocess.run([node, "--test", str(path)], capture_output=True, text=True, timeout=60, cwd=HERE)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert "# fail 0" in run.stdout and "# pass 0" not in run.stdout, run.stdout[-2000:]
