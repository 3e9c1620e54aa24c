"""Ground truth of a generated release: :class:`SynthManifest` (``synth_truth.json``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gneva_data.errors import ConfigError
from gneva_data.synth.config import HALF_LANE_M
from gneva_data.synth.geometry import SceneGeometry


@dataclass
class LocationTruth:
    """Ground truth of one location (INTERACTION) or scene of the Argoverse city.

    Attributes:
        location: Location name (INTERACTION) or ``SYN/<scene>`` (Argoverse).
        scene: Scene kind.
        exit_probs: approach → exit name → P(exit | approach).
        manoeuvre_exits: approach → manoeuvre → exit name.
        exit_polylines_xy: exit name → (n, 2) world polyline of the exit lane centreline.
        track_exits: track id → exit actually taken (every generated vehicle).
        track_approaches: track id → approach.
    """

    location: str
    scene: str
    exit_probs: dict[str, dict[str, float]]
    manoeuvre_exits: dict[str, dict[str, str]]
    exit_polylines_xy: dict[str, np.ndarray]
    track_exits: dict[str, str] = field(default_factory=dict)
    track_approaches: dict[str, str] = field(default_factory=dict)


@dataclass
class SynthManifest:
    """What was generated, with its ground truth (``synth_truth.json`` beside the data).

    Attributes:
        dataset: ``interaction`` or ``argoverse1``.
        seed: The generator seed.
        scenes: Scenes generated.
        locations: Location key → :class:`LocationTruth`.
        scenarios: Argoverse only: one dict per scenario (``id``, ``split``, ``location``,
            ``agent_track_id``, ``approach``, ``exit``).
        exit_distance_m: :meth:`classify_exit` gives ``none`` farther than this from every
            exit lane centreline (half a lane width).
    """

    dataset: str
    seed: int
    scenes: tuple[str, ...]
    locations: dict[str, LocationTruth]
    scenarios: list[dict[str, Any]] = field(default_factory=list)
    exit_distance_m: float = HALF_LANE_M

    def classify_exit(self, location: str, xy_world: np.ndarray) -> np.ndarray:
        """Nearest exit branch of each world position.

        Args:
            location: A key of :attr:`locations`.
            xy_world: (N, 2) world positions (m), or anything that reshapes to it.

        Returns:
            (N,) str: the exit name, ``none`` where farther than ``exit_distance_m`` from every
            exit lane centreline.

        Raises:
            ConfigError: unknown location.
        """
        if location not in self.locations:
            raise ConfigError(
                f"unknown synthetic location {location!r}; expected one of {sorted(self.locations)}"
            )
        truth = self.locations[location]
        xy = np.asarray(xy_world, np.float64).reshape(-1, 2)
        names = sorted(truth.exit_polylines_xy)
        dist = np.stack([_polyline_distance(xy, truth.exit_polylines_xy[n]) for n in names], 1)
        best = np.argmin(dist, axis=1)
        out = np.asarray(names, dtype=object)[best]
        out[dist[np.arange(len(xy)), best] > self.exit_distance_m] = "none"
        return out.astype(str)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (arrays as nested lists, sorted keys when dumped)."""
        locs = {}
        for key, t in self.locations.items():
            locs[key] = {
                "scene": t.scene,
                "exit_probs": t.exit_probs,
                "manoeuvre_exits": t.manoeuvre_exits,
                "exit_polylines_xy": {
                    k: np.round(v, 4).tolist() for k, v in t.exit_polylines_xy.items()
                },
                "track_exits": t.track_exits,
                "track_approaches": t.track_approaches,
            }
        return {
            "dataset": self.dataset,
            "seed": self.seed,
            "scenes": list(self.scenes),
            "exit_distance_m": self.exit_distance_m,
            "locations": locs,
            "scenarios": self.scenarios,
        }

    def write(self, path: Path) -> None:
        """Write the manifest as JSON (deterministic bytes: sorted keys, indent 1).

        Args:
            path: Output file, by convention ``<root>/synth_truth.json``.
        """
        Path(path).write_text(json.dumps(self.to_json_dict(), sort_keys=True, indent=1) + "\n")

    @classmethod
    def read(cls, path: Path) -> SynthManifest:
        """Read a manifest written by :meth:`write`.

        Args:
            path: The ``synth_truth.json`` file.

        Returns:
            The manifest, exit polylines as float64 arrays.
        """
        d = json.loads(Path(path).read_text())
        locs = {
            k: LocationTruth(
                location=k,
                scene=v["scene"],
                exit_probs=v["exit_probs"],
                manoeuvre_exits=v["manoeuvre_exits"],
                exit_polylines_xy={
                    n: np.asarray(p, np.float64) for n, p in v["exit_polylines_xy"].items()
                },
                track_exits=v["track_exits"],
                track_approaches=v["track_approaches"],
            )
            for k, v in d["locations"].items()
        }
        return cls(
            dataset=d["dataset"],
            seed=int(d["seed"]),
            scenes=tuple(d["scenes"]),
            locations=locs,
            scenarios=d["scenarios"],
            exit_distance_m=float(d["exit_distance_m"]),
        )


def _polyline_distance(xy: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(N,) distance of points (N, 2) to a polyline (m, 2) (vectorised over segments)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    denom = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((xy[:, None, :] - a[None]) * ab[None]).sum(-1) / denom, 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    return np.sqrt(((xy[:, None, :] - proj) ** 2).sum(-1)).min(axis=1)


def _location_truth(key: str, geom: SceneGeometry) -> LocationTruth:
    probs: dict[str, dict[str, float]] = {}
    mans: dict[str, dict[str, str]] = {}
    for r in geom.routes:
        probs.setdefault(r.approach, {})
        probs[r.approach][r.exit_name] = probs[r.approach].get(r.exit_name, 0.0) + r.probability
        mans.setdefault(r.approach, {})[r.manoeuvre] = r.exit_name
    return LocationTruth(
        location=key,
        scene=geom.scene,
        exit_probs=probs,
        manoeuvre_exits=mans,
        exit_polylines_xy=dict(geom.exits),
    )
