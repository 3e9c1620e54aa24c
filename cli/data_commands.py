"""Data commands: ``gneva prep``, ``gneva split``, ``gneva info``, ``gneva check``.

Thin shells over :mod:`gneva_data.cache.prep`, :mod:`gneva_data.splits`,
:mod:`gneva_data.cache.info` and :mod:`gneva_data.cache.check`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import click
from gneva_cli.errors import reports_errors
from gneva_cli.options import CACHE, NO_PROGRESS, shown

from gneva_data.errors import ConfigError
from gneva_data.progress import Reporter
from gneva_data.sources import dataset_choices

#: Rejections printed in the prep summary (the rest are counted; all are in manifest.json).
MAX_REJECTIONS_SHOWN = 20


def _parse_shard(value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    try:
        i_s, n_s = value.split("/")
        i, n = int(i_s), int(n_s)
    except ValueError:
        raise click.BadParameter(
            f"expected I/N (e.g. 0/4), found {value!r}", param_hint="--shard"
        ) from None
    if n < 1 or not 0 <= i < n:
        raise click.BadParameter(f"expected 0 <= I < N, found {value!r}", param_hint="--shard")
    return i, n


def _csv_list(value: str | None) -> list[str] | None:
    if value is None:
        return None
    items = [v.strip() for v in value.split(",") if v.strip()]
    return items or None


def _print_summary(report: Any, strict: bool, progress: Reporter) -> None:
    if progress.quiet:  # --quiet: errors only
        _print_errors(report, strict)
        return
    verb = "merged" if report.merged else "written by this shard job (not merged yet)"
    click.echo(f"cache: {report.cache}")
    click.echo(
        f"samples: {report.samples_written} ({verb}); inputs written {report.inputs_written}, "
        f"inputs rejected {report.inputs_rejected}, scenarios rejected "
        f"{report.scenarios_rejected}"
    )
    click.echo(
        f"units: {report.units_run} run, {report.units_skipped} resumed of {report.units_total}; "
        f"{report.seconds:.1f} s, {report.samples_per_s:.0f} samples/s"
    )
    if report.rejections:
        click.echo(f"rejected ({len(report.rejections)}):")
        for key, reason in report.rejections[:MAX_REJECTIONS_SHOWN]:
            click.echo(f"  {key}: {reason}")
        more = len(report.rejections) - MAX_REJECTIONS_SHOWN
        if more > 0:
            click.echo(f"  … and {more} more (all listed in {report.cache}/manifest.json)")
    redone = getattr(report, "redone", [])
    if redone:
        click.echo(f"redone ({len(redone)}: their inputs or outputs changed since the last run):")
        for unit, why in redone[:MAX_REJECTIONS_SHOWN]:
            click.echo(f"  {unit}: {why}")
    skipped = getattr(report, "skipped", [])
    if skipped:
        click.echo(f"skipped ({len(skipped)} entries of the split folders, not read):")
        for key, why in skipped[:MAX_REJECTIONS_SHOWN]:
            click.echo(f"  {key}: {why}")
        if len(skipped) > MAX_REJECTIONS_SHOWN:
            click.echo(f"  … and {len(skipped) - MAX_REJECTIONS_SHOWN} more (manifest.json)")
    for warning in getattr(report, "warnings", []):
        click.echo(f"warning: {warning}", err=True)
    if not report.merged:
        click.echo(f"when every shard job is done: gneva prep --merge --out {report.cache}")
    _print_errors(report, strict)


def _print_errors(report: Any, strict: bool) -> None:
    if report.samples_written == 0:
        click.echo("error: no sample was written", err=True)
    elif strict and report.anything_rejected:
        click.echo("error: inputs were rejected and --strict is set", err=True)


@click.command("prep")
@click.option(
    "--dataset",
    type=click.Choice(dataset_choices(), case_sensitive=False),
    help="Raw dataset format.",
)
@click.option(
    "--raw", "raw", type=click.Path(path_type=Path), help="Raw root folder (see datasets.md)."
)
@click.option("--out", "out", type=click.Path(path_type=Path), required=True, help="Cache folder.")
@shown("--splits", default="train,val,test", help="Splits to read.")
@shown("--map-radius-m", default=50.0, help="Map crop r.", type=float)
@shown(
    "--format", "fmt", default="mcap", help="Shard format.", type=click.Choice(["mcap", "parquet"])
)
@click.option("--workers", type=int, default=None, help="Worker processes [default: all CPUs].")
@click.option("--shard", "shard", default=None, help="Process only units I mod N (I/N, 0-based).")
@click.option("--limit", type=int, default=None, help="Use only the first N input files.")
@click.option("--items-per-unit", type=int, default=None, help="Input files per work unit.")
@shown(
    "--recordings",
    default="auto",
    help="INTERACTION raw recordings: auto = only for locations without case files.",
    type=click.Choice(["auto", "include", "exclude"]),
)
@click.option(
    "--val-list",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="INTERACTION: official list of validation recordings "
    "[default: recorded_trackfiles/validation-set-list*.txt if present].",
)
@click.option(
    "--no-val-list",
    is_flag=True,
    help="INTERACTION: ignore any validation list (every recording goes to train).",
)
@click.option("--strict", is_flag=True, help="Exit 1 if anything was rejected.")
@click.option("--merge", "merge_only", is_flag=True, help="Only merge finished shard jobs.")
@click.option(
    "--ray",
    "ray_tasks",
    type=click.IntRange(min=1),
    default=None,
    help="Run the work as N Ray tasks (shard I/N each; --workers per task, default 1) on the "
    "Ray cluster of RAY_ADDRESS or a local one, then merge (pip install 'gneva[ray]').",
)
@NO_PROGRESS
@reports_errors
def prep(
    dataset: str | None,
    raw: Path | None,
    out: Path,
    splits: str,
    map_radius_m: float,
    fmt: str,
    workers: int | None,
    shard: str | None,
    limit: int | None,
    items_per_unit: int | None,
    recordings: str,
    val_list: Path | None,
    no_val_list: bool,
    strict: bool,
    merge_only: bool,
    ray_tasks: int | None,
    progress: Reporter,
) -> None:
    """Turn raw dataset files into a cache (resumable: re-run the same command after a crash)."""
    from gneva_data.cache import prep as prep_mod
    from gneva_data.cache.guard import check_out_folder, prep_lock, validate_prep_options

    check_out_folder(out)
    if merge_only:
        if not out.is_dir():
            raise ConfigError(
                f"--out {out}: no prep state found (folder missing); run gneva prep first"
            )
        with prep_lock(out):
            report = prep_mod.merge(out)
    else:
        if dataset is None or raw is None:
            raise click.UsageError("--dataset and --raw are required (unless --merge)")
        split_names = tuple(_csv_list(splits) or ())
        validate_prep_options(
            splits=split_names,
            map_radius_m=map_radius_m,
            items_per_unit=items_per_unit,
            workers=workers,
            limit=limit,
        )
        if not raw.exists():
            raise ConfigError(f"--raw {raw}: folder not found")
        if not raw.is_dir():
            raise ConfigError(f"--raw {raw}: is a file, not the raw dataset folder")
        adapter_options: dict[str, Any] = {}
        if dataset != "interaction" and (val_list is not None or no_val_list):
            raise click.UsageError("--val-list / --no-val-list apply to --dataset interaction")
        if val_list is not None and no_val_list:
            raise click.UsageError("--val-list and --no-val-list exclude each other")
        if dataset == "interaction" and recordings != "auto":
            adapter_options["include_recordings"] = recordings == "include"
        if val_list is not None:
            adapter_options["val_list"] = str(val_list.resolve())
        if no_val_list:
            adapter_options["use_val_list"] = False
        shard_spec = _parse_shard(shard)
        if ray_tasks is not None:
            if shard_spec is not None:
                raise click.UsageError("--ray runs every shard itself: drop --shard")
            from gneva_data.cache.distributed import prep_on_ray

            report, jobs = prep_on_ray(
                dataset,
                raw,
                out,
                shards=ray_tasks,
                cpus_per_task=float(workers or 1),
                splits=split_names,
                map_radius_m=map_radius_m,
                fmt=fmt,
                workers=workers or 1,
                limit=limit,
                items_per_unit=items_per_unit,
                adapter_options=adapter_options,
            )
            for job in jobs:
                progress.line(
                    f"ray task {job.shard[0]}/{job.shard[1]}: {job.units_run} units, "
                    f"{job.samples_written} samples, {job.seconds:.1f} s"
                )
            _print_summary(report, strict, progress)
            code = report.exit_code(strict)
            if code:
                sys.exit(code)
            return
        with prep_lock(out, shard_spec):
            report = prep_mod.prep(
                dataset,
                raw,
                out,
                splits=split_names,
                map_radius_m=map_radius_m,
                fmt=fmt,
                workers=workers,
                shard=shard_spec,
                limit=limit,
                progress=progress,
                items_per_unit=items_per_unit,
                adapter_options=adapter_options,
            )
    _print_summary(report, strict, progress)
    code = report.exit_code(strict)
    if code:
        sys.exit(code)


@click.command("split")
@CACHE
@click.option("--scenario", default=None, help="Scenario label (roundabout, intersection, ...).")
@click.option("--name", default=None, help="Split name [default: {scenario}_{from-split|all}].")
@click.option("--from-split", default=None, help="Only samples of this split (train/val/test).")
@click.option("--locations", default=None, help="Only these locations / cities (a,b).")
@click.option("--exclude-locations", default=None, help="Drop these locations / cities (a,b).")
@click.option(
    "--hash-range",
    default=None,
    metavar="A:B",
    help="Keep a deterministic fraction of the selection, e.g. 0:0.8 (train) and 0.8:1 (held out).",
)
@click.option(
    "--protocol",
    type=click.Choice(["cross-scenario"]),
    default=None,
    help="Write the cross-scenario protocol's splits for --scenario.",
)
@reports_errors
def split(
    cache: Path,
    scenario: str | None,
    name: str | None,
    from_split: str | None,
    locations: str | None,
    exclude_locations: str | None,
    hash_range: str | None,
    protocol: str | None,
) -> None:
    """Write CACHE/splits/NAME.parquet: the sample ids of a selection."""
    from gneva_data import splits as splits_mod

    fraction: tuple[float, float] | None = None
    if hash_range is not None:
        try:
            a, b = (float(x) for x in hash_range.split(":"))
        except ValueError:
            raise click.BadParameter(
                f"expected A:B with numbers, found {hash_range!r}", param_hint="--hash-range"
            ) from None
        fraction = (a, b)

    if protocol == "cross-scenario":
        if scenario is None:
            raise click.UsageError("--protocol cross-scenario needs --scenario (the train label)")
        paths = splits_mod.cross_scenario_protocol(cache, scenario)
        for key, path in paths.items():
            n = splits_mod.read_split(path).height
            click.echo(f"{key}: {path} ({n} samples)")
        return
    before = _existing_split_size(
        cache, name or splits_mod.default_split_name(scenario, from_split)
    )
    path = splits_mod.write_split(
        cache,
        name,
        scenario=scenario,
        from_split=from_split,
        locations=_csv_list(locations),
        exclude_locations=_csv_list(exclude_locations),
        hash_range=fraction,
    )
    click.echo(f"{path} ({splits_mod.read_split(path).height} samples)")
    if before is not None:  # a split of that name existed: say so (nothing else is replaced)
        click.echo(f"notice: replaced the existing split {path.stem} ({before} before)", err=True)


def _existing_split_size(cache: Path, name: str) -> str | None:
    """``"N samples"`` of the split ``name`` if it exists already (``"an unreadable file"``)."""
    from gneva_data import splits as splits_mod
    from gneva_data.cache.layout import CacheLayout
    from gneva_data.errors import GnevaError

    try:
        path = CacheLayout(Path(cache)).split_path(name)
        if "/" in name or not path.is_file():
            return None
        return f"{splits_mod.read_split(path).height} samples"
    except OSError:  # a name too long for the file system: write_split refuses it
        return None
    except GnevaError:
        return "an unreadable file"


@click.command("info")
@click.argument("cache", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@reports_errors
def info(cache: Path, as_json: bool) -> None:
    """Summarise a cache: samples per split / label / location, sizes, options."""
    from gneva_data.cache.info import cache_info, format_info

    data = cache_info(cache)
    if as_json:
        click.echo(json.dumps(data, indent=2, sort_keys=True, default=str))
    else:
        click.echo(format_info(data))


def _report_dict(report: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(report) and not isinstance(report, type):
        return dataclasses.asdict(report)
    return {"ok": bool(report.ok), "problems": [str(p) for p in report.problems]}


@click.command("check")
@click.argument("cache", type=click.Path(path_type=Path))
@click.option("--quick", is_flag=True, help="Sizes and structure only (no checksums / decode).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@reports_errors
def check(cache: Path, quick: bool, as_json: bool) -> None:
    """Verify a cache (index ↔ shards ↔ manifest, checksums); exit 1 if anything is wrong."""
    from gneva_data.cache.check import check_cache

    report = check_cache(cache, deep=not quick)
    if as_json:
        click.echo(json.dumps(_report_dict(report), indent=2, sort_keys=True, default=str))
    else:
        click.echo(f"{cache}: {report.summary()}")
        for problem in report.problems:
            click.echo(f"  problem: {problem}")
        if report.problems_omitted:
            click.echo(f"  … and {report.problems_omitted} more problem(s)")
        for warning in report.warnings:
            click.echo(f"  warning: {warning}")
    if not report.ok:
        sys.exit(1)


@click.command("ls")
@click.argument("cache", type=click.Path(path_type=Path))
@click.option("--split", default=None, help="train / val / test or a named split.")
@click.option("--location", default=None, help="Only this location / city.")
@reports_errors
def ls(cache: Path, split: str | None, location: str | None) -> None:
    """List the sample ids of a cache, one per line (for gneva viz --sample, grep, wc -l)."""
    from gneva_data.listing import list_sample_ids

    ids = list_sample_ids(cache, split=split, location=location)
    click.echo("\n".join(ids))


COMMANDS: list[click.Command] = [prep, split, info, check, ls]
