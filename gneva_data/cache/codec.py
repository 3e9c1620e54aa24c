"""The on-disk encoding of one :class:`~gneva_data.sample.Sample`.

Written: ``gneva-ndarray-v2`` (schema version 4, magic ``GNS2``), a fixed binary header.
Read: that and ``gneva-ndarray-v1`` (schema versions 1-3, magic ``GNS1``, a JSON header), the
payloads of caches of format version 1 and 2; :func:`decode_sample` tells them apart by the
magic. Full description with a numpy-only reader: docs/cache_format.md ("Sample payload").

``gneva-ndarray-v2`` byte layout (all integers little-endian)::

    offset  size  content
    0       4     magic b"GNS2"
    4       4     u32 header_len
    8       58    fixed header (:data:`HEADER_V2`, fields below)
    66      ...   UTF-8 sample_id, location, scenario_id (lengths in the fixed header)
    8+hl    pad   0x00 bytes up to the next multiple of 8 -> data_start
    ...           the arrays of :data:`ARRAY_FIELDS` in that order (``target_future_*`` only
                  when the has-future flag is set), then ``agent_track_id``; each C order,
                  little-endian, prod(shape) * itemsize bytes, then 0x00 padding to a
                  multiple of 8; data_start + data_bytes is the payload's length

Fixed header: u16 schema version (4), u8 dataset / split / scenario_label codes
(:class:`~gneva_data.types.CodedEnum` codes), u8 flags (bit 0: has future; other bits 0),
u16 C = characters per track id (``agent_track_id`` is a ``<U{C}`` array, UCS-4), u32 A, H,
T, P, Npts (the shape symbols of :data:`ARRAY_FIELDS`; T = 0 without future), f64
heading_rad, f64 map_radius_m, u64 data_bytes, u16 byte lengths of the three strings. Every
array's shape, hence its offset, follows from A, H, T, P, Npts and C: there is no array table
to parse, so decoding is one ``struct.unpack_from`` and one ``np.ndarray`` view per array.

``gneva-ndarray-v1`` byte layout: magic b"GNS1", u32 header_len, a UTF-8 JSON header (keys
``v``, the scalar fields, ``agent_track_id`` as a list of str with ``agent_track_id_dtype``,
``data_bytes`` and ``arrays``, a list of ``[name, dtype, shape, offset, nbytes]``), zero
padding to a multiple of 8, the arrays at their offsets (:func:`encode_sample_v1` writes it,
for tests of old caches). :func:`schema_json` describes every field; it is stored as the MCAP
schema so that shards are self-describing.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np

from gneva_data.errors import CacheError, SampleError
from gneva_data.sample import ENUM_FIELDS, Sample
from gneva_data.types import MAP_ATTR_NAMES, AgentType, MapElementType, ScenarioLabel

SCHEMA_NAME = "gneva.Sample"
#: 2: AgentType / MapElementType codes added for Argoverse 2 (append-only); 3: the header
#: no longer has ``extras`` (it was always ``{}``; decoding ignores it); 4: the binary header
#: of ``gneva-ndarray-v2`` (same fields, same arrays, no JSON, no array table).
SCHEMA_VERSION = 4
#: Payload versions this gneva decodes (1-3: ``gneva-ndarray-v1``; 4: ``gneva-ndarray-v2``).
READABLE_SCHEMA_VERSIONS = (1, 2, 3, 4)
#: The message encoding written (MCAP channel, Parquet metadata) and the one of older caches.
MESSAGE_ENCODING = "gneva-ndarray-v2"
MESSAGE_ENCODING_V1 = "gneva-ndarray-v1"
#: Message encodings a shard may declare (its payloads are told apart by their magic).
READABLE_MESSAGE_ENCODINGS = (MESSAGE_ENCODING_V1, MESSAGE_ENCODING)
#: Encoding string of the MCAP schema record (its data is :func:`schema_json`).
SCHEMA_ENCODING = "gneva-schema-json"
MAGIC = b"GNS2"
MAGIC_V1 = b"GNS1"
#: The schema version ``encode_sample_v1`` writes, and those a v1 payload may carry.
SCHEMA_VERSION_V1 = 3
_V1_SCHEMA_VERSIONS = (1, 2, 3)
_PREFIX = struct.Struct("<4sI")
_ALIGN = 8
_ZEROS = bytes(_ALIGN)
#: The fixed part of the v2 header: version, dataset / split / label codes, flags, track id
#: characters C, A, H, T, P, Npts, heading_rad, map_radius_m, data_bytes, string lengths.
HEADER_V2 = struct.Struct("<HBBBBHIIIIIddQHHH")
#: Flag bits of the v2 header.
FLAG_HAS_FUTURE = 1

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
_DTYPES = {name: np.dtype(spec[0]) for name, spec in ARRAY_FIELDS.items()}
#: Field -> (str value -> member) of the enum-valued header scalars (:data:`ENUM_FIELDS`).
_ENUM_MEMBERS: dict[str, dict[str, Any]] = {
    name: {m.value: m for m in enum} for name, enum in ENUM_FIELDS.items()
}
#: Field -> members by code (v2 headers store codes).
_ENUM_BY_CODE: dict[str, tuple[Any, ...]] = {
    name: tuple(enum.__members__.values()) for name, enum in ENUM_FIELDS.items()
}
_DATASETS, _SPLITS, _LABELS = (_ENUM_BY_CODE[n] for n in ("dataset", "split", "scenario_label"))
_N_ATTRS = len(MAP_ATTR_NAMES)
_F4, _F8, _I4, _I8, _U1, _B1 = (np.dtype(t) for t in ("<f4", "<f8", "<i4", "<i8", "|u1", "|b1"))
_U4 = np.dtype("<u4")
_FUTURE_NAMES = tuple(n for n, spec in ARRAY_FIELDS.items() if spec[2])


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
            "magic 'GNS2' (4 bytes), u32 LE header_len, header: struct '<HBBBBHIIIIIddQHHH' = "
            "schema_version, dataset code, split code, scenario_label code, flags (bit 0: has "
            "future), C (characters per track id), A, H, T, P, Npts, heading_rad, "
            "map_radius_m, data_bytes, byte lengths of sample_id, location, scenario_id; then "
            "those UTF-8 strings; zero padding to a multiple of 8 (= data_start); then the "
            "arrays in the order of 'arrays' (target_future_* only with the has-future flag) "
            "and agent_track_id (<U{C}, shape (A,)), each C order, little-endian, followed "
            "by zero padding to a multiple of 8; data_start + data_bytes = payload length"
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
            "agent_track_id": "(A,) array <U{C}, raw track ids (UCS-4), after the arrays",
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


def _v2_shapes(a: int, h: int, t: int, p: int, npts: int) -> dict[str, tuple[int, ...]]:
    """Shape of every array of :data:`ARRAY_FIELDS` from the shape symbols."""
    return {
        "agent_xy": (a, h, 2),
        "agent_vel": (a, h, 2),
        "agent_heading": (a, h),
        "agent_valid": (a, h),
        "agent_type": (a,),
        "agent_size": (a, 2),
        "target_future_xy": (t, 2),
        "target_future_vel": (t, 2),
        "target_future_heading": (t,),
        "target_future_valid": (t,),
        "map_points": (npts, 2),
        "map_offsets": (p + 1,),
        "map_type": (p,),
        "map_attrs": (p, _N_ATTRS),
        "map_element_id": (p,),
        "origin_xy": (2,),
        "timestamps_s": (h + t,),
    }


def _utf8(value: object, name: str, sid: object) -> bytes:
    raw = str(value).encode("utf-8")
    if len(raw) > 0xFFFF:
        raise SampleError(f"sample {sid}: field {name!r} is {len(raw)} UTF-8 bytes, at most 65535")
    return raw


def encode_sample(s: Sample) -> bytes:
    """Encode ``s`` as ``gneva-ndarray-v2`` bytes (see the module docstring).

    Arrays are written in their :data:`ARRAY_FIELDS` dtypes (cast if needed); their shapes
    must agree with A, H, T, P, Npts of ``agent_xy``, ``target_future_xy``, ``map_offsets``
    and ``map_points`` (what :meth:`Sample.validate` checks), since the payload stores only
    those symbols.

    Raises:
        SampleError: A required array is None, the future arrays are neither all set nor
            all None, an array's shape does not follow from the symbols, the track ids are
            not a 1-D str array, or a string is longer than 65535 UTF-8 bytes.
    """
    sid = s.sample_id
    xy = np.asarray(s.agent_xy)
    if xy.ndim != 3:
        raise SampleError(f"sample {sid}: field 'agent_xy': expected (A, H, 2), found {xy.shape}")
    a, h = int(xy.shape[0]), int(xy.shape[1])
    future = [getattr(s, n) for n in _FUTURE_NAMES]
    has_future = future[0] is not None
    if any((f is not None) != has_future for f in future):
        raise SampleError(
            f"sample {sid}: field 'target_future_*': either all future fields are set or none"
        )
    t = int(np.shape(future[0])[0]) if has_future else 0
    for name in _REQUIRED:
        if getattr(s, name) is None:
            raise SampleError(f"sample {sid}: field {name!r} is None")
    p = int(np.shape(s.map_offsets)[0]) - 1
    npts = int(np.shape(s.map_points)[0])
    shapes = _v2_shapes(a, h, t, p, npts)
    blobs: list[bytes] = []
    offset = 0
    for name, dt in _DTYPES.items():
        value = getattr(s, name)
        if value is None:
            if not ARRAY_FIELDS[name][2]:
                raise SampleError(f"sample {sid}: field {name!r} is None")
            continue
        arr = np.ascontiguousarray(value, dtype=dt)
        if arr.shape != shapes[name]:
            raise SampleError(
                f"sample {sid}: field {name!r}: shape {arr.shape}, expected {shapes[name]} "
                f"(A={a}, H={h}, T={t}, P={p}, Npts={npts})"
            )
        blobs.append(arr.tobytes())
        offset += arr.nbytes
        pad = -arr.nbytes % _ALIGN
        if pad:
            blobs.append(_ZEROS[:pad])
            offset += pad
    ids = np.asarray(s.agent_track_id)
    if ids.dtype.kind != "U" or ids.shape != (a,):
        raise SampleError(
            f"sample {sid}: field 'agent_track_id': expected a ({a},) str array, found "
            f"{ids.dtype} {ids.shape}"
        )
    chars = max(1, ids.dtype.itemsize // 4)
    track = np.ascontiguousarray(ids, dtype=f"<U{chars}").tobytes()
    blobs.append(track)
    offset += len(track) + (-len(track) % _ALIGN)
    blobs.append(_ZEROS[: -len(track) % _ALIGN])
    strings = [_utf8(getattr(s, k), k, sid) for k in ("sample_id", "location", "scenario_id")]
    try:
        codes = [
            _ENUM_BY_CODE[k].index(ENUM_FIELDS[k](getattr(s, k)))
            for k in ("dataset", "split", "scenario_label")
        ]
    except ValueError as e:
        raise SampleError(f"sample {sid}: {e}") from None
    fixed = HEADER_V2.pack(
        SCHEMA_VERSION,
        *codes,
        FLAG_HAS_FUTURE if has_future else 0,
        chars,
        a,
        h,
        t,
        p,
        npts,
        float(s.heading_rad),
        float(s.map_radius_m),
        offset,
        *(len(b) for b in strings),
    )
    hlen = len(fixed) + sum(len(b) for b in strings)
    pad = -(hlen + _PREFIX.size) % _ALIGN
    return b"".join([_PREFIX.pack(MAGIC, hlen), fixed, *strings, _ZEROS[:pad], *blobs])


#: ``["name","dtype",`` of each array entry of the header, as ``json.dumps`` writes it.
_ARRAY_ENTRY_HEAD = {name: f'["{name}","{dt.str}",' for name, dt in _DTYPES.items()}


def encode_sample_v1(s: Sample) -> bytes:
    """Encode ``s`` as ``gneva-ndarray-v1`` bytes, schema version 3 (what gneva wrote before v2).

    Kept so that tests can build the payloads of format version 1 / 2 caches; gneva writes
    :func:`encode_sample`.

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
        "v": SCHEMA_VERSION_V1,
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
    return b"".join([_PREFIX.pack(MAGIC_V1, len(hb)), hb, _ZEROS[:pad], *blobs])


