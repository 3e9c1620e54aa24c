"""``gneva export``: samples (and a run's predictions) in formats of the field's tools."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
from gneva_cli.errors import reports_errors
from gneva_cli.options import CACHE, K, as_value

if TYPE_CHECKING:
    from gneva_model.export.foxglove_export import ExportOptions


@click.group("export")
def export() -> None:
    """Export cache samples for other tools (Foxglove)."""


@dataclass(frozen=True)
class FoxgloveCall:
    """One ``gneva export foxglove`` call, parsed: where, what (one options value), checks."""

    cache: Path
    out: Path
    options: ExportOptions
    no_validate: bool


def _foxglove_options(params: dict[str, Any]) -> FoxgloveCall:
    """The :class:`FoxgloveCall` of ``gneva export foxglove``'s click parameters."""
    from gneva_model.config import GoalSampling, fixed_sampling
    from gneva_model.export.foxglove_export import ExportOptions

    p = params
    k = p["k"]
    options = ExportOptions(
        split=p["split"],
        run=p["run"],
        history_steps=p["history_steps"],
        limit=p["limit"],
        sample_ids=list(p["sample_ids"]) or None,
        sampling=fixed_sampling(p["nms_radius_m"], p["nms_iou"], k) or GoalSampling(k=k),
        period_s=p["period_s"],
    )
    return FoxgloveCall(p["cache"], p["out"], options, p["no_validate"])


@export.command("foxglove")
@CACHE
@click.option("--split", default=None, help="Split (train/val/test or a named split) [all].")
@click.option("--run", "run", type=click.Path(path_type=Path), help="Run dir: add predictions.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Output .mcap file.")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="At most N samples.")
@click.option("--sample", "sample_ids", multiple=True, help="Only these sample ids (repeatable).")
@click.option("--history-steps", type=click.IntRange(min=1), help="Cut histories to N steps.")
@K
@click.option("--nms-radius-m", type=float, default=None, help="NMS radius (m) [model default].")
@click.option("--nms-iou", type=float, default=None, help="NMS IoU threshold [model default].")
@click.option(
    "--period-s", type=float, default=1.0, show_default=True, help="Log time between samples."
)
@click.option("--no-validate", is_flag=True, help="Skip reading the file back and validating.")
@reports_errors
@as_value(_foxglove_options)
def foxglove(call: FoxgloveCall) -> None:
    """One foxglove.SceneUpdate per sample (+ FrameTransform world→target, + density Grid).

    Open OUT in Foxglove (Open local file), add a 3D panel (display frame: world or target)
    and scrub the timeline: one sample per PERIOD_S seconds.
    """
    from gneva_model.export.foxglove_export import export_foxglove, validate_foxglove_mcap

    report = export_foxglove(call.cache, call.out, call.options)
    what = "with predictions" if report.with_predictions else "scenes only"
    click.echo(f"wrote {report.path}: {report.samples} samples ({what})")
    for topic, count in sorted(report.messages_by_topic.items()):
        click.echo(f"  {topic}: {count} messages")
    if call.no_validate:
        return
    check = validate_foxglove_mcap(report.path)
    for schema, count in sorted(check.messages_by_schema.items()):
        click.echo(f"  {schema}: {count} messages decoded")
    if not check.ok:
        for problem in check.problems[:20]:
            click.echo(f"  problem: {problem}", err=True)
        raise click.ClickException(f"{report.path}: {len(check.problems)} validation problems")
    click.echo("validation: every message decodes with its schema; frames and times consistent")


COMMANDS: list[click.Command] = [export]
