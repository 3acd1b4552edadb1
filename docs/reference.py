"""Generate the reference parts of docs/cli.md and docs/api.md from the code itself.

``python docs/reference.py`` rewrites the block between the ``<!-- generated -->`` and
``<!-- end generated -->`` markers of each file: the CLI reference from click (every command,
argument and option with its help), and the endpoint table from the app's OpenAPI schema plus
the websocket. tests/docs/test_docs.py fails when either file is out of date.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import click
from starlette.routing import WebSocketRoute

DOCS = Path(__file__).resolve().parent
BEGIN, END = "<!-- generated -->", "<!-- end generated -->"
METHODS = ("get", "post", "put", "patch", "delete")


def cli_commands() -> list[tuple[str, click.Command]]:
    """``[("plan", command), ...]``: every subcommand of ``gcs``, sorted by name."""
    from gcs.cli import main

    ctx = click.Context(main, info_name="gcs")
    return [(name, main.get_command(ctx, name)) for name in main.list_commands(ctx)]


def _help(command: click.Command, name: str) -> str:
    ctx = click.Context(command, info_name=f"gcs {name}", terminal_width=100, max_content_width=100)
    return command.get_help(ctx)


def cli_reference() -> str:
    """Markdown: one section per command, its ``--help`` verbatim."""
    parts = []
    for name, command in cli_commands():
        parts.append(f"### gcs {name}\n\n```text\n{_help(command, name)}\n```\n")
    return "\n".join(parts)


def api_endpoints() -> list[tuple[str, str, str]]:
    """``[(METHOD, path, summary), ...]`` of every HTTP endpoint in the OpenAPI schema and the
    websocket, in the schema's order."""
    from gcs.api.main import create_app

    app = create_app()
    rows = []
    for path, item in app.openapi()["paths"].items():
        for method in METHODS:
            if method in item:
                op = item[method]
                summary = op.get("summary", "")
                rows.append((method.upper(), path, summary))
    rows += [("WS", path, "Stream") for path in _websockets(app.routes, "")]
    return rows


def _websockets(routes: list, prefix: str) -> list[str]:
    """Websocket paths (OpenAPI has none), through included routers: FastAPI up to 0.11x copies
    routes into the app, later versions keep them in the included router."""
    paths = []
    for route in routes:
        if isinstance(route, WebSocketRoute):
            paths.append(prefix + route.path)
        elif hasattr(route, "original_router"):
            paths += _websockets(route.original_router.routes, prefix + route.include_context.prefix)
    return paths


def api_reference() -> str:
    lines = ["| method | path | what |", "| --- | --- | --- |"]
    for method, path, summary in api_endpoints():
        lines.append(f"| `{method}` | `{path}` | {summary.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def generated_block(text: str) -> str:
    """The text between the markers of a docs file."""
    match = re.search(re.escape(BEGIN) + r"\n(.*?)" + re.escape(END), text, flags=re.S)
    if match is None:
        raise ValueError(f"no {BEGIN} ... {END} block")
    return match.group(1)


def rewrite(path: Path, block: str) -> None:
    text = path.read_text()
    old = generated_block(text)
    path.write_text(text.replace(f"{BEGIN}\n{old}{END}", f"{BEGIN}\n{block}{END}"))


if __name__ == "__main__":
    rewrite(DOCS / "cli.md", cli_reference())
    rewrite(DOCS / "api.md", api_reference())
    sys.exit(0)
