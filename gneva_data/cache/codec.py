"""The on-disk encoding of one :class:`~gneva_data.sample.Sample` (``gneva-ndarray-v1``).

Byte layout of one encoded sample (all integers little-endian)::

    offset  size  content
    0       4     magic b"GNS1"
    4       4     u32 header_len: length of the JSON header in bytes
    8       hl    UTF-8 JSON header (object, see below)
    8+hl    pad   0x00 bytes up to the next multiple of 8 -> data_start
    ...           array data; every array at data_start + its "offset" (8-byte aligned),
                  C order, little-endian, exactly prod(shape) * itemsize bytes

JSON header keys: ``v`` (= :data:`SCHEMA_VERSION`), the scalar fields (``sample_id``,
``dataset``, ``split``, ``location``, ``scenario_id``, ``scenario_label`` as its str value,
``heading_rad``, ``map_radius_m``), ``agent_track_id`` (list of str) with
``agent_track_id_dtype`` (numpy dtype str of the original array, e.g. ``<U3``),
``data_bytes`` (bytes after data_start, so the payload is exactly data_start + data_bytes
long) and ``arrays``: a list of ``[name, dtype, shape, offset, nbytes]`` with dtype one of
``<f4 <f8 <i4 <i8 |u1 |b1``. The ``target_future_*`` arrays are absent on test samples
(their fields decode to None). :func:`schema_json` describes every field; it is stored as
the MCAP schema so that shards are self-describing.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np

from gneva_data.errors import CacheError
from gneva_data.sample import ENUM_FIELDS, Sample
from gneva_data.types import MAP_ATTR_NAMES, AgentType, MapElementType, ScenarioLabel

SCHEMA_NAME = "gneva.Sample"
#: 2: AgentType / MapElementType codes added for Argoverse 2 (append-only); 3: the header
#: no longer has ``extras`` (it was always ``{}``; decoding ignores it).
SCHEMA_VERSION = 3
#: Payload versions this gneva decodes (version 1 payloads only use a subset of the codes).
READABLE_SCHEMA_VERSIONS = (1, 2, 3)
MESSAGE_ENCODING = "gneva-ndarray-v1"
#: Encoding string of the MCAP schema record (its data is :func:`schema_json`).
SCHEMA_ENCODING = "gneva-schema-json"
MAGIC = b"GNS1"
_PREFIX = struct.Struct("<4sI")
_ALIGN = 8

#: name -> (dtype str, shape with symbols, optional, meaning). Order = order in the payload.
ARRAY_FIELDS: dict[str, tuple[str, tuple[str | int, ...], bool, str]] = {
    "agent_xy": ("<f4", ("A", "H", 2), False, "history positions, target frame, metres"),
    "agent_vel": ("<f4", ("A", "H", 2), False, "history velocities, target frame, m/s"),
    "agent_heading": ("<f4", ("A", "H"), False, "history yaw, target frame, radians"),
    "agent_valid": ("|b1", ("A", "H"), False, "observed at that step"),
    "agent_type": ("|u1", ("A",), False, "AgentType codes"),
    "agent_size": ("<f4", ("A", 2), False, "length, width in metres; NaN where unknown"),
    "target_future_xy": ("<f4", ("T", 2), True, "target ground-truth positions, target frame"),
    "target_future_vel": ("<f4", ("T", 2), True, "target ground-truth velocities, m/s"),
    "target_future_heading": ("<f4", ("T",), True, "target ground-truth yaw, radians"),
    "target_future_valid": ("|b1", ("T",), True, "ground truth available at that step"),
    "map_points": ("<f4", ("Npts", 2), False, "all polyline points (CSR), target frame"),
    "map_offsets": ("<i4", ("P+1",), False, "polyline p = map_points[off[p]:off[p+1]]"),
    "map_type": ("|u1", ("P",), False, "MapElementType codes"),
    "map_attrs": ("<f4", ("P", len(MAP_ATTR_NAMES)), False, "columns MAP_ATTR_NAMES"),
    "map_element_id": ("<i8", ("P",), False, "id of the lane / way of the polyline"),
    "origin_xy": ("<f8", (2,), False, "world position of the target at step H"),
    "timestamps_s": ("<f8", ("H+T",), False, "step times in seconds (H only on test)"),
}

_SCALARS = ("sample_id", "dataset", "split", "location", "scenario_id")
_FLOATS = ("heading_rad", "map_radius_m")
_DTYPES = {name: np.dtype(spec[0]) for name, spec in ARRAY_FIELDS.items()}
#: Field -> (str value -> member) of the enum-valued header scalars (:data:`ENUM_FIELDS`).
_ENUM_MEMBERS: dict[str, dict[str, Any]] = {
    name: {m.value: m for m in enum} for name, enum in ENUM_FIELDS.items()
}


class SampleDecodeError(CacheError):
    """An encoded sample payload is truncated or malformed (the shard reader adds the shard)."""


def schema_json() -> bytes:
    """JSON description of the payload (fields, dtypes, symbolic shapes, enum code tables)."""

    def table(enum: Any) -> dict[str, int]:
        return {m.value: m.code for m in enum}

    doc = {
        "schema": SCHEMA_NAME,
        "schema_version": SCHEMA_VERSION,
        "message_encoding": MESSAGE_ENCODING,
        "byte_layout": (
            "magic 'GNS1' (4 bytes), u32 LE header_len, UTF-8 JSON header, zero padding to a "
            "multiple of 8 (= data_start), then each array at data_start + offset, C order, "
            "little-endian; header 'arrays' = [[name, dtype, shape, offset, nbytes], ...]"
        ),
        "shape_symbols": {
            "A": "agents (row 0 = target)",
            "H": "history steps",
            "T": "future steps",
            "P": "map polylines",
            "Npts": "map points",
        },
        "frame": "target frame: origin at the target at step H, +x along its heading at H",
        "scalars": {
            "sample_id": "str {dataset}/{split}/{location}/{scenario_id}/{target_track_id}",
            "dataset": "str",
            "split": "str train|val|test",
            "location": "str",
            "scenario_id": "str",
            "scenario_label": "str, a ScenarioLabel value",
            "heading_rad": "float, world yaw of the target at step H",
            "map_radius_m": "float, map crop radius",
            "agent_track_id": "list of str (A,), raw track ids; dtype in agent_track_id_dtype",
        },
        "arrays": [
            {"name": n, "dtype": d, "shape": list(s), "optional": o, "meaning": m}
            for n, (d, s, o, m) in ARRAY_FIELDS.items()
        ],
        "map_attr_names": list(MAP_ATTR_NAMES),
        "enums": {
            "AgentType": table(AgentType),
            "MapElementType": table(MapElementType),
            "ScenarioLabel": table(ScenarioLabel),
        },
    }
    return json.dumps(doc, indent=1).encode()


#: ``["name","dtype",`` of each array entry of the header, as ``json.dumps`` writes it.
_ARRAY_ENTRY_HEAD = {name: f'["{name}","{dt.str}",' for name, dt in _DTYPES.items()}
_ZEROS = bytes(_ALIGN)


def encode_sample(s: Sample) -> bytes:
    """Encode ``s`` as ``gneva-ndarray-v1`` bytes (see the module docstring).

    The header is ``json.dumps(header, separators=(",", ":"), allow_nan=False)``; its
    ``arrays`` list and ``data_bytes`` (numbers and fixed ASCII names only) are formatted
    directly, which gives the same text at a fraction of the cost.
    """
    entries: list[str] = []
    blobs: list[bytes] = []
    offset = 0
    for name, dt in _DTYPES.items():
        value = getattr(s, name)
        if value is None:
            if not ARRAY_FIELDS[name][2]:
                raise SampleDecodeError(f"sample {s.sample_id}: field {name!r} is None")
            continue
        arr = np.ascontiguousarray(value, dtype=dt)
        raw = arr.tobytes()
        n = len(raw)
        shape = str(list(arr.shape)).replace(" ", "")  # as json.dumps writes it
        entries.append(f"{_ARRAY_ENTRY_HEAD[name]}{shape},{offset},{n}]")
        blobs.append(raw)
        pad = -n % _ALIGN
        if pad:
            blobs.append(_ZEROS[:pad])
        offset += n + pad
    label = s.scenario_label
    header = {
        "v": SCHEMA_VERSION,
        **{k: str(getattr(s, k)) for k in _SCALARS},
        "scenario_label": str(label.value if isinstance(label, ScenarioLabel) else label),
        "heading_rad": float(s.heading_rad),
        "map_radius_m": float(s.map_radius_m),
        "agent_track_id": [str(t) for t in s.agent_track_id.tolist()],
        "agent_track_id_dtype": s.agent_track_id.dtype.str,
    }
    text = json.dumps(header, separators=(",", ":"), allow_nan=False)
    hb = f'{text[:-1]},"arrays":[{",".join(entries)}],"data_bytes":{offset}}}'.encode()
    pad = -(len(hb) + _PREFIX.size) % _ALIGN
    return b"".join([_PREFIX.pack(MAGIC, len(hb)), hb, _ZEROS[:pad], *blobs])


#: Array fields a payload may leave out (they decode to None) and those it must hold.
_OPTIONAL_NONE: dict[str, None] = {n: None for n, spec in ARRAY_FIELDS.items() if spec[2]}
_REQUIRED = tuple(n for n, spec in ARRAY_FIELDS.items() if not spec[2])
#: The C scanner of ``json.loads`` without its per-call Python layers (``detect_encoding``,
#: ``JSONDecoder.decode``); a read-only object, built once.
_SCAN_JSON = json.JSONDecoder().scan_once  # type: ignore[attr-defined]


def decode_sample(b: bytes | bytearray | memoryview) -> Sample:
    """Decode bytes written by :func:`encode_sample`.

    Arrays are writable and own a private copy of the payload (one ``bytearray`` that every
    array is a view of). The header is parsed by ``json``'s C scanner directly and each array
    is one ``np.ndarray(shape, dtype, buffer, offset)``: about 2x faster than ``json.loads``
    + ``np.frombuffer(...).reshape`` (docs/cache_format.md, "Chunking and random access").

    Raises:
        SampleDecodeError: Bad magic, truncated payload, malformed header or array table.
    """
    buf = bytearray(b)
    n = len(buf)
    if n < _PREFIX.size:
        raise SampleDecodeError(f"payload truncated: {n} bytes, need at least {_PREFIX.size}")
    magic, hlen = _PREFIX.unpack_from(buf, 0)
    if magic != MAGIC:
        raise SampleDecodeError(f"bad payload magic (expected {MAGIC!r}, found {bytes(magic)!r})")
    hend = _PREFIX.size + hlen
    if hend > n:
        raise SampleDecodeError(f"payload truncated: header needs {hend} bytes, found {n}")
    try:
        text = buf[_PREFIX.size : hend].decode("utf-8")
        try:
            h, end = _SCAN_JSON(text, 0)
        except StopIteration as e:  # what the scanner raises where no JSON value starts
            raise ValueError(f"no JSON value at character {e.value}") from None
        if end != len(text) and text[end:].strip():
            raise ValueError(f"extra data after the JSON header at character {end}")
        if not isinstance(h, dict):
            raise TypeError(f"header is a JSON {type(h).__name__}, not an object")
        if h["v"] not in READABLE_SCHEMA_VERSIONS:
            raise SampleDecodeError(
                f"payload schema version {h['v']}, this gneva reads {SCHEMA_VERSION}"
            )
        data_start = hend + (-hend % _ALIGN)
        if data_start + h["data_bytes"] != n:
            raise SampleDecodeError(
                f"payload is {n} bytes, header says {data_start + h['data_bytes']} (truncated?)"
            )
        out: dict[str, Any] = dict(_OPTIONAL_NONE)
        for name, dts, shape, off, nbytes in h["arrays"]:
            dt = _DTYPES[name]
            if dts != dt.str:
                raise SampleDecodeError(f"array {name!r}: dtype {dts}, expected {dt.str}")
            start = data_start + off
            if off < 0 or start + nbytes > n or math.prod(shape) * dt.itemsize != nbytes:
                raise SampleDecodeError(
                    f"array {name!r}: shape {shape} / {nbytes} bytes at offset {off} "
                    f"do not fit the {n}-byte payload"
                )
            out[name] = np.ndarray(shape, dt, buf, start)
        for name in _REQUIRED:
            if name not in out:
                raise SampleDecodeError(f"array {name!r} missing from payload")
        return Sample(
            sample_id=h["sample_id"],
            location=h["location"],
            scenario_id=h["scenario_id"],
            **{name: members[h[name]] for name, members in _ENUM_MEMBERS.items()},
            agent_track_id=np.array(h["agent_track_id"], dtype=h["agent_track_id_dtype"]),
            heading_rad=h["heading_rad"],
            map_radius_m=h["map_radius_m"],
            **out,
        )
    except SampleDecodeError:
        raise
    except (ValueError, KeyError, TypeError, IndexError) as e:
        raise SampleDecodeError(f"malformed payload header: {type(e).__name__}: {e}") from e


def peek_sample_id(b: bytes | bytearray | memoryview) -> str:
    """The ``sample_id`` of an encoded payload without decoding its arrays."""
    if len(b) < _PREFIX.size:
        raise SampleDecodeError("payload truncated")
    magic, hlen = _PREFIX.unpack_from(b, 0)
    if magic != MAGIC or _PREFIX.size + hlen > len(b):
        raise SampleDecodeError("bad payload magic or truncated header")
    try:
        return str(json.loads(bytes(b[_PREFIX.size : _PREFIX.size + hlen]))["sample_id"])
    except (ValueError, KeyError, TypeError) as e:
        raise SampleDecodeError(f"malformed payload header: {e}") from e
