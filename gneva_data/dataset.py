"""The lazy torch Dataset over a gneva cache, and ``collate`` (batch layout: :mod:`gneva_data.batch`).

Usage::

    ds = GnevaDataset("cache/", "train", history_steps=10)
    loader = DataLoader(ds, batch_size=64, shuffle=True, num_workers=4, collate_fn=ds.collate_fn)

``ds[i]`` is a :class:`~gneva_data.sample.Sample`. :attr:`GnevaDataset.collate_fn` collates a
list of those and fills the batch's ``index`` with each sample's dataset index (found from its
``sample_id`` by binary search over a sorted numpy array); the plain :func:`collate` takes the
indices as an argument (``-1`` when not given).

Per-sample state lives in numpy arrays (shard codes, positions, sample ids) and a polars
frame, never in Python object lists, so DataLoader workers do not copy-on-access it. Shard
readers are opened lazily in each process: after a fork (``os.getpid()`` changed) the
parent's readers are dropped and reopened. ``__getitem__`` and ``collate`` use only numpy,
the shard readers and torch, never polars (polars' thread pool is not fork-safe: a forked
worker that calls polars can deadlock).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import torch
from torch.utils.data import Dataset

from gneva_data.batch import BATCH_KEYS, DEFAULT_MAX_POLYLINE_POINTS, STRING_KEYS, Batch
from gneva_data.cache.layout import CacheLayout, read_index, read_parquet_safely
from gneva_data.cache.shards import CHUNK_CACHE_CHUNKS, ChunkCache, ShardReader
from gneva_data.errors import CacheError, ConfigError, CorruptShardError, SampleError
from gneva_data.sample import Sample
from gneva_data.types import MAP_ATTR_NAMES, ScenarioLabel, Split

_LABEL_CODES = {m: m.code for m in ScenarioLabel}
_SPLIT_VALUES = frozenset(s.value for s in Split)


def cut_history(sample: Sample, history_steps: int) -> Sample:
    """Keep only the last ``history_steps`` history steps of ``sample``.

    Agents not observed in the kept window stay in the sample (same rows, same track ids)
    with an all-False ``agent_valid`` row; collate keeps them as real rows (``agent_mask``
    True) whose steps are all invalid.

    Raises:
        ConfigError: ``history_steps`` < 1 or more than the sample has.
    """
    h = sample.history_steps
    if not 1 <= history_steps <= h:
        raise ConfigError(
            f"sample {sample.sample_id}: history_steps must be in [1, {h}], found {history_steps}"
        )
    if history_steps == h:
        return sample
    cut = h - history_steps
    return replace(
        sample,
        agent_xy=sample.agent_xy[:, cut:],
        agent_vel=sample.agent_vel[:, cut:],
        agent_heading=sample.agent_heading[:, cut:],
        agent_valid=sample.agent_valid[:, cut:],
        timestamps_s=sample.timestamps_s[cut:],
    )


def cut_future(sample: Sample, future_steps: int) -> Sample:
    """Keep only the first ``future_steps`` ground-truth steps of ``sample``.

    For example Argoverse 2's 60 future steps cut to the 30 of the other datasets for a
    cross-dataset protocol.

    Samples without ground truth (test samples) are returned as they are.

    Raises:
        ConfigError: ``future_steps`` < 1 or more than the sample has.
    """
    t = sample.future_steps
    if sample.target_future_xy is None or t == 0:
        return sample
    if not 1 <= future_steps <= t:
        raise ConfigError(
            f"sample {sample.sample_id}: future_steps must be in [1, {t}], found {future_steps}"
        )
    if future_steps == t:
        return sample
    h = sample.history_steps
    fv, fh, fvalid = (
        sample.target_future_vel,
        sample.target_future_heading,
        sample.target_future_valid,
    )
    assert fv is not None and fh is not None and fvalid is not None
    return replace(
        sample,
        target_future_xy=sample.target_future_xy[:future_steps],
        target_future_vel=fv[:future_steps],
        target_future_heading=fh[:future_steps],
        target_future_valid=fvalid[:future_steps],
        timestamps_s=sample.timestamps_s[: h + future_steps],
    )


def _polyline_pieces(
    offsets_start: np.ndarray, offsets_end: np.ndarray, max_points: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut polylines [start, end) into pieces of <= max_points that share their end points.

    Returns:
        (piece_polyline, piece_start, piece_len), one entry per piece, int64.
    """
    n = offsets_end - offsets_start
    step = max_points - 1
    pieces = np.where(n <= max_points, 1, (n - 2) // step + 1)
    piece_poly = np.repeat(np.arange(n.shape[0]), pieces)
    first = np.cumsum(pieces) - pieces
    k = np.arange(piece_poly.shape[0]) - first[piece_poly]
    start = offsets_start[piece_poly] + k * step
    length = np.minimum(max_points, offsets_end[piece_poly] - start)
    return piece_poly, start, length


def collate(
    samples: Sequence[Sample],
    max_polyline_points: int = DEFAULT_MAX_POLYLINE_POINTS,
    *,
    index: Sequence[int] | np.ndarray | None = None,
) -> Batch:
    """Pad a list of samples into a :class:`~gneva_data.batch.Batch` (layout: its module).

    A = max agents (>= 1); P = max polyline pieces per sample (>= 1, all False when no sample
    has a map); L = ``max_polyline_points`` (fixed, so batches have the same last dims);
    T = max future steps (>= 1; test samples have all-False ``target_future_valid``).

    Args:
        samples: B samples with the same number of history steps.
        max_polyline_points: L; longer polylines are cut into consecutive pieces sharing their
            end points (a polyline of n > L points gives ceil((n - 1) / (L - 1)) pieces).
        index: Dataset index of each sample for ``batch["index"]``; -1 when None.

    Raises:
        ConfigError: Empty batch, L < 2, or a wrong-length ``index``.
        SampleError: Samples with different history lengths.
    """
    b = len(samples)
    if b == 0:
        raise ConfigError("collate: empty batch")
    if max_polyline_points < 2:
        raise ConfigError(f"max_polyline_points must be >= 2, found {max_polyline_points}")
    arrays = {
        **_agent_arrays(samples, _history_steps(samples)),
        **_future_arrays(samples),
        **_frame_arrays(samples),
        **_map_arrays(samples, max_polyline_points),
        "index": _index_array(index, b),
    }
    return Batch(
        **{key: torch.from_numpy(arrays[key]) for key in BATCH_KEYS if key not in STRING_KEYS},
        sample_id=[s.sample_id for s in samples],
        location=[s.location for s in samples],
    )


def _history_steps(samples: Sequence[Sample]) -> int:
    """H, the history length all ``samples`` share.

    Raises:
        SampleError: Samples with different history lengths.
    """
    hs = {s.history_steps for s in samples}
    if len(hs) != 1:
        raise SampleError(
            f"collate: samples have different history lengths {sorted(hs)} "
            "(set GnevaDataset(history_steps=...) to cut them to one length)"
        )
    return hs.pop()


def _agent_arrays(samples: Sequence[Sample], h: int) -> dict[str, np.ndarray]:
    """The ``AGENT_KEYS`` arrays of a batch, padded to A = max agents (>= 1)."""
    b = len(samples)
    n_agents = np.array([s.num_agents for s in samples])
    a = int(max(1, n_agents.max()))
    agent_xy = np.zeros((b, a, h, 2), np.float32)
    agent_vel = np.zeros((b, a, h, 2), np.float32)
    agent_heading = np.zeros((b, a, h), np.float32)
    agent_valid = np.zeros((b, a, h), np.bool_)
    agent_type = np.zeros((b, a), np.int64)
    agent_size = np.zeros((b, a, 2), np.float32)
    for i, s in enumerate(samples):
        na = s.num_agents
        agent_xy[i, :na] = s.agent_xy
        agent_vel[i, :na] = s.agent_vel
        agent_heading[i, :na] = s.agent_heading
        agent_valid[i, :na] = s.agent_valid
        agent_type[i, :na] = s.agent_type
        agent_size[i, :na] = s.agent_size
    np.nan_to_num(agent_size, copy=False, nan=0.0)
    return {
        "agent_xy": agent_xy,
        "agent_vel": agent_vel,
        "agent_heading": agent_heading,
        "agent_valid": agent_valid,
        "agent_type": agent_type,
        "agent_size": agent_size,
        "agent_mask": np.arange(a)[None, :] < n_agents[:, None],
    }


def _future_arrays(samples: Sequence[Sample]) -> dict[str, np.ndarray]:
    """The ``FUTURE_KEYS`` arrays, padded to T = max future steps (>= 1; zeros without one)."""
    b = len(samples)
    t = max(1, max(s.future_steps for s in samples))
    fut_xy = np.zeros((b, t, 2), np.float32)
    fut_vel = np.zeros((b, t, 2), np.float32)
    fut_heading = np.zeros((b, t), np.float32)
    fut_valid = np.zeros((b, t), np.bool_)
    has_future = np.zeros(b, np.bool_)
    for i, s in enumerate(samples):
        if s.target_future_xy is not None:
            nt = s.target_future_xy.shape[0]
            fut_xy[i, :nt] = s.target_future_xy
            fut_vel[i, :nt] = s.target_future_vel
            fut_heading[i, :nt] = s.target_future_heading
            fut_valid[i, :nt] = s.target_future_valid
            has_future[i] = True
    return {
        "target_future_xy": fut_xy,
        "target_future_vel": fut_vel,
        "target_future_heading": fut_heading,
        "target_future_valid": fut_valid,
        "has_future": has_future,
    }


def _frame_arrays(samples: Sequence[Sample]) -> dict[str, np.ndarray]:
    """``origin_xy`` (B, 2), ``heading_rad`` (B,) (world frame) and ``scenario_label`` (B,)."""
    b = len(samples)
    origin_xy = np.zeros((b, 2), np.float64)
    heading_rad = np.zeros(b, np.float64)
    label = np.zeros(b, np.int64)
    for i, s in enumerate(samples):
        origin_xy[i] = s.origin_xy
        heading_rad[i] = s.heading_rad
        label[i] = _LABEL_CODES[ScenarioLabel(s.scenario_label)]
    return {"origin_xy": origin_xy, "heading_rad": heading_rad, "scenario_label": label}


def _map_arrays(samples: Sequence[Sample], lp: int) -> dict[str, np.ndarray]:
    """The ``MAP_KEYS`` arrays: every polyline cut into pieces of <= ``lp`` points, (B, P, L).

    All samples' polylines are cut at once and scattered into the padded layout;
    P = max pieces per sample (>= 1).
    """
    b = len(samples)
    k = len(MAP_ATTR_NAMES)
    n_points = np.array([s.map_points.shape[0] for s in samples], np.int64)
    n_poly = np.array([s.num_polylines for s in samples], np.int64)
    base = np.cumsum(n_points) - n_points
    points = np.concatenate([s.map_points for s in samples]).reshape(-1, 2)
    offs_start = np.concatenate(
        [s.map_offsets[:-1].astype(np.int64) + o for s, o in zip(samples, base)]
    )
    offs_end = np.concatenate(
        [s.map_offsets[1:].astype(np.int64) + o for s, o in zip(samples, base)]
    )
    types = np.concatenate([s.map_type for s in samples])
    attrs = np.concatenate([s.map_attrs for s in samples]).reshape(-1, k)
    poly_sample = np.repeat(np.arange(b), n_poly)
    piece_poly, piece_start, piece_len = _polyline_pieces(offs_start, offs_end, lp)
    piece_sample = poly_sample[piece_poly]
    per_sample = np.bincount(piece_sample, minlength=b)
    p = int(max(1, per_sample.max(initial=0)))
    slot = np.arange(piece_poly.shape[0]) - (np.cumsum(per_sample) - per_sample)[piece_sample]
    point_valid = np.arange(lp)[None, :] < piece_len[:, None]
    # gather points as one int64 word each (x, y float32 pair) from the points plus one zero
    # row (index n_total), so padding reads zeros; int32 indices keep the gather cheap
    n_total = points.shape[0]
    points_ext = np.concatenate([points, np.zeros((1, 2), np.float32)]).view(np.int64)
    gather = (piece_start[:, None] + np.arange(lp)[None, :]).astype(np.int32)
    gather[~point_valid] = n_total
    dest = piece_sample * p + slot  # row in the flattened (B * P) piece axis

    map_points: np.ndarray = np.zeros((b * p, lp, 2), np.float32)
    map_point_valid: np.ndarray = np.zeros((b * p, lp), np.bool_)
    map_type: np.ndarray = np.zeros(b * p, np.int64)
    map_attrs: np.ndarray = np.zeros((b * p, k), np.float32)
    map_mask: np.ndarray = np.zeros(b * p, np.bool_)
    if piece_poly.shape[0]:
        map_points[dest] = points_ext.reshape(-1)[gather].view(np.float32).reshape(-1, lp, 2)
        map_point_valid[dest] = point_valid
        map_type[dest] = types[piece_poly]
        map_attrs[dest] = attrs[piece_poly]
        map_mask[dest] = True
    return {
        "map_points": map_points.reshape(b, p, lp, 2),
        "map_point_valid": map_point_valid.reshape(b, p, lp),
        "map_type": map_type.reshape(b, p),
        "map_attrs": map_attrs.reshape(b, p, k),
        "map_mask": map_mask.reshape(b, p),
    }


def _index_array(index: Sequence[int] | np.ndarray | None, b: int) -> np.ndarray:
    """(B,) int64 dataset index of each sample (-1 when ``index`` is None).

    Raises:
        ConfigError: ``index`` does not have B entries.
    """
    if index is None:
        return np.full(b, -1, np.int64)
    idx = np.asarray(index, np.int64).reshape(-1)
    if idx.shape[0] != b:
        raise ConfigError(f"collate: {idx.shape[0]} indices for {b} samples")
    return idx


def read_split_file(path: str | Path) -> pl.Series:
    """The ``sample_id`` column of a split file (Parquet).

    Raises:
        CacheError: Missing / unreadable file or no ``sample_id`` column.
    """
    path = Path(path)
    if not path.is_file():
        raise CacheError(f"{path}: split file not found")
    try:
        df = read_parquet_safely(path, columns=["sample_id"])
    except CacheError as e:  # pyarrow, not polars: a damaged file never panics or aborts
        raise CacheError(f"{path}: cannot read column 'sample_id' of the split file: {e}") from e
    return df["sample_id"].cast(pl.String)


def _select(index: pl.DataFrame, ids: pl.Series, source: str) -> pl.DataFrame:
    """Rows of ``index`` for ``ids``, in the order of ``ids``; all ids must exist, once."""
    if ids.null_count():
        raise ConfigError(f"{source}: {ids.null_count()} null sample ids")
    dup = ids.filter(ids.is_duplicated()).unique()
    if dup.len():
        raise ConfigError(f"{source}: duplicate sample ids, e.g. {dup.head(3).to_list()}")
    wanted = pl.DataFrame({"sample_id": ids}).with_row_index("_order")
    sel = wanted.join(index, on="sample_id", how="inner").sort("_order").drop("_order")
    if sel.height != ids.len():
        missing = wanted.join(index, on="sample_id", how="anti")["sample_id"]
        raise ConfigError(
            f"{source}: {missing.len()} of {ids.len()} sample ids are not in the cache, "
            f"e.g. {missing.head(3).to_list()}"
        )
    return sel


class GnevaDataset(Dataset[Sample]):
    """Lazy, random-access view of (a selection of) the samples of a cache.

    Args:
        cache: The cache folder.
        split: A named split (``CACHE/splits/<split>.parquet``, used when it exists) or one of
            train / val / test (filters the index's ``split`` column).
        split_file: A Parquet file with a ``sample_id`` column selecting samples (its order).
        sample_ids: Explicit sample ids (their order). All given filters apply together.
        history_steps: Cut every sample's history to its last ``history_steps`` steps
            (see :func:`cut_history`); needed to batch samples of different lengths.
        future_steps: Cut every sample's ground truth to its first ``future_steps`` steps
            (see :func:`cut_future`), e.g. 30 to score Argoverse 2 like the other datasets.
        max_polyline_points: L of :attr:`collate_fn`.
        chunk_cache_chunks: Decompressed, CRC-verified MCAP chunks this dataset keeps per
            process (:class:`~gneva_data.cache.shards.ChunkCache`; 0: none). A chunk is
            served from it only while its shard file is unchanged since it was verified.

    Attributes:
        index: The selected index rows (polars), row i = dataset item i.

    Raises:
        CacheError: Missing / corrupt index or split file.
        ConfigError: Unknown split, unknown or duplicate ids, impossible ``history_steps``.
    """

    def __init__(
        self,
        cache: str | Path,
        split: str | None = None,
        *,
        split_file: str | Path | None = None,
        sample_ids: Sequence[str] | None = None,
        history_steps: int | None = None,
        max_polyline_points: int = DEFAULT_MAX_POLYLINE_POINTS,
        future_steps: int | None = None,
        chunk_cache_chunks: int = CHUNK_CACHE_CHUNKS,
    ) -> None:
        self.layout = CacheLayout(Path(cache))
        index = read_index(self.layout.root)
        if split is not None:
            named = self.layout.split_path(split)
            if named.is_file():
                index = _select(index, read_split_file(named), str(named))
            elif split in _SPLIT_VALUES:
                index = index.filter(pl.col("split") == split)
            else:
                avail = sorted(p.stem for p in self.layout.splits_dir.glob("*.parquet"))
                raise ConfigError(
                    f"unknown split {split!r}: not one of {sorted(_SPLIT_VALUES)} and no "
                    f"{named} (named splits in this cache: {avail or 'none'})"
                )
        if split_file is not None:
            index = _select(index, read_split_file(split_file), str(split_file))
        if sample_ids is not None:
            index = _select(index, pl.Series(list(sample_ids), dtype=pl.String), "sample_ids")
        if max_polyline_points < 2:
            raise ConfigError(f"max_polyline_points must be >= 2, found {max_polyline_points}")
        if history_steps is not None and index.height:
            shortest = int(index["history_steps"].min())  # type: ignore[arg-type]
            if not 1 <= history_steps <= shortest:
                raise ConfigError(
                    f"history_steps must be in [1, {shortest}] (the shortest history in the "
                    f"selection), found {history_steps}"
                )
        if future_steps is not None and index.height:
            has = index.filter(pl.col("has_future"))
            shortest_t = int(has["future_steps"].min()) if has.height else future_steps  # type: ignore[arg-type]
            if not 1 <= future_steps <= shortest_t:
                raise ConfigError(
                    f"future_steps must be in [1, {shortest_t}] (the shortest future in the "
                    f"selection), found {future_steps}"
                )
        self.index = index
        self.history_steps = history_steps
        self.future_steps = future_steps
        self.max_polyline_points = max_polyline_points
        shard_names, codes = np.unique(index["shard"].to_numpy().astype(str), return_inverse=True)
        self._shard_names: np.ndarray = shard_names
        self._shard_code = codes.astype(np.int32)
        self._position = index["position"].to_numpy().astype(np.int64)
        self._n = int(self._position.shape[0])
        self._sample_ids = index["sample_id"].to_numpy().astype(str)
        self._id_order = np.argsort(self._sample_ids, kind="stable")
        self._sorted_ids = self._sample_ids[self._id_order]
        self._readers: dict[int, ShardReader] = {}
        self._chunk_cache = ChunkCache(max_chunks=chunk_cache_chunks)
        self._pid = os.getpid()

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int) -> Sample:
        n = self._n
        i = int(i)
        if not -n <= i < n:
            raise IndexError(f"dataset index {i} out of range for {n} samples")
        if i < 0:
            i += n
        sid = self._sample_ids[i]  # np.str_ (a str); str() where it is stored or shown
        code = int(self._shard_code[i])
        try:
            if self._pid != os.getpid():
                self._forked()
            reader = self._readers.get(code)
            if reader is None:
                reader = self._reader(code)
            pos = int(self._position[i])
            if not 0 <= pos < len(reader):  # an index that does not match its shard
                raise CorruptShardError(
                    reader.path,
                    f"index position {pos} is outside the shard (length {len(reader)}); the "
                    "index does not match the shard (run gneva check, re-run gneva prep)",
                    str(sid),
                )
            sample = reader.read(pos, sid)
        except CorruptShardError as e:
            if e.sample_id is not None:
                raise
            problem = str(e).split(": ", 1)[-1]  # a shard that fails to open: name the sample
            raise CorruptShardError(e.shard, problem, str(sid)) from e
        if self.history_steps is not None:
            sample = cut_history(sample, self.history_steps)
        if self.future_steps is not None:
            sample = cut_future(sample, self.future_steps)
        return sample

    def chunk_ids(self) -> np.ndarray:
        """(N,) int64: item i's storage chunk, the same number for items of one chunk.

        Items of one MCAP chunk (Parquet row group) of one shard share a number; numbers grow
        with (shard, chunk), so sorting items by it and their ``position`` is storage order.
        Opens every shard's reader in this process (:class:`~gneva_data.samplers.ChunkOrderSampler`).
        """
        out = np.zeros(len(self), np.int64)
        base = 0
        for code in range(len(self._shard_names)):
            rows = np.flatnonzero(self._shard_code == code)
            if rows.size == 0:
                continue
            reader = self._reader(code)
            out[rows] = base + reader.chunk_numbers(self._position[rows])
            base += reader.num_chunks
        return out

    def sample_id(self, i: int) -> str:
        """The sample id of dataset index ``i`` (without reading the sample)."""
        return str(self._sample_ids[i])

    def index_of(self, sample_ids: Sequence[str] | np.ndarray) -> np.ndarray:
        """Dataset indices (int64) of ``sample_ids``.

        Raises:
            KeyError: An id is not in this dataset.
        """
        ids = np.asarray(sample_ids, dtype=str).reshape(-1)
        n = len(self)
        if n == 0:
            if ids.size:
                raise KeyError(f"sample ids not in this (empty) dataset: {ids[:3].tolist()}")
            return np.zeros(0, np.int64)
        pos = np.minimum(np.searchsorted(self._sorted_ids, ids), n - 1)
        found = self._sorted_ids[pos] == ids
        if not found.all():
            raise KeyError(f"sample ids not in this dataset: {ids[~found][:3].tolist()}")
        return self._id_order[pos].astype(np.int64)

    @property
    def collate_fn(self) -> Callable[[list[Sample]], Batch]:
        """Collate for a DataLoader: :func:`collate` with ``index`` filled from this dataset."""
        return self._collate

    def _collate(self, samples: list[Sample]) -> Batch:
        idx = self.index_of([s.sample_id for s in samples])
        return collate(samples, self.max_polyline_points, index=idx)

    def close(self) -> None:
        """Close the shard readers of this process."""
        if self._pid == os.getpid():
            for r in self._readers.values():
                r.close()
        self._readers = {}

    # ---------------------------------------------------------------- internals
    def _forked(self) -> None:
        """In a forked child: drop the parent's readers (never share its file handles)."""
        self._readers = {}
        self._chunk_cache = ChunkCache(self._chunk_cache.max_chunks)
        self._pid = os.getpid()

    def _reader(self, code: int) -> ShardReader:
        if self._pid != os.getpid():
            self._forked()
        reader = self._readers.get(code)
        if reader is None:
            path = self.layout.shard_path(str(self._shard_names[code]))
            reader = ShardReader(path, chunk_cache=self._chunk_cache)
            self._readers[code] = reader
        return reader

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_readers"] = {}
        state["_chunk_cache"] = ChunkCache(self._chunk_cache.max_chunks)
        return state