#: Array fields a payload may leave out (they decode to None) and those it must hold.
_OPTIONAL_NONE: dict[str, None] = {n: None for n, spec in ARRAY_FIELDS.items() if spec[2]}
_REQUIRED = tuple(n for n, spec in ARRAY_FIELDS.items() if not spec[2])
#: The C scanner of ``json.loads`` without its per-call Python layers (``detect_encoding``,
#: ``JSONDecoder.decode``); a read-only object, built once.
_SCAN_JSON = json.JSONDecoder().scan_once  # type: ignore[attr-defined]
_FIXED_END = _PREFIX.size + HEADER_V2.size


def decode_sample(b: bytes | bytearray | memoryview) -> Sample:
    """Decode bytes written by :func:`encode_sample` (v2) or :func:`encode_sample_v1` (v1).

    Arrays are writable and own a private copy of the payload (one ``bytearray`` that every
    array is a view of, ``np.ndarray(shape, dtype, buffer, offset)``). Every size is checked
    against the payload's length before an array is made.

    Raises:
        SampleDecodeError: Bad magic, truncated payload, malformed header, unknown schema
            version or enum code.
    """
    buf = bytearray(b)
    n = len(buf)
    if n < _PREFIX.size:
        raise SampleDecodeError(f"payload truncated: {n} bytes, need at least {_PREFIX.size}")
    magic, hlen = _PREFIX.unpack_from(buf, 0)
    hend = _PREFIX.size + hlen
    if hend > n:
        raise SampleDecodeError(f"payload truncated: header needs {hend} bytes, found {n}")
    if magic == MAGIC:
        return _decode_v2(buf, n, hend)
    if magic == MAGIC_V1:
        return _decode_v1(buf)
    raise SampleDecodeError(
        f"bad payload magic (expected {MAGIC!r} or {MAGIC_V1!r}, found {bytes(magic)!r})"
    )


