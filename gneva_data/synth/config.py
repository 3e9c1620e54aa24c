"""Constants of the synthetic generator (geometry, placements, file formats) and :class:`SynthConfig`.

Every number that fixes the written bytes (lane width, simulation step, scene placements, the
INTERACTION devkit cut, the Argoverse 1 scenario layout and batching) is named here, so that
the other modules of :mod:`gneva_data.synth` hold no magic numbers of their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gneva_data.errors import ConfigError
from gneva_data.sources.interaction import BLOCK_STEPS, BLOCK_STRIDE, FRAME_DT_S

# ============================================================================ geometry, simulation
#: Lane width (m) of every synthetic lane.
LANE_WIDTH_M = 3.5
#: Half a lane width (m): lane centreline to border, and :attr:`SynthManifest.exit_distance_m`.
HALF_LANE_M = LANE_WIDTH_M / 2.0
#: Simulation step (s): 10 Hz, the frame spacing of both INTERACTION and Argoverse 1.
DT_S = 0.1
#: Spacing (m) of the route polylines by arc length (the simulation's position grid).
ROUTE_STEP_M = 0.5
#: Spacing (m) of the written map polylines (lanelet borders, Argoverse lane centrelines).
MAP_POINT_STEP_M = 2.0
#: The scene kinds, in generation order (a scene's index seeds its INTERACTION generator).
SCENES: tuple[str, ...] = ("roundabout", "intersection", "merge")

# ============================================================================ INTERACTION
#: INTERACTION-like location name of each scene (carries the scenario label word).
INTERACTION_LOCATIONS: dict[str, str] = {
    "roundabout": "SY_SYN_Roundabout_RA",
    "intersection": "SY_SYN_Intersection_IX",
    "merge": "SY_SYN_Merging_MG",
}
#: Scene placement (origin x, y in m; rotation in rad) in the INTERACTION location frames.
#: Each location has its own frame (like the real data, all near 1000 m), rotated so that the
#: scenes do not overlap when a location is read with another location's map.
INTERACTION_PLACEMENT: dict[str, tuple[float, float, float]] = {
    "roundabout": (1000.0, 1000.0, 0.0),
    "intersection": (1000.0, 1000.0, math.pi / 4),
    "merge": (880.0, 920.0, math.pi / 9),
}
#: File name of the one raw vehicle recording per location.
INTERACTION_VEHICLE_TRACKS = "vehicle_tracks_000.csv"
#: File name of the pedestrian recording (written only where the scene has crosswalks).
INTERACTION_PEDESTRIAN_TRACKS = "pedestrian_tracks_000.csv"
#: First frame id of a recording and of a case (INTERACTION frames are 1-based).
FIRST_FRAME_ID = 1
#: ``timestamp_ms`` per frame id (``timestamp_ms = 100 * frame_id``, from FRAME_DT_S = 0.1 s).
MS_PER_FRAME = round(1000 * FRAME_DT_S)
#: Devkit cut: a case is a block of BLOCK_STEPS = 40 frames (10 history + 30 future), blocks
#: start every BLOCK_STRIDE = 20 frames from frame 1 (the INTERACTION adapter's constants,
#: imported from :mod:`gneva_data.sources.interaction`), so a frame lies in this many
#: overlapping blocks: block (f - 1) // BLOCK_STRIDE and the one before it.
DEVKIT_BLOCKS_PER_FRAME = BLOCK_STEPS // BLOCK_STRIDE
#: Devkit cut: the first 80 % of the kept blocks (those some vehicle spans fully) are train.
DEVKIT_TRAIN_FRACTION = 0.8
#: Devkit cut: blocks dropped between train and val (they overlap the last train block).
DEVKIT_GAP_BLOCKS = 1
#: Id of the first node of a written Lanelet2 map (nodes are numbered on from it).
LANELET2_FIRST_NODE_ID = 1000
#: Id of the first way (lane border, stop line, crosswalk edge) of a written Lanelet2 map.
LANELET2_FIRST_WAY_ID = 10000
#: Id of the first lanelet relation (relation ``k`` is lane ``k`` of the scene).
LANELET2_FIRST_RELATION_ID = 30000

# ============================================================================ Argoverse 1
#: The one Argoverse city of the synthetic release.
ARGOVERSE_CITY = "SYN"
#: Its vector map file name (``map_files/<name>``), in the Argoverse naming pattern.
ARGOVERSE_MAP_NAME = f"pruned_argoverse_{ARGOVERSE_CITY}_10000_vector_map.xml"
#: Scene placement in the Argoverse city ``SYN`` (side by side, 1 km apart).
ARGOVERSE_PLACEMENT: dict[str, tuple[float, float, float]] = {
    "roundabout": (1000.0, 1000.0, 0.0),
    "intersection": (2000.0, 1000.0, 0.0),
    "merge": (2900.0, 1000.0, 0.0),
}
#: (split, folder, fraction of scenario ids): consecutive blocks of ids, 70 / 15 / 15 %.
ARGOVERSE_SPLITS: tuple[tuple[str, str, float], ...] = (
    ("train", "train", 0.7),
    ("val", "val", 0.15),
    ("test", "test_obs", 0.15),
)
#: Steps per scenario file (5 s at 10 Hz): 20 observed + 30 future.
ARGOVERSE_STEPS = 50
#: Observed steps, the only ones written for test scenarios (``test_obs``).
ARGOVERSE_OBS_STEPS = 20
#: Scenarios drawn per generator batch (each batch from its own seeded generator).
ARGOVERSE_BATCH_SCENARIOS = 1000
#: Batch ``b`` draws from ``default_rng([seed, ARGOVERSE_BATCH_SEED_OFFSET + b])``.
ARGOVERSE_BATCH_SEED_OFFSET = 1000
#: Least OTHERS per scenario (beside the AGENT and the AV).
ARGOVERSE_MIN_OTHERS = 1
#: Most OTHERS per scenario (drawn uniformly between the two).
ARGOVERSE_MAX_OTHERS = 6
#: Track-id numbers per scenario: AGENT = 16 s + 1, OTHERS follow (the AV is number 0).
ARGOVERSE_TRACK_IDS_PER_SCENARIO = 16
#: Track-id number of the AV (``00000000-0000-0000-0000-000000000000``).
ARGOVERSE_AV_TRACK_NUMBER = 0
#: Track ids are this prefix and the 12-digit, zero-padded track-id number.
ARGOVERSE_TRACK_ID_PREFIX = "00000000-0000-0000-0000-"
#: Start time (s) of scenario 0 (``TIMESTAMP`` column, seconds like the real release).
ARGOVERSE_BASE_TIMESTAMP_S = 315_969_000.0
#: Scenario ``s`` starts ``ARGOVERSE_SCENARIO_SPACING_S * s`` after scenario 0 ...
ARGOVERSE_SCENARIO_SPACING_S = 10.0
#: ... plus a uniform jitter in [0, ARGOVERSE_START_JITTER_S) s.
ARGOVERSE_START_JITTER_S = 0.1
#: Lane id of local lane ``l`` of scene index ``k``: base + ``ARGOVERSE_LANE_IDS_PER_SCENE * k + l``.
ARGOVERSE_LANE_ID_BASE = 9_000_000
#: Lane-id block of one scene (local lane ids stay below it).
ARGOVERSE_LANE_IDS_PER_SCENE = 1000


# ============================================================================ configuration
@dataclass(frozen=True)
class SynthConfig:
    """Traffic parameters (probabilities are per approach and must sum to 1).

    Attributes:
        intersection_turn_probs: P(left), P(straight), P(right) at each intersection approach.
        roundabout_exit_probs: P(exit 1), P(exit 2), P(exit 3) (1 = first exit counter-clockwise,
            i.e. a right turn).
        merge_change_probs: P(lane change) for main-road vehicles in the left / right lane
            (ramp vehicles always merge into the right lane).
        speed_mean_mps, speed_std_mps: desired speed distribution (clipped to mean +- 3 std,
            at least 3 m/s).
        lateral_accel_mps2: curvature speed limit, v <= sqrt(a / kappa).
        accel_mps2, decel_mps2: bounds of longitudinal acceleration / deceleration.
        lateral_noise_m: standard deviation of the AR(1) lateral offset.
        headway_s: minimum gap between two spawns on one approach (plus an exponential gap).
    """

    intersection_turn_probs: tuple[float, float, float] = (0.25, 0.5, 0.25)
    roundabout_exit_probs: tuple[float, float, float] = (0.3, 0.45, 0.25)
    merge_change_probs: tuple[float, float] = (0.25, 0.3)
    speed_mean_mps: float = 10.0
    speed_std_mps: float = 1.5
    lateral_accel_mps2: float = 2.0
    accel_mps2: float = 1.5
    decel_mps2: float = 3.0
    lateral_noise_m: float = 0.1
    headway_s: float = 4.0

    def validate(self) -> None:
        """Raise :class:`ConfigError` when a probability vector is not a distribution."""
        for name in ("intersection_turn_probs", "roundabout_exit_probs"):
            p = np.asarray(getattr(self, name), np.float64)
            if p.shape != (3,) or (p < 0).any() or abs(p.sum() - 1.0) > 1e-9:
                raise ConfigError(
                    f"SynthConfig.{name}: expected 3 probabilities >= 0 summing to 1, "
                    f"found {p.tolist()}"
                )
        q = np.asarray(self.merge_change_probs, np.float64)
        if q.shape != (2,) or (q < 0).any() or (q > 1).any():
            raise ConfigError(
                f"SynthConfig.merge_change_probs: expected 2 probabilities in [0, 1], "
                f"found {q.tolist()}"
            )
        if self.speed_mean_mps <= 0 or self.speed_std_mps < 0:
            raise ConfigError(
                "SynthConfig: speed_mean_mps must be > 0 and speed_std_mps >= 0, found "
                f"{self.speed_mean_mps}, {self.speed_std_mps}"
            )


def _check_scenes(scenes: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    scenes = tuple(scenes)
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes or len(set(scenes)) != len(scenes):
        raise ConfigError(
            f"scenes must be distinct names from {list(SCENES)}, found {list(scenes)}"
        )
    return scenes
