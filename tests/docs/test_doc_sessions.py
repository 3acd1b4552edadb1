"""The documented first steps, run as written.

The shell blocks under cli.md "Typical use", api.md "A first session", the README's REST
session and operator.md's fake-autopilot section are extracted from the documents and run
with bash (``-eu -o pipefail``: a failing command fails the block) in a temporary directory
that holds the checkout's ``gcs/scenarios``: the real ``gcs`` CLI, a real ``gcs serve`` on
127.0.0.1, the real fake autopilot and curl. The only thing the test chooses is the ports,
through the ``PORT`` and ``MAV_PORT`` variables the blocks themselves use (free ones, so that
the blocks run side by side and beside other tests; the documented defaults are 8000 and
14550). The four run at once, so the module takes about as long as the longest (the CLI's).

operator.md's PX4 and ArduCopter SITL sections run the same way (``slow``) against the real
autopilots when their builds are there: ``GCS_SITL_DIR``, or ``../shared/sitl`` beside the
checkout, laid out as ``px4/bin/px4``, ``px4/etc/``, ``ardupilot/arducopter`` and
``ardupilot/copter.parm``.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
BIN = Path(sys.executable).parent

# name: (document, heading, what the block's output must show)
SESSIONS = {
    "cli-typical-use": (DOCS / "cli.md", "## Typical use",
                        ["certified feasible", "outcome: completed", "land done"]),
    "api-first-session": (DOCS / "api.md", "## A first session",
                          ['"status":"succeeded","message":"completed', '"connected":true']),
    "readme-rest-session": (ROOT / "README.md", "## REST API",
                            ['"status":"succeeded","message":"completed', '"peak":{"position_m"']),
    "operator-fake": (DOCS / "operator.md", "## 2. On the fake autopilot",
                      ["certified feasible", "outcome: completed"]),
}
SITL_SESSIONS = {
    "px4": (DOCS / "operator.md", "## 3. PX4 in SITL (SIH)", ["outcome: completed (px4)", "land done"]),
    "ardupilot": (DOCS / "operator.md", "## 4. ArduPilot in SITL",
                  ["outcome: completed (ardupilot)", "land done"]),
}
SHELL_INFO = {"", "sh", "bash", "shell"}


def section(text: str, heading: str) -> str:
    """The body under ``heading`` (a whole line) up to the next heading of its level or above."""
    level = len(heading) - len(heading.lstrip("#"))
    lines = text.splitlines()
    assert heading in lines, f"no heading {heading!r}"
    body, fenced = [], False
    for line in lines[lines.index(heading) + 1:]:
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(rf"^#{{1,{level}}} ", line):
            break
        body.append(line)
    return "\n".join(body)


def shell_blocks(body: str) -> list[str]:
    """The fenced blocks marked sh/bash/shell (or unmarked), and the indented blocks (four
    spaces, after a blank line), in order."""
    blocks: list[str] = []
    current: list[str] = []
    fence: str | None = None
    indented: list[str] = []
    previous_blank = True
    for line in [*body.splitlines(), ""]:
        if fence is not None:
            if line.strip() == "```":
                if fence in SHELL_INFO:
                    blocks.append("\n".join(current))
                fence, current = None, []
                line = ""  # an indented block may follow a fence at once
            else:
                current.append(line)
        elif line.startswith("    ") and (indented or previous_blank):
            indented.append(line[4:])
        else:
            if indented:
                blocks.append("\n".join(indented))
                indented = []
            if line.startswith("```"):
                fence = line[3:].strip()
        previous_blank = line.strip() == ""
    return blocks


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass
class Run:
    """One document's blocks running as a bash script in a directory of their own."""

    name: str
    workdir: Path
    process: subprocess.Popen[bytes]
    output: Path
    expected: list[str]
    started: float

    def finish(self, timeout_s: float) -> tuple[int | None, str]:
        """Wait for the script, then stop whatever it left running (its own process group)."""
        try:
            code: int | None = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            code = None
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.process.pid, sig)
            except ProcessLookupError:
                break  # nothing left in the group
            time.sleep(0.5)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=5)
        return code, self.output.read_text(errors="replace")


