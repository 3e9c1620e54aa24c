"""Categories used across gneva, as str enums with stable integer codes.

Arrays (Sample fields, cache payloads, batches) store the integer ``code`` of a
member; the mapping is fixed here and documented in datasets.md. Never rely on
list positions of ``list(Enum)``: use :meth:`CodedEnum.code` / :meth:`from_code`.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Self

import numpy as np


class CodedEnum(StrEnum):
    """A str enum whose members also have a stable small integer code (declaration order)."""

    @property
    def code(self) -> int:
        """The member's integer code (its position in the class declaration)."""
        return type(self)._codes()[self]

    @classmethod
    def _codes(cls) -> dict[CodedEnum, int]:
        return {m: i for i, m in enumerate(cls.__members__.values())}

    @classmethod
    def from_code(cls, code: int) -> Self:
        """The member with integer code ``code``."""
        return list(cls.__members__.values())[int(code)]

    @classmethod
    def decode(cls, codes: np.ndarray) -> list[Self]:
        """Members of an array of integer codes, in order."""
        members = list(cls.__members__.values())
        return [members[int(c)] for c in codes]


class DatasetName(CodedEnum):
    """Source dataset of a sample (``Sample.dataset``, the index's ``dataset`` column)."""

    INTERACTION = "interaction"
    ARGOVERSE1 = "argoverse1"
    SYNTH = "synth"  # reserved; synthetic data is written in the real formats and read as those
    ARGOVERSE2 = "argoverse2"


class Split(CodedEnum):
    """Dataset split of a sample; ``test`` samples have no ground-truth future."""

    TRAIN = "train"
    VAL = "val"
    TEST = "test"


class ScenarioLabel(CodedEnum):
    """Scenario type: from the INTERACTION location name, ``urban`` for Argoverse 1 / 2."""

    INTERSECTION = "intersection"
    ROUNDABOUT = "roundabout"
    MERGING = "merging"
    LANE_CHANGE = "lane_change"
    URBAN = "urban"
    UNKNOWN = "unknown"


class AgentType(CodedEnum):
    """Type of an agent (``Sample.agent_type`` codes); codes are append-only."""

    VEHICLE = "vehicle"
    PEDESTRIAN = "pedestrian"
    CYCLIST = "cyclist"
    UNKNOWN = "unknown"
    # added with Argoverse 2 (Sample schema version 2); codes are append-only
    BUS = "bus"
    MOTORCYCLIST = "motorcyclist"
    STATIC = "static"  # AV2 static / background / construction / riderless_bicycle objects


class MapElementType(CodedEnum):
    """Type of a map polyline (``Sample.map_type`` codes); codes are append-only."""

    LANE_CENTERLINE = "lane_centerline"
    LANE_BOUNDARY_SOLID = "lane_boundary_solid"
    LANE_BOUNDARY_DASHED = "lane_boundary_dashed"
    LANE_BOUNDARY_VIRTUAL = "lane_boundary_virtual"
    CURB = "curb"
    STOP_LINE = "stop_line"
    CROSSWALK = "crosswalk"
    OTHER = "other"
    # added with Argoverse 2 (Sample schema version 2); codes are append-only
    DRIVABLE_AREA_BOUNDARY = "drivable_area_boundary"
    BIKE_LANE_CENTERLINE = "bike_lane_centerline"
    BUS_LANE_CENTERLINE = "bus_lane_centerline"


#: Columns of ``Sample.map_attrs`` / ``VectorMap.attrs`` ([P, len(MAP_ATTR_NAMES)] float32).
#: turn_left / turn_right: 1 for a centreline of a turning lane; is_intersection,
#: has_traffic_control: 0/1 (Argoverse tags; 0 where the format does not say);
#: is_lane: 1 for polylines that belong to a lane element (centreline or its borders).
MAP_ATTR_NAMES: tuple[str, ...] = (
    "turn_left",
    "turn_right",
    "is_intersection",
    "has_traffic_control",
    "is_lane",
)


def scenario_label_from_location(location: str) -> ScenarioLabel:
    """Scenario label from an INTERACTION location name (``DR_DEU_Roundabout_OF`` → roundabout)."""
    lowered = location.lower()
    for key, label in (
        ("roundabout", ScenarioLabel.ROUNDABOUT),
        ("intersection", ScenarioLabel.INTERSECTION),
        ("merging", ScenarioLabel.MERGING),
        ("lanechange", ScenarioLabel.LANE_CHANGE),
        ("lane_change", ScenarioLabel.LANE_CHANGE),
    ):
        if key in lowered:
            return label
    return ScenarioLabel.UNKNOWN