def _decode_v2(buf: bytearray, n: int, hend: int) -> Sample:
    """A ``gneva-ndarray-v2`` payload (``buf``: the private copy; the header fits in it)."""
    if hend < _FIXED_END:
        raise SampleDecodeError(
            f"malformed payload header: {hend - _PREFIX.size} bytes, the fixed part is "
            f"{HEADER_V2.size}"
        )
    (v, ds, sp, lab, flags, chars, a, h, t, p, npts, heading, radius, data_bytes, l1, l2, l3) = (
        HEADER_V2.unpack_from(buf, _PREFIX.size)
    )
    if v != SCHEMA_VERSION:
        raise SampleDecodeError(
            f"payload schema version {v} in a {MESSAGE_ENCODING} payload, this gneva reads "
            f"{SCHEMA_VERSION}"
        )
    if _FIXED_END + l1 + l2 + l3 != hend:
        raise SampleDecodeError(
            f"malformed payload header: strings of {l1 + l2 + l3} bytes do not fill the "
            f"{hend - _FIXED_END} bytes after the fixed header"
        )
    data_start = hend + (-hend % _ALIGN)
    if data_start + data_bytes != n:
        raise SampleDecodeError(
            f"payload is {n} bytes, header says {data_start + data_bytes} (truncated?)"
        )
    if flags & ~FLAG_HAS_FUTURE or (t and not flags) or not a or not chars:
        raise SampleDecodeError(f"malformed payload header: flags {flags}, T={t}, A={a}, C={chars}")
    try:
        dataset, split, label = _DATASETS[ds], _SPLITS[sp], _LABELS[lab]
    except IndexError:
        raise SampleDecodeError(
            f"malformed payload header: unknown enum code (dataset {ds}, split {sp}, "
            f"scenario_label {lab})"
        ) from None
    try:
        q = _FIXED_END + l1
        sample_id = buf[_FIXED_END:q].decode("utf-8")
        location = buf[q : q + l2].decode("utf-8")
        scenario_id = buf[q + l2 : hend].decode("utf-8")
    except UnicodeDecodeError as e:
        raise SampleDecodeError(f"malformed payload header: {e}") from None
    ah4, p4 = a * h * 4, p * 4
    track_dt = np.dtype(f"<U{chars}")
    # (name, dtype, shape, nbytes) in payload order; the sizes are checked before any view
    specs: list[tuple[str, np.dtype, tuple[int, ...], int]] = [
        ("agent_xy", _F4, (a, h, 2), 2 * ah4),
        ("agent_vel", _F4, (a, h, 2), 2 * ah4),
        ("agent_heading", _F4, (a, h), ah4),
        ("agent_valid", _B1, (a, h), a * h),
        ("agent_type", _U1, (a,), a),
        ("agent_size", _F4, (a, 2), 8 * a),
    ]
    if flags:
        specs += [
            ("target_future_xy", _F4, (t, 2), 8 * t),
            ("target_future_vel", _F4, (t, 2), 8 * t),
            ("target_future_heading", _F4, (t,), 4 * t),
            ("target_future_valid", _B1, (t,), t),
        ]
    specs += [
        ("map_points", _F4, (npts, 2), 8 * npts),
        ("map_offsets", _I4, (p + 1,), p4 + 4),
        ("map_type", _U1, (p,), p),
        ("map_attrs", _F4, (p, _N_ATTRS), p4 * _N_ATTRS),
        ("map_element_id", _I8, (p,), 2 * p4),
        ("origin_xy", _F8, (2,), 16),
        ("timestamps_s", _F8, (h + t,), 8 * (h + t)),
        ("agent_track_id", track_dt, (a,), 4 * chars * a),
    ]
    total = 0
    for spec in specs:
        total += spec[3] + (-spec[3] % _ALIGN)
    if total != data_bytes:
        raise SampleDecodeError(
            f"array sizes (A={a}, H={h}, T={t}, P={p}, Npts={npts}, C={chars}) need {total} "
            f"bytes, the payload has {data_bytes}"
        )
    out: dict[str, Any] = {} if flags else dict(_OPTIONAL_NONE)
    off = data_start
    for name, dt, shape, nbytes in specs:
        out[name] = np.ndarray(shape, dt, buf, off)
        off += nbytes + (-nbytes % _ALIGN)
    # UCS-4 code points beyond U+10FFFF would fail later, on reading an element: say it now
    if int(out["agent_track_id"].view(_U4).max(initial=0)) > 0x10FFFF:
        raise SampleDecodeError("array 'agent_track_id': code points beyond U+10FFFF")
    return Sample(
        sample_id=sample_id,
        dataset=dataset,
        split=split,
        location=location,
        scenario_id=scenario_id,
        scenario_label=label,
        heading_rad=heading,
        map_radius_m=radius,
        **out,
    )