def start(name: str, document: Path, heading: str, expected: list[str], workdir: Path,
          extra_env: dict[str, str] | None = None) -> Run:
    blocks = shell_blocks(section(document.read_text(), heading))
    assert blocks, f"{document.name} has no shell block under {heading!r}"
    workdir.mkdir(parents=True)
    (workdir / "gcs").mkdir()
    (workdir / "gcs" / "scenarios").symlink_to(ROOT / "gcs" / "scenarios")
    script = workdir / "session.sh"
    script.write_text("\n".join(blocks) + "\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("GCS_")}
    env.update({"PATH": f"{BIN}{os.pathsep}{env.get('PATH', '')}",
                "PORT": str(free_port(socket.SOCK_STREAM)), "MAV_PORT": str(free_port(socket.SOCK_DGRAM)),
                **(extra_env or {})})
    output = workdir / "output.txt"
    with open(output, "wb") as out:
        process = subprocess.Popen(["bash", "-eu", "-o", "pipefail", str(script)], cwd=workdir, env=env,
                                   stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                   start_new_session=True)
    return Run(name, workdir, process, output, expected, time.monotonic())


def check(run: Run, *, timeout_s: float) -> None:
    code, text = run.finish(timeout_s)
    tail = "\n".join(text.splitlines()[-40:])
    assert code is not None, f"{run.name}: still running after {timeout_s:.0f} s:\n{tail}"
    assert code == 0, f"{run.name}: exit {code}:\n{tail}"
    missing = [e for e in run.expected if e not in text]
    assert not missing, f"{run.name}: the output lacks {missing}:\n{tail}"


def test_blocks_are_found_as_a_reader_sees_them():
    body = section("# T\n## A\ntext\n```sh\na 1\n```\n    b 2\n    c 3\n\n```json\n{}\n```\n"
                   "### A.1\n```\nd 4\n```\n## B\n```sh\ne 5\n```\n", "## A")
    assert shell_blocks(body) == ["a 1", "b 2\nc 3", "d 4"]


def test_the_documented_sessions_run_as_written(tmp_path):
    """All four at once (one test, so that a parallel runner keeps them together), each
    judged on its own."""
    runs: list[Run] = []
    failures = []
    try:
        for name, (doc, heading, expected) in SESSIONS.items():
            runs.append(start(name, doc, heading, expected, tmp_path / name))
        for run in runs:
            try:
                check(run, timeout_s=max(1.0, 150.0 - (time.monotonic() - run.started)))
            except AssertionError as exc:
                failures.append(str(exc))
    finally:
        for run in runs:
            run.finish(0)
    for picture in ("plan.png", "simulate.png"):
        path = tmp_path / "cli-typical-use" / picture
        if not (path.exists() and path.stat().st_size > 1000):
            failures.append(f"cli-typical-use: {picture} was not drawn")
    assert not failures, "\n\n".join(failures)


def _sitl_dir() -> Path:
    root = Path(os.environ.get("GCS_SITL_DIR") or ROOT.parent / "shared" / "sitl")
    if not (root / "px4" / "bin" / "px4").is_file() or not (root / "ardupilot" / "arducopter").is_file():
        if os.environ.get("GCS_REQUIRE_SITL") == "1":
            pytest.fail(f"GCS_REQUIRE_SITL=1 but there are no SITL builds under {root}")
        pytest.skip(f"no PX4 and ArduCopter SITL builds under {root} (set GCS_SITL_DIR)")
    return root


def _need_free(ports: list[tuple[int, int]]) -> None:
    """The fixed ports the documented SITL commands use (instance 0, GCS port 14550)."""
    for port, kind in ports:
        with socket.socket(socket.AF_INET, kind) as sock:
            try:
                sock.bind(("0.0.0.0", port))
            except OSError:
                pytest.skip(f"port {port} is taken: the documented SITL command uses it")


def _socket_in_use(path: Path) -> bool:
    """A process answers on the UNIX socket (PX4's daemon socket of an instance)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        try:
            sock.connect(str(path))
        except OSError:
            return False
        return True


def _px4_build(sitl: Path, where: Path) -> Path:
    """A PX4 build directory as ``make px4_sitl_default`` leaves it (``bin/px4``, its
    ``px4-*`` command links, ``etc/``) made of the SITL directory's files."""
    build = where / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    (build / "bin" / "px4").symlink_to(sitl / "px4" / "bin" / "px4")
    for entry in (sitl / "px4" / "bin").iterdir():
        if entry.name.startswith("px4-"):
            if entry.name.endswith(".sh"):
                (build / "bin" / entry.name).write_bytes(entry.read_bytes())
            else:
                (build / "bin" / entry.name).symlink_to("px4")
    (build / "etc").symlink_to(sitl / "px4" / "etc")
    return build


@pytest.mark.slow
@pytest.mark.parametrize("flavor", list(SITL_SESSIONS))
def test_the_documented_sitl_session_runs_as_written(tmp_path, flavor):
    sitl = _sitl_dir()
    if flavor == "px4":
        _need_free([(14550, socket.SOCK_DGRAM), *((p, socket.SOCK_DGRAM) for p in (18570, 14580, 14280, 13030, 19450))])
        if _socket_in_use(Path("/tmp/px4-sock-0")):
            pytest.skip("a PX4 instance 0 is running (/tmp/px4-sock-0 answers)")
        env = {"PX4_DIR": str(_px4_build(sitl, tmp_path / "build"))}
    else:
        _need_free([(14550, socket.SOCK_DGRAM), (5501, socket.SOCK_DGRAM)])
        env = {"ARDUPILOT_DIR": str(sitl / "ardupilot")}
    doc, heading, expected = SITL_SESSIONS[flavor]
    check(start(flavor, doc, heading, expected, tmp_path / "run", env), timeout_s=420.0)
