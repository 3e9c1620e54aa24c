"""The official INTERACTION list of validation recordings (``validation-set-list*.txt``).

The dataset ships ``recorded_trackfiles/validation-set-list_INTERACTION-dataset_v1.txt``:
blocks of a location header line followed by the stems of that location's validation
recordings, blocks separated by blank lines::

    DR_CHN_Merging_ZS␣
    vehicle_tracks_007
    vehicle_tracks_009

    DR_CHN_Roundabout_LN␣
    vehicle_tracks_004

(``␣``: a stray space.) The real file has stray trailing spaces after some headers, CRLF or LF line ends, no final
newline, and names locations that a given download may not have on disk. :func:`read_val_list`
accepts all of that; a line that is neither a location name nor a recording stem, or a
recording before any location header, is an :class:`~gneva_data.errors.InputError` naming the
line. :func:`compare_with_disk` reports which recordings on disk are ``val`` (listed; all others
are ``train``) and what in the list does not match the disk (see :class:`ValListReport`).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gneva_data.errors import ConfigError, InputError

#: File names the adapter looks for in ``recorded_trackfiles/``.
VAL_LIST_GLOB = "validation-set-list*.txt"

_STEM = re.compile(r"^(vehicle|pedestrian)_tracks_\d+$")
_LOCATION = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


@dataclass(frozen=True)
class ValList:
    """A parsed validation list.

    Attributes:
        path: The list file.
        sha256: Hex sha256 of its bytes (part of the prep options, so a changed list gives a
            new cache).
        recordings: Location → the recording stems listed under it (``vehicle_tracks_005``),
            in file order, duplicates removed.
    """

    path: Path
    sha256: str
    recordings: dict[str, tuple[str, ...]]

    def is_val(self, location: str, stem: str) -> bool:
        """Whether recording ``stem`` of ``location`` is listed."""
        return stem in self.recordings.get(location, ())


def read_val_list(path: Path) -> ValList:
    """Parse a validation list (see module doc).

    Raises:
        InputError: the file cannot be read, is not text, has a line that is neither a
            location name nor a ``vehicle_tracks_NNN`` stem, lists a recording before any
            location header, or lists nothing.
    """
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read the validation list: {exc.strerror}") from None
    try:
        text = blob.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not UTF-8 text (byte {exc.start})") from None
    recordings: dict[str, list[str]] = {}
    location: str | None = None
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.endswith(".csv"):
            line = line[: -len(".csv")]
        if _STEM.match(line):
            if location is None:
                raise InputError(
                    path,
                    "recording listed before any location header",
                    line=line_no,
                    expected="a location name line (e.g. DR_USA_Intersection_EP0) first",
                    found=repr(raw),
                )
            if line not in recordings[location]:
                recordings[location].append(line)
        elif _LOCATION.match(line):
            location = line
            recordings.setdefault(location, [])
        else:
            raise InputError(
                path,
                "line is neither a location name nor a recording stem",
                line=line_no,
                expected="a location (e.g. DR_USA_Intersection_EP0) or vehicle_tracks_NNN",
                found=repr(raw),
            )
    if not any(recordings.values()):
        raise InputError(
            path,
            "the validation list names no recording",
            expected="location header lines followed by vehicle_tracks_NNN lines",
            found=f"{len(recordings)} location(s), no recording",
        )
    return ValList(
        path=path,
        sha256=hashlib.sha256(blob).hexdigest(),
        recordings={k: tuple(v) for k, v in recordings.items()},
    )


def find_val_list(recordings_dir: Path) -> Path | None:
    """The one ``validation-set-list*.txt`` in ``recordings_dir`` (None when there is none).

    Raises:
        ConfigError: several list files are there (name one with ``--val-list``).
    """
    if not recordings_dir.is_dir():
        return None
    found = sorted(recordings_dir.glob(VAL_LIST_GLOB))
    if len(found) > 1:
        raise ConfigError(
            f"{recordings_dir}: {len(found)} validation lists ({', '.join(p.name for p in found)});"
            " choose one with --val-list FILE (InteractionAdapter(val_list=...))"
        )
    return found[0] if found else None


@dataclass
class ValListReport:
    """How recordings got their splits, for the manifest (``options.recording_splits``).

    Attributes:
        policy: ``val_list`` or ``recording_split`` (see
            :class:`~gneva_data.sources.base.SplitPolicy`).
        val_list: The list file (relative to the raw root when inside it); None without one.
        val_list_sha256: Its sha256.
        recordings: Recordings on disk per split (``{"train": n, "val": n}``).
        val_recordings: ``LOCATION/stem`` of every recording put into ``val``.
        missing_locations: Listed locations without a folder on disk, with their listed stems.
        missing_recordings: ``LOCATION/stem`` listed under a location on disk whose file is not
            there.
        unlisted_locations: Locations on disk the list does not name (all their recordings are
            ``train``).
    """

    policy: str
    val_list: str | None = None
    val_list_sha256: str | None = None
    recordings: dict[str, int] = field(default_factory=dict)
    val_recordings: list[str] = field(default_factory=list)
    missing_locations: dict[str, list[str]] = field(default_factory=dict)
    missing_recordings: list[str] = field(default_factory=list)
    unlisted_locations: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON data (sorted lists)."""
        return {
            "policy": self.policy,
            "val_list": self.val_list,
            "val_list_sha256": self.val_list_sha256,
            "recordings": dict(sorted(self.recordings.items())),
            "val_recordings": sorted(self.val_recordings),
            "missing_locations": {k: list(v) for k, v in sorted(self.missing_locations.items())},
            "missing_recordings": sorted(self.missing_recordings),
            "unlisted_locations": sorted(self.unlisted_locations),
        }


def compare_with_disk(
    val_list: ValList, on_disk: dict[str, list[str]], shown_path: str
) -> ValListReport:
    """Report of ``val_list`` against the recordings on disk (location → vehicle-file stems)."""
    report = ValListReport(policy="val_list", val_list=shown_path, val_list_sha256=val_list.sha256)
    for location, stems in sorted(val_list.recordings.items()):
        if location not in on_disk:
            report.missing_locations[location] = list(stems)
            continue
        present = set(on_disk[location])
        report.missing_recordings.extend(
            f"{location}/{s}" for s in stems if s not in present and s.startswith("vehicle_")
        )
    report.unlisted_locations = sorted(set(on_disk) - set(val_list.recordings))
    counts = {"train": 0, "val": 0}
    for location, disk_stems in on_disk.items():
        for stem in disk_stems:
            is_val = val_list.is_val(location, stem)
            counts["val" if is_val else "train"] += 1
            if is_val:
                report.val_recordings.append(f"{location}/{stem}")
    report.recordings = counts
    return report
