"""Seeded synthetic traffic written in the real INTERACTION and Argoverse 1 raw formats.

The generated files are read by the same adapters as the real releases
(:class:`~gneva_data.sources.interaction.InteractionAdapter`,
:class:`~gneva_data.sources.argoverse1.Argoverse1Adapter`), with a *known* ground truth: the
probability of each exit per approach, the exit lane polylines, and the exit every vehicle took
(:class:`SynthManifest`, also written as ``synth_truth.json``).

Scenes (world frame, metres, lanes 3.5 m wide, right-hand traffic):

* ``roundabout``: a one-lane ring (radius 20 m, counter-clockwise) with 4 two-way arms;
  a vehicle takes exit 1 / 2 / 3 (right / straight / left) with configured probabilities.
* ``intersection``: a four-way intersection, 4 approaches, each with left / straight / right
  connector lanes (probabilities 0.25 / 0.5 / 0.25 by default), stop lines and crosswalks
  (pedestrians walk on them).
* ``merge``: a two-lane main road with an on-ramp and an acceleration lane; ramp vehicles merge
  into the right lane, main-road vehicles keep their lane or change lane with known probabilities.

Traffic: each vehicle follows a route polyline (lane centrelines, or a smooth lane-change blend
between two parallel lanes) by arc-length integration at 10 Hz. Its speed tends to its desired
speed (normal, default N(10, 1.5) m/s) but not above a curvature limit looked up ahead
(lateral acceleration <= 2 m/s^2), with bounded acceleration / deceleration, and keeps a gap
to the vehicle ahead (same approach queue, and any same-direction vehicle ahead within 40 m,
e.g. on the ring or after a merge). Crossing traffic is not modelled (no yielding, no signals),
so paths that cross or merge at an angle can come close. A small AR(1) lateral offset is
added. Everything is drawn from ``numpy.random.default_rng`` seeded by the caller: the same
seed gives identical bytes.

Writers:

* :func:`write_interaction` — ``maps/<LOCATION>.osm`` (lat/lon by inverting the INTERACTION
  projection: UTM zone 31, minus the projection of lat 0 / lon 0, as
  :func:`gneva_data.maps.lanelet2.project_latlon`) and ``.osm_xy``, raw recordings
  ``recorded_trackfiles/<LOCATION>/{vehicle,pedestrian}_tracks_000.csv`` and case files
  ``train/<LOCATION>_train.csv`` / ``val/<LOCATION>_val.csv`` cut like the devkit.
* :func:`write_argoverse1` — ``{train,val,test_obs}/data/<id>.csv`` and
  ``map_files/pruned_argoverse_SYN_10000_vector_map.xml`` (city ``SYN``; the three scenes sit
  side by side in that one city map).

Package layout (everything public is re-exported here; import from ``gneva_data.synth``):

* ``config.py`` — named constants (lane width, simulation step, scene placements, the
  INTERACTION devkit cut, the Argoverse 1 scenario layout and batching) and
  :class:`SynthConfig` (traffic parameters).
* ``geometry.py`` — :class:`SynthLane`, :class:`SynthRoute`, :class:`SceneGeometry` and the
  polyline helpers (:func:`resample`, :func:`left_normals`, :func:`lane_borders`).
* ``scenes.py`` — the roundabout / intersection / merge layouts and :func:`build_scene`.
* ``traffic.py`` — the 10 Hz car-following simulation, route and speed draws, INTERACTION
  recordings (vehicles, pedestrians) and Argoverse 1 scenario placements.
* ``truth.py`` — :class:`LocationTruth` and :class:`SynthManifest` (``synth_truth.json``).
* ``writers.py`` — :func:`write_interaction` and :func:`write_argoverse1` (map XML, CSV bytes,
  devkit cut).
"""

from __future__ import annotations

