"""The `gcs` command line.

Each subcommand lives in its own module and is imported only when it runs, so
`gcs plan` does not pay for FastAPI or pymavlink and a broken optional module
cannot break the others.
"""

from __future__ import annotations

import importlib
import importlib.util

import click

# name -> "module:attribute" of a click.Command
SUBCOMMANDS: dict[str, str] = {
    "plan": "gcs.cli.plan_cmd:plan",
    "mission": "gcs.cli.mission_cmd:mission",
    "simulate": "gcs.cli.simulate_cmd:simulate",
    "campaign": "gcs.cli.campaign_cmd:campaign",
    "fly": "gcs.cli.fly_cmd:fly",
    "vehicle-limits": "gcs.cli.vehicle_cmd:vehicle_limits",
    "vehicle": "gcs.cli.vehicle_cmd:vehicle",
    "fake-autopilot": "gcs.cli.fake_cmd:fake_autopilot",
    "serve": "gcs.cli.serve_cmd:serve",
    "demo": "gcs.cli.demo_cmd:demo",
    "credentials": "gcs.cli.credentials_cmd:credentials",
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(name for name in SUBCOMMANDS if _available(name))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = SUBCOMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                return None
            raise
        return getattr(module, attr)


def _available(name: str) -> bool:
    module_name = SUBCOMMANDS[name].split(":")[0]
    return importlib.util.find_spec(module_name) is not None


@click.group(cls=LazyGroup)
@click.version_option(package_name="search-gcs")
def main() -> None:
    """Plan, simulate and fly certified search trajectories."""
