"""The unified, target-centric Sample (one target agent in one scenario).

All coordinates are in the *target frame*: translate by the target's world position
at the last observed step H (``origin_xy``), rotate so that the target's heading at H
(``heading_rad``, world frame) points along +x. :class:`FrameTransform` maps between
world and target frame (and back, to write predictions in world coordinates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from gneva_data.errors import SampleError
from gneva_data.types import (
    MAP_ATTR_NAMES,
    AgentType,
    CodedEnum,
    DatasetName,
    MapElementType,
    ScenarioLabel,
    Split,
)

#: The enum-valued scalar fields of a :class:`Sample` and their enums (payloads and the index
#: store the members' str values: docs/cache_format.md; decoding turns them back into members).
ENUM_FIELDS: dict[str, type[CodedEnum]] = {
    "dataset": DatasetName,
    "split": Split,
    "scenario_label": ScenarioLabel,
}

_F32, _F64, _I32, _I64, _U8, _BOOL = (
    np.dtype(t) for t in (np.float32, np.float64, np.int32, np.int64, np.uint8, np.bool_)
)
_N_MAP_ATTRS, _N_AGENT_TYPES, _N_MAP_TYPES = (
    len(MAP_ATTR_NAMES),
    len(AgentType),
    len(MapElementType),
)


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class FrameTransform:
    """Rigid 2-D transform between the world frame and a target frame.

    Attributes:
        origin_xy: (2,) world position of the target-frame origin, metres.
        heading_rad: World yaw of the target frame's +x axis, radians.
    """

    origin_xy: np.ndarray
    heading_rad: float

    @cached_property
    def _rot_world_to_target(self) -> np.ndarray:  # computed once per transform
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        # row-vector convention: p_target = (p_world - o) @ R, R = [[c, -s], [s, c]]
        return np.array([[c, -s], [s, c]], dtype=np.float64)

    def points_to_target(self, xy_world: np.ndarray) -> np.ndarray:
        """World points (..., 2) → target frame (..., 2), float64."""
        return (np.asarray(xy_world, dtype=np.float64) - self.origin_xy) @ self._rot_world_to_target

    def points_to_world(self, xy_target: np.ndarray) -> np.ndarray:
        """Target-frame points (..., 2) → world frame (..., 2), float64."""
        return (
            np.asarray(xy_target, dtype=np.float64) @ self._rot_world_to_target.T + self.origin_xy
        )

    def vectors_to_target(self, v_world: np.ndarray) -> np.ndarray:
        """World vectors (velocities) (..., 2) → target frame; rotation only."""
        return np.asarray(v_world, dtype=np.float64) @ self._rot_world_to_target

    def vectors_to_world(self, v_target: np.ndarray) -> np.ndarray:
        """Target-frame vectors (..., 2) → world frame; rotation only."""
        return np.asarray(v_target, dtype=np.float64) @ self._rot_world_to_target.T

    def heading_to_target(self, yaw_world_rad: np.ndarray) -> np.ndarray:
        """World yaw (radians) → target-frame yaw, wrapped to [-pi, pi)."""
        return wrap_angle(np.asarray(yaw_world_rad, dtype=np.float64) - self.heading_rad)

    def heading_to_world(self, yaw_target_rad: np.ndarray) -> np.ndarray:
        """Target-frame yaw (radians) → world yaw, wrapped to [-pi, pi)."""
        return wrap_angle(np.asarray(yaw_target_rad, dtype=np.float64) + self.heading_rad)


@dataclass
class Sample:
    """One target agent in one scenario, in the target frame.

    Shapes: A agents (row 0 is the target), H history steps, T future steps,
    P map polylines with Npts points in total (CSR layout).

    Attributes:
        sample_id: ``{dataset}/{split}/{location}/{scenario_id}/{target_track_id}``.
        dataset: :class:`DatasetName` (``interaction``, ``argoverse1``, ``argoverse2``).
        split: :class:`Split` (``train``, ``val`` or ``test``).
        location: INTERACTION location or Argoverse city (``PIT``, ``MIA``).
        scenario_id: Case id / Argoverse sequence id, as a string.
        scenario_label: :class:`ScenarioLabel`.
        agent_xy: (A, H, 2) float32 history positions, target frame, metres.
        agent_vel: (A, H, 2) float32 velocities, target frame, m/s.
        agent_heading: (A, H) float32 yaw in the target frame, radians.
        agent_valid: (A, H) bool observed at that step. Invalid entries are 0.
        agent_type: (A,) uint8 :class:`AgentType` codes.
        agent_size: (A, 2) float32 length, width in metres; NaN where unknown.
        agent_track_id: (A,) str track ids as in the raw file.
        target_future_xy: (T, 2) float32 ground truth in target frame, or None (test).
        target_future_vel: (T, 2) float32 ground-truth velocity, target frame, or None.
        target_future_heading: (T,) float32 ground-truth yaw, target frame, or None.
        target_future_valid: (T,) bool, or None.
        map_points: (Npts, 2) float32 polyline points, target frame.
        map_offsets: (P + 1,) int32; polyline p is ``map_points[offsets[p]:offsets[p+1]]``.
        map_type: (P,) uint8 :class:`MapElementType` codes.
        map_attrs: (P, len(MAP_ATTR_NAMES)) float32, columns named by ``MAP_ATTR_NAMES``.
        map_element_id: (P,) int64 id of the lane / way the polyline comes from.
        origin_xy: (2,) float64 world position of the target at step H.
        heading_rad: World yaw of the target at step H.
        map_radius_m: Crop radius used for the map.
        timestamps_s: (H + T,) float64 step times in seconds (H only on test).
    """

    sample_id: str
    dataset: DatasetName
    split: Split
    location: str
    scenario_id: str
    scenario_label: ScenarioLabel
    agent_xy: np.ndarray
    agent_vel: np.ndarray
    agent_heading: np.ndarray
    agent_valid: np.ndarray
    agent_type: np.ndarray
    agent_size: np.ndarray
    agent_track_id: np.ndarray
    target_future_xy: np.ndarray | None
    target_future_vel: np.ndarray | None
    target_future_heading: np.ndarray | None
    target_future_valid: np.ndarray | None
    map_points: np.ndarray
    map_offsets: np.ndarray
    map_type: np.ndarray
    map_attrs: np.ndarray
    map_element_id: np.ndarray
    origin_xy: np.ndarray
    heading_rad: float
    map_radius_m: float
    timestamps_s: np.ndarray

    # ------------------------------------------------------------------ derived
    @property
    def num_agents(self) -> int:
        """A, the number of agents (row 0 is the target)."""
        return int(self.agent_xy.shape[0])

    @property
    def history_steps(self) -> int:
        """H, the number of history steps."""
        return int(self.agent_xy.shape[1])

    @property
    def future_steps(self) -> int:
        """T, the number of ground-truth future steps (0 without ground truth)."""
        return 0 if self.target_future_xy is None else int(self.target_future_xy.shape[0])

    @property
    def num_polylines(self) -> int:
        """P, the number of map polylines."""
        return int(self.map_offsets.shape[0] - 1)

    @property
    def target_track_id(self) -> str:
        """Raw track id of the target agent (row 0)."""
        return str(self.agent_track_id[0])

    @property
    def has_future(self) -> bool:
        """Whether the sample has ground truth (False for test samples)."""
        return self.target_future_xy is not None

    @property
    def transform(self) -> FrameTransform:
        """The world ↔ target frame transform of this sample."""
        return FrameTransform(np.asarray(self.origin_xy, np.float64), float(self.heading_rad))

    def polyline(self, p: int) -> np.ndarray:
        """Points (n, 2) of polyline ``p``."""
        return self.map_points[self.map_offsets[p] : self.map_offsets[p + 1]]

    def agent_types(self) -> list[AgentType]:
        """:class:`AgentType` of each agent, decoded from ``agent_type``."""
        return AgentType.decode(self.agent_type)

    def map_types(self) -> list[MapElementType]:
        """:class:`MapElementType` of each polyline, decoded from ``map_type``."""
        return MapElementType.decode(self.map_type)

    # --------------------------------------------------------------- validation
    def validate(self) -> Sample:
        """Check shapes, dtypes, finiteness and masks; raise :class:`SampleError` naming the field.

        A fast pass checks everything at once; only a sample it does not accept goes through
        the field-by-field checks, which name the first problem (the same checks, so a sample
        the fast pass refuses for no reason still validates).

        Returns:
            self, so that ``Sample(...).validate()`` can be chained.
        """
        try:
            ok = self._valid_fast()
        except (AttributeError, TypeError, ValueError, IndexError):
            ok = False  # something is not an array of the expected kind: say which below
        if not ok:
            self._validate_by_field()
        return self

    def _valid_fast(self) -> bool:
        """True when every check of :meth:`_validate_by_field` passes (False: look closer).

        A False is never wrong, only slower (the field-by-field checks decide), so the numeric
        checks may be conservative: finiteness is checked on sums (a NaN or infinity anywhere
        makes the sum non-finite; a sum that overflows only sends the sample to the slow path).
        """
        if not (
            isinstance(self.dataset, DatasetName)
            and isinstance(self.split, Split)
            and isinstance(self.scenario_label, ScenarioLabel)
        ):
            return False
        xy, valid, vel, heading = (
            self.agent_xy,
            self.agent_valid,
            self.agent_vel,
            self.agent_heading,
        )
        a, h, two = xy.shape
        if a < 1 or two != 2:
            return False
        mp, off = self.map_points, self.map_offsets
        npts, p = mp.shape[0], off.shape[0] - 1
        fxy, fvel = self.target_future_xy, self.target_future_vel
        fyaw, fval = self.target_future_heading, self.target_future_valid
        t = 0 if fxy is None else fxy.shape[0]
        specs: tuple[tuple[object, np.dtype, tuple[int, ...]], ...] = (
            (xy, _F32, (a, h, 2)),
            (vel, _F32, (a, h, 2)),
            (heading, _F32, (a, h)),
            (valid, _BOOL, (a, h)),
            (self.agent_type, _U8, (a,)),
            (self.agent_size, _F32, (a, 2)),
            (mp, _F32, (npts, 2)),
            (off, _I32, (p + 1,)),
            (self.map_type, _U8, (p,)),
            (self.map_attrs, _F32, (p, _N_MAP_ATTRS)),
            (self.map_element_id, _I64, (p,)),
            (self.origin_xy, _F64, (2,)),
            (self.timestamps_s, _F64, (h + t,)),
        )
        if fxy is not None:
            specs += ((fxy, _F32, (t, 2)), (fvel, _F32, (t, 2)), (fyaw, _F32, (t,)))
            specs += ((fval, _BOOL, (t,)),)
        elif fvel is not None or fyaw is not None or fval is not None:
            return False
        for arr, dt, shape in specs:
            if type(arr) is not np.ndarray or arr.dtype != dt or arr.shape != shape:
                return False
        ids = self.agent_track_id
        if not isinstance(ids, np.ndarray) or ids.shape != (a,):
            return False
        total = float(xy.sum()) + float(vel.sum()) + float(heading.sum()) + float(mp.sum())
        total += float(self.origin_xy.sum()) + self.heading_rad
        if fxy is not None and fvel is not None and fyaw is not None:
            total += float(fxy.sum()) + float(fvel.sum()) + float(fyaw.sum())
        if not math.isfinite(total):
            return False
        unobserved = ~valid
        if heading[unobserved].any() or xy[unobserved].any() or vel[unobserved].any():
            return False
        if not valid[0, -1] or abs(float(xy[0, -1, 0])) > 1e-3 or abs(float(xy[0, -1, 1])) > 1e-3:
            return False
        if int(self.agent_type.max(initial=0)) >= _N_AGENT_TYPES:
            return False
        if p < 0 or off[0] != 0 or off[-1] != npts or (p > 0 and (off[1:] <= off[:-1]).any()):
            return False
        if int(self.map_type.max(initial=0)) >= _N_MAP_TYPES:
            return False
        return bool(self.map_radius_m >= 0)

    def _validate_by_field(self) -> None:
        """The field-by-field checks: raise :class:`SampleError` naming the first problem."""
        sid = self.sample_id

        def fail(name: str, problem: str) -> None:
            raise SampleError(f"sample {sid}: field {name!r}: {problem}")

        def check(
            name: str, arr: object, dtype: type | np.dtype, shape: tuple[int | None, ...]
        ) -> None:
            if not isinstance(arr, np.ndarray):
                fail(name, f"expected numpy array, found {type(arr).__name__}")
            assert isinstance(arr, np.ndarray)
            if arr.dtype != np.dtype(dtype):
                fail(name, f"expected dtype {np.dtype(dtype)}, found {arr.dtype}")
            if arr.ndim != len(shape) or any(
                s is not None and s != d for s, d in zip(shape, arr.shape)
            ):
                fail(name, f"expected shape {shape}, found {arr.shape}")

        for name, enum in ENUM_FIELDS.items():
            value = getattr(self, name)
            if not isinstance(value, enum):
                known = ", ".join(m.value for m in enum)
                fail(name, f"expected a {enum.__name__} ({known}), found {value!r}")
        if self.agent_xy.ndim != 3 or self.agent_xy.shape[0] < 1:
            fail("agent_xy", f"expected (A>=1, H, 2), found {self.agent_xy.shape}")
        a, h = self.agent_xy.shape[:2]
        check("agent_xy", self.agent_xy, np.float32, (a, h, 2))
        check("agent_vel", self.agent_vel, np.float32, (a, h, 2))
        check("agent_heading", self.agent_heading, np.float32, (a, h))
        check("agent_valid", self.agent_valid, np.bool_, (a, h))
        check("agent_type", self.agent_type, np.uint8, (a,))
        check("agent_size", self.agent_size, np.float32, (a, 2))
        if not isinstance(self.agent_track_id, np.ndarray) or self.agent_track_id.shape != (a,):
            fail("agent_track_id", f"expected ({a},) array of str")
        for name in ("agent_xy", "agent_vel", "agent_heading"):
            arr = getattr(self, name)
            if not np.isfinite(arr).all():
                fail(name, "non-finite values")
            if np.any(arr[~self.agent_valid] != 0):
                fail(name, "invalid (unobserved) entries must be 0")
        if not self.agent_valid[0, -1]:
            fail("agent_valid", "the target must be observed at the last history step")
        if np.abs(self.agent_xy[0, -1]).max() > 1e-3:
            fail(
                "agent_xy", f"target at step H must be at the origin, found {self.agent_xy[0, -1]}"
            )
        if int(self.agent_type.max(initial=0)) >= len(AgentType):
            fail("agent_type", "unknown code")
        future = (
            self.target_future_xy,
            self.target_future_vel,
            self.target_future_heading,
            self.target_future_valid,
        )
        if any(f is None for f in future) and not all(f is None for f in future):
            fail("target_future_*", "either all future fields are set or none")
        if self.target_future_xy is not None:
            t = self.target_future_xy.shape[0]
            check("target_future_xy", self.target_future_xy, np.float32, (t, 2))
            check("target_future_vel", self.target_future_vel, np.float32, (t, 2))
            check("target_future_heading", self.target_future_heading, np.float32, (t,))
            check("target_future_valid", self.target_future_valid, np.bool_, (t,))
            for name in ("target_future_xy", "target_future_vel", "target_future_heading"):
                if not np.isfinite(getattr(self, name)).all():
                    fail(name, "non-finite values")
        npts = self.map_points.shape[0] if self.map_points.ndim == 2 else -1
        check("map_points", self.map_points, np.float32, (npts, 2))
        if not np.isfinite(self.map_points).all():
            fail("map_points", "non-finite values")
        check("map_offsets", self.map_offsets, np.int32, (None,))
        p = self.map_offsets.shape[0] - 1
        if p < 0 or self.map_offsets[0] != 0 or self.map_offsets[-1] != npts:
            fail("map_offsets", f"must start at 0 and end at {npts}")
        if p > 0 and np.any(np.diff(self.map_offsets) < 1):
            fail("map_offsets", "every polyline needs at least one point")
        check("map_type", self.map_type, np.uint8, (p,))
        check("map_attrs", self.map_attrs, np.float32, (p, len(MAP_ATTR_NAMES)))
        check("map_element_id", self.map_element_id, np.int64, (p,))
        if int(self.map_type.max(initial=0)) >= len(MapElementType):
            fail("map_type", "unknown code")
        check("origin_xy", self.origin_xy, np.float64, (2,))
        if not np.isfinite(self.origin_xy).all() or not math.isfinite(self.heading_rad):
            fail("origin_xy/heading_rad", "non-finite frame")
        check("timestamps_s", self.timestamps_s, np.float64, (None,))
        if self.timestamps_s.shape[0] != h + self.future_steps:
            fail(
                "timestamps_s",
                f"expected {h + self.future_steps} steps, found {self.timestamps_s.shape[0]}",
            )
        if self.map_radius_m < 0:
            fail("map_radius_m", "must be >= 0")

    # ------------------------------------------------------------- comparisons
    def equals(self, other: Sample, atol: float = 0.0) -> bool:
        """Field-wise equality (arrays compared exactly unless ``atol`` > 0)."""
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None:
                    return False
                a, b = np.asarray(a), np.asarray(b)
                if a.shape != b.shape or a.dtype != b.dtype:
                    return False
                if a.dtype.kind in "fc":
                    if not np.allclose(a, b, atol=atol, rtol=0, equal_nan=True):
                        return False
                elif not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True
