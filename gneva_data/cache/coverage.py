"""Map coverage: does the map of a scenario's location cover its targets?

A map of another place, coordinates far off, a map without lanelets / ways, or an Argoverse
sequence labelled with the wrong city all give targets whose crop holds no map element. Prep
rejects such a scenario (:func:`uncovered_reason`: the reason names the location and the
distance to the nearest map element) and counts, per location, the scenarios read and those
rejected for coverage (:class:`Coverage`); the manifest's ``map_coverage`` and ``gneva info``
report them, and ``--strict`` fails on them like on every rejection.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from gneva_data.sample import Sample

#: Manifest key of the per-location coverage.
MANIFEST_KEY = "map_coverage"


def nearest_element_m(index: Any, xy: np.ndarray) -> float:
    """Distance (m) from the world point ``xy`` to the nearest element of ``index``'s map.

    ``inf`` for a map without elements.
    """
    import shapely

    tree = getattr(index, "tree", None)
    if tree is None or len(tree) == 0:
        return math.inf
    point = shapely.points(np.asarray(xy, dtype=np.float64).reshape(2))
    _, dist = tree.query_nearest(point, return_distance=True, all_matches=False)
    return float(dist[0]) if len(dist) else math.inf


def uncovered_reason(
    index: Any, location: str, samples: Sequence[Sample], radius_m: float
) -> str | None:
    """Why the map does not cover these samples (one scenario's targets), or None if it does.

    A scenario is uncovered when a target's crop of radius ``radius_m`` holds no map element.
    Nothing is checked without a crop (``radius_m`` 0 or no index).
    """
    if index is None or radius_m <= 0:
        return None
    for s in samples:
        if s.num_polylines > 0:
            continue
        d = nearest_element_m(index, s.origin_xy)
        if math.isinf(d):
            where = "the map has no lanes, ways or other elements"
        else:
            where = f"the nearest map element is {d:,.0f} m away"
        return (
            f"map of {location} does not cover target {s.target_track_id}: no map element "
            f"within {radius_m:g} m of it ({where}); a map of another place, coordinates far "
            "off, or a wrong location / city label?"
        )
    return None


class Coverage:
    """Per-location counts: scenarios read, and those rejected because the map missed them."""

    def __init__(self) -> None:
        self.counts: dict[str, dict[str, int]] = {}

    def add(self, location: str, uncovered: bool) -> None:
        """Count one scenario read at ``location``, and whether the map missed it."""
        c = self.counts.setdefault(str(location), {"scenarios": 0, "uncovered": 0})
        c["scenarios"] += 1
        c["uncovered"] += int(uncovered)

    def to_json(self) -> dict[str, dict[str, int]]:
        """``{location: {"scenarios", "uncovered"}}`` sorted by location (a copy)."""
        return {k: dict(v) for k, v in sorted(self.counts.items())}


def merge_coverage(parts: Iterable[Mapping[str, Mapping[str, int]] | None]) -> dict[str, Any]:
    """Sum per-unit coverage counts into the manifest's ``map_coverage``.

    Returns ``{location: {"scenarios", "uncovered", "covered_share"}}`` sorted by location.
    """
    total: dict[str, dict[str, int]] = {}
    for part in parts:
        for loc, c in (part or {}).items():
            t = total.setdefault(str(loc), {"scenarios": 0, "uncovered": 0})
            t["scenarios"] += int(c.get("scenarios", 0))
            t["uncovered"] += int(c.get("uncovered", 0))
    out: dict[str, Any] = {}
    for loc in sorted(total):
        t = total[loc]
        share = 1.0 - t["uncovered"] / t["scenarios"] if t["scenarios"] else None
        out[loc] = {**t, "covered_share": share}
    return out


def format_coverage(coverage: Mapping[str, Mapping[str, Any]] | None) -> list[str]:
    """Lines for ``gneva info``: one per location, uncovered locations flagged."""
    if not coverage:
        return []
    lines = ["map coverage (scenarios whose targets the map covers):"]
    for loc, c in coverage.items():
        n, bad = int(c["scenarios"]), int(c["uncovered"])
        flag = "  <- map does not cover these tracks" if bad else ""
        lines.append(f"  {loc}: {n - bad:,} of {n:,} covered{flag}")
    return lines
