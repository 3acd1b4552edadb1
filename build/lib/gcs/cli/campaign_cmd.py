"""`gcs campaign CAMPAIGN.json`: a study of missions x planners x seeds, many simulated searches each."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click


def _load_spec(path: Path) -> Any:
    """The campaign JSON, with each mission given as a path (relative to the file) or a bundled
    scenario name (``detection-2-beta``) replaced by its mission object."""
    from importlib import resources

    scenarios = Path(str(resources.files("gcs").joinpath("scenarios")))
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise click.ClickException(f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise click.ClickException(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno}") from None
    if isinstance(data, dict) and isinstance(data.get("missions"), list):
        missions = []
        for i, item in enumerate(data["missions"]):
            if isinstance(item, str):
                candidates = [path.parent / item, scenarios / f"{item}.json", scenarios / "wide" / f"{item}.json"]
                found = next((c for c in candidates if c.is_file()), None)
                if found is None:
                    raise click.ClickException(f"{path}: missions[{i}]: no file {item!r} next to the campaign "
                                               "and no bundled scenario of that name")
                item = json.loads(found.read_text())
            missions.append(item)
        data["missions"] = missions
    return data


@click.command()
@click.argument("spec_path", metavar="CAMPAIGN.json", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), help="RESULT.json")
@click.option("--png", type=click.Path(dir_okay=False, path_type=Path), help="plot of detection shares and curves")
@click.option("--scheduler", envvar="GCS_DASK_SCHEDULER", metavar="tcp://HOST:PORT",
              help="run the tasks on this Dask cluster (default: $GCS_DASK_SCHEDULER, else local processes)")
@click.option("--workers", type=click.IntRange(1, 64), default=1, show_default=True,
              help="local processes when no scheduler is given (1: this process)")
def campaign(spec_path: Path, output: Path | None, png: Path | None, scheduler: str | None, workers: int) -> None:
    """Run CAMPAIGN.json: plan each mission with each planner, then simulate `runs` searches per seed.

    The result is the same bit for bit for the same file, on one core or on any number of
    processes or Dask workers (the batches and their seeds come from the file alone).
    """
    from tqdm import tqdm

    from gcs.campaigns import Mapper, ProcessMapper, run_on_cluster
    from planner import CampaignError, campaign_table, parse_campaign, run_campaign

    try:
        spec = parse_campaign(_load_spec(spec_path))
    except CampaignError as exc:
        click.echo(f"gcs campaign: rejected {spec_path}: {exc}", err=True)
        sys.exit(2)
    bars: dict[str, Any] = {}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            bars[stage] = tqdm(total=total, desc=stage, unit="task", disable=not sys.stderr.isatty(), file=sys.stderr)
        bars[stage].n = done
        bars[stage].refresh()

    def run(mapper: Mapper | None) -> dict[str, Any]:
        return run_campaign(spec, progress=progress) if mapper is None else run_campaign(spec, mapper=mapper,
                                                                                        progress=progress)

    try:
        if scheduler:
            result = run_on_cluster(scheduler, run)
            where = f"Dask cluster {scheduler}"
        elif workers > 1:
            with ProcessMapper(workers) as pool:
                result = run(pool)
            where = f"{workers} local processes"
        else:
            result = run(None)
            where = "this process"
    except RuntimeError as exc:
        click.echo(f"gcs campaign: {exc}", err=True)
        sys.exit(1)
    finally:
        for bar in bars.values():
            bar.close()
    if output is not None:
        tmp = output.with_suffix(output.suffix + ".tmp")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        tmp.replace(output)
    if png is not None:
        from gcs.campaign_plot import render_campaign_png

        render_campaign_png(result, png)
    click.echo(campaign_table(result))
    t = result["timing"]
    click.echo(f"{spec.name}: {result['tasks']} simulation tasks on {where}; planning {t['planning_s']:.1f} s, "
               f"simulating {t['simulating_s']:.1f} s")
