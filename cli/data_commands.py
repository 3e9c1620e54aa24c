"""Data commands: ``gneva prep``, ``gneva split``, ``gneva info``, ``gneva check``.

Thin shells over :mod:`gneva_data.cache.prep`, :mod:`gneva_data.splits`,
:mod:`gneva_data.cache.info` and :mod:`gneva_data.cache.check`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
from gneva_cli.errors import reports_errors
from gneva_cli.options import CACHE, NO_PROGRESS, Decorator, F, options, shown

from gneva_data.progress import Reporter
from gneva_data.sources import adapter_options, dataset_choices
from gneva_data.sources.options import AdapterOption, OptionKind

if TYPE_CHECKING:
    from gneva_data.cache.prep import PrepOptions, PrepReport

#: Rejections printed in the prep summary (the rest are counted; all are in manifest.json).
MAX_REJECTIONS_SHOWN = 20


def _parse_shard(value: str | None) -> tuple[int, int] | None:
    """``--shard I/N`` as ``(I, N)`` (the library checks ``0 <= I < N``)."""
    if value is None:
        return None
    try:
        i_s, n_s = value.split("/")
        return int(i_s), int(n_s)
    except ValueError:
        raise click.BadParameter(
            f"expected I/N (e.g. 0/4), found {value!r}", param_hint="--shard"
        ) from None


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


#: The ``gneva prep`` options that make its :class:`~gneva_data.cache.prep.PrepOptions`.
_PREP_OPTION_NAMES = (
    "splits",
    "map_radius_m",
    "fmt",
    "workers",
    "shard",
    "limit",
    "items_per_unit",
)


class _PrepCommand(click.Command):
    """``gneva prep``, whose ``--help`` lists the adapters' own options in a section of theirs.

    Those options come from the adapter registry (:func:`gneva_data.sources.adapter_options`).
    """

    def format_options(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The common options, then the adapters' options."""
        own = set(adapter_options())
        sections: dict[bool, list[tuple[str, str]]] = {False: [], True: []}
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is not None:
                sections[param.name in own].append(record)
        for title, is_adapter in (("Options", False), ("Dataset adapter options", True)):
            if sections[is_adapter]:
                with formatter.section(title):
                    formatter.write_dl(sections[is_adapter])


def _adapter_flag(option: AdapterOption, datasets: tuple[str, ...]) -> Decorator[Any]:
    """The click option of an adapter option (its help names the datasets it applies to)."""
    text = f"--dataset {' / '.join(datasets)}: {option.help}"
    if option.kind is OptionKind.CHOICE:
        return shown(
            option.flag,
            option.name,
            default=option.default,
            help=text,
            type=click.Choice(list(option.choice_names)),
        )
    if option.kind is OptionKind.FILE:
        path = click.Path(path_type=Path, dir_okay=False)
        return click.option(option.flag, option.name, type=path, default=None, help=text)
    return click.option(option.flag, option.name, is_flag=True, help=text)


def _prep_options(func: F) -> F:
    """Hand the command one :class:`PrepOptions` (``options``) instead of its option values.

    The values are parsed (``--splits`` a list, ``--shard`` I/N), not checked: the library
    checks them (:meth:`PrepOptions.checked`); the adapters' own options travel as
    ``PrepOptions.adapter_values``.
    """
    from gneva_data.cache.prep import PrepOptions

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = {name: kwargs.pop(name) for name in _PREP_OPTION_NAMES}
        adapter_values = {name: kwargs.pop(name) for name in adapter_options()}
        kwargs["options"] = PrepOptions(
            splits=tuple(_csv_list(values["splits"]) or ()),
            map_radius_m=values["map_radius_m"],
            fmt=values["fmt"],
            workers=values["workers"],
            shard=_parse_shard(values["shard"]),
            limit=values["limit"],
            progress=kwargs["progress"],
            items_per_unit=values["items_per_unit"],
            adapter_values=adapter_values,
        )
        return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def prep_command() -> click.Command:
    """The ``gneva prep`` command, its adapter options read from the adapter registry."""
    adapter_flags = [_adapter_flag(o, owners) for o, owners in adapter_options().values()]

    @click.command("prep", cls=_PrepCommand)
    @click.option(
        "--dataset",
        type=click.Choice(dataset_choices(), case_sensitive=False),
        help="Raw dataset format.",
    )
    @click.option(
        "--raw", "raw", type=click.Path(path_type=Path), help="Raw root folder (see datasets.md)."
    )
    @click.option(
        "--out", "out", type=click.Path(path_type=Path), required=True, help="Cache folder."
    )
    @shown("--splits", default="train,val,test", help="Splits to read.")
    @shown("--map-radius-m", default=50.0, help="Map crop r.", type=float)
    @shown(
        "--format",
        "fmt",
        default="mcap",
        help="Shard format.",
        type=click.Choice(["mcap", "parquet"]),
    )
    @click.option("--workers", type=int, default=None, help="Worker processes [default: all CPUs].")
    @click.option(
        "--shard", "shard", default=None, help="Process only units I mod N (I/N, 0-based)."
    )
    @click.option("--limit", type=int, default=None, help="Use only the first N input files.")
    @click.option("--items-per-unit", type=int, default=None, help="Input files per work unit.")
    @options(*adapter_flags)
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
    @_prep_options
    def prep(
        dataset: str | None,
        raw: Path | None,
        out: Path,
        options: PrepOptions,
        strict: bool,
        merge_only: bool,
        ray_tasks: int | None,
        progress: Reporter,
    ) -> None:
        """Turn raw dataset files into a cache (resumable: re-run the same command after a crash)."""
        from gneva_data.cache import prep as prep_mod

        if merge_only:
            report = prep_mod.merge(out)
        elif dataset is None or raw is None:
            raise click.UsageError("--dataset and --raw are required (unless --merge)")
        elif ray_tasks is not None:
            report = _prep_on_ray(dataset, raw, out, options, ray_tasks, progress)
        else:
            report = prep_mod.prep(dataset, raw, out, options)
        _print_summary(report, strict, progress)
        code = report.exit_code(strict)
        if code:
            sys.exit(code)

    return prep


def _prep_on_ray(
    dataset: str, raw: Path, out: Path, options: PrepOptions, tasks: int, progress: Reporter
) -> PrepReport:
    """``gneva prep --ray N``: the library's :func:`prep_on_ray`, a line per task."""
    from gneva_data.cache.distributed import prep_on_ray

    report, jobs = prep_on_ray(
        dataset,
        raw,
        out,
        shards=tasks,
        options=replace(options, workers=options.workers or 1),
        cpus_per_task=float(options.workers or 1),
    )
    for job in jobs:
        progress.line(
            f"ray task {job.shard[0]}/{job.shard[1]}: {job.units_run} units, "
            f"{job.samples_written} samples, {job.seconds:.1f} s"
        )
    return report


prep = prep_command()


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