def _decode_v1(buf: bytearray) -> Sample:
    """A ``gneva-ndarray-v1`` payload (``buf``: the private copy; magic checked, header fits).

    The JSON header is parsed by ``json``'s C scanner directly and each array is one
    ``np.ndarray(shape, dtype, buffer, offset)``.
    """
    n = len(buf)
    hend = _PREFIX.size + _PREFIX.unpack_from(buf, 0)[1]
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
        if h["v"] not in _V1_SCHEMA_VERSIONS:
            raise SampleDecodeError(
                f"payload schema version {h['v']} in a {MESSAGE_ENCODING_V1} payload, this "
                f"gneva reads versions {_V1_SCHEMA_VERSIONS} of it"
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
    """The ``sample_id`` of an encoded payload (v1 or v2) without decoding its arrays."""
    if len(b) < _PREFIX.size:
        raise SampleDecodeError("payload truncated")
    magic, hlen = _PREFIX.unpack_from(b, 0)
    hend = _PREFIX.size + hlen
    if magic not in (MAGIC, MAGIC_V1) or hend > len(b):
        raise SampleDecodeError("bad payload magic or truncated header")
    try:
        if magic == MAGIC:
            if hend < _FIXED_END:
                raise ValueError("header shorter than its fixed part")
            l1 = HEADER_V2.unpack_from(b, _PREFIX.size)[-3]
            if _FIXED_END + l1 > hend:
                raise ValueError("sample_id runs past the header")
            return bytes(b[_FIXED_END : _FIXED_END + l1]).decode("utf-8")
        return str(json.loads(bytes(b[_PREFIX.size : hend]))["sample_id"])
    except (ValueError, KeyError, TypeError) as e:
        raise SampleDecodeError(f"malformed payload header: {e}") from e
