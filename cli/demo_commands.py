"""`gneva demo`: the whole pipeline on built-in synthetic data."""

from __future__ import annotations

from pathlib import Path

import click
from gneva_cli.errors import reports_errors
from gneva_cli.options import NO_PROGRESS_BARS, SEED

from gneva_data.progress import Reporter


@click.command("demo")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("gneva_demo"),
    show_default=True,
    help="Output folder (raw data, cache, run, tables, figure).",
)
@click.option(
    "--minutes",
    type=float,
    default=8.0,
    show_default=True,
    help="Wall-time budget; training gets what the other steps leave.",
)
@SEED
@click.option("--vehicles", type=int, default=120, show_default=True, help="Vehicles per location.")
@click.option("--hidden-size", type=int, default=64, show_default=True, help="Model width.")
@NO_PROGRESS_BARS
@reports_errors
def demo(
    out: Path, minutes: float, seed: int, vehicles: int, hidden_size: int, progress: Reporter
) -> None:
    """Generate a synthetic INTERACTION-format dataset, then prep → split → train → eval → viz."""
    from gneva_model.experiments.demo import DemoOptions, run_demo

    options = DemoOptions(
        minutes=minutes, seed=seed, num_vehicles=vehicles, hidden_size=hidden_size
    )
    report = run_demo(out, options, progress=progress, echo=click.echo)
    click.echo("\n## Metrics on the synthetic val split (GNeVA vs constant-velocity baselines)\n")
    click.echo(report.eval_markdown)
    if report.exit_mass is not None:
        click.echo(
            "\n## Synthetic intersection: generator vs predicted probability per manoeuvre\n"
        )
        click.echo(report.exit_mass.to_markdown())
    click.echo(f"\nfigure: {report.figure}")
    click.echo(f"metrics JSON: {report.metrics_json}")
    click.echo(f"demo wall time: {report.wall_s:.0f} s (stages: {report.stage_seconds})")


COMMANDS: list[click.Command] = [demo]