from gneva_data.synth.config import (
    ARGOVERSE_AV_TRACK_NUMBER,
    ARGOVERSE_BASE_TIMESTAMP_S,
    ARGOVERSE_BATCH_SCENARIOS,
    ARGOVERSE_BATCH_SEED_OFFSET,
    ARGOVERSE_CITY,
    ARGOVERSE_LANE_ID_BASE,
    ARGOVERSE_LANE_IDS_PER_SCENE,
    ARGOVERSE_MAP_NAME,
    ARGOVERSE_MAX_OTHERS,
    ARGOVERSE_MIN_OTHERS,
    ARGOVERSE_OBS_STEPS,
    ARGOVERSE_PLACEMENT,
    ARGOVERSE_SCENARIO_SPACING_S,
    ARGOVERSE_SPLITS,
    ARGOVERSE_START_JITTER_S,
    ARGOVERSE_STEPS,
    ARGOVERSE_TRACK_ID_PREFIX,
    ARGOVERSE_TRACK_IDS_PER_SCENARIO,
    DEVKIT_BLOCKS_PER_FRAME,
    DEVKIT_GAP_BLOCKS,
    DEVKIT_TRAIN_FRACTION,
    DT_S,
    FIRST_FRAME_ID,
    HALF_LANE_M,
    INTERACTION_LOCATIONS,
    INTERACTION_PEDESTRIAN_TRACKS,
    INTERACTION_PLACEMENT,
    INTERACTION_VEHICLE_TRACKS,
    LANE_WIDTH_M,
    LANELET2_FIRST_NODE_ID,
    LANELET2_FIRST_RELATION_ID,
    LANELET2_FIRST_WAY_ID,
    MAP_POINT_STEP_M,
    MS_PER_FRAME,
    ROUTE_STEP_M,
    SCENES,
    SynthConfig,
)
from gneva_data.synth.geometry import (
    SceneGeometry,
    SynthLane,
    SynthRoute,
    lane_borders,
    left_normals,
    resample,
)
from gneva_data.synth.scenes import build_scene
from gneva_data.synth.truth import LocationTruth, SynthManifest
from gneva_data.synth.writers import tid_of, write_argoverse1, write_interaction, xy_to_latlon

__all__ = [
    "ARGOVERSE_AV_TRACK_NUMBER",
    "ARGOVERSE_BASE_TIMESTAMP_S",
    "ARGOVERSE_BATCH_SCENARIOS",
    "ARGOVERSE_BATCH_SEED_OFFSET",
    "ARGOVERSE_CITY",
    "ARGOVERSE_LANE_IDS_PER_SCENE",
    "ARGOVERSE_LANE_ID_BASE",
    "ARGOVERSE_MAP_NAME",
    "ARGOVERSE_MAX_OTHERS",
    "ARGOVERSE_MIN_OTHERS",
    "ARGOVERSE_OBS_STEPS",
    "ARGOVERSE_PLACEMENT",
    "ARGOVERSE_SCENARIO_SPACING_S",
    "ARGOVERSE_SPLITS",
    "ARGOVERSE_START_JITTER_S",
    "ARGOVERSE_STEPS",
    "ARGOVERSE_TRACK_IDS_PER_SCENARIO",
    "ARGOVERSE_TRACK_ID_PREFIX",
    "DEVKIT_BLOCKS_PER_FRAME",
    "DEVKIT_GAP_BLOCKS",
    "DEVKIT_TRAIN_FRACTION",
    "DT_S",
    "FIRST_FRAME_ID",
    "HALF_LANE_M",
    "INTERACTION_LOCATIONS",
    "INTERACTION_PEDESTRIAN_TRACKS",
    "INTERACTION_PLACEMENT",
    "INTERACTION_VEHICLE_TRACKS",
    "LANELET2_FIRST_NODE_ID",
    "LANELET2_FIRST_RELATION_ID",
    "LANELET2_FIRST_WAY_ID",
    "LANE_WIDTH_M",
    "MAP_POINT_STEP_M",
    "MS_PER_FRAME",
    "ROUTE_STEP_M",
    "SCENES",
    "LocationTruth",
    "SceneGeometry",
    "SynthConfig",
    "SynthLane",
    "SynthManifest",
    "SynthRoute",
    "build_scene",
    "lane_borders",
    "left_normals",
    "resample",
    "tid_of",
    "write_argoverse1",
    "write_interaction",
    "xy_to_latlon",
]
