"""Round trips and corruption handling of the sample encodings (gneva-ndarray-v2, v1 read)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gneva_data.cache.codec import (
    ARRAY_FIELDS,
    HEADER_V2,
    MAGIC,
    MAGIC_V1,
    READABLE_SCHEMA_VERSIONS,
    SampleDecodeError,
    decode_sample,
    encode_sample,
    encode_sample_v1,
    peek_sample_id,
    schema_json,
)
from gneva_data.errors import CacheError
from gneva_data.testing import random_sample
from gneva_data.types import AgentType, DatasetName, MapElementType, ScenarioLabel, Split


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    agents=st.integers(1, 15),
    polylines=st.integers(0, 40),
    history=st.integers(2, 25),  # random_sample puts the target at -10 m when H = 1
    future=st.one_of(st.none(), st.integers(1, 40)),
)
def test_round_trip_property(
    seed: int, agents: int, polylines: int, history: int, future: int | None
) -> None:
    s = random_sample(
        np.random.default_rng(seed),
        num_agents=agents,
        num_polylines=polylines,
        history_steps=history,
        future_steps=future,
    )
    back = decode_sample(encode_sample(s))
    assert back.equals(s)
    assert back.has_future == (future is not None)
    back.validate()


@pytest.mark.parametrize(
    "kwargs",
    [
        pytest.param({"future_steps": None}, id="no-future"),
        pytest.param({"num_polylines": 0}, id="empty-map"),
        pytest.param({"num_agents": 1}, id="single-agent"),
        pytest.param({"num_agents": 1, "num_polylines": 0, "future_steps": None}, id="minimal"),
    ],
)
def test_round_trip_cases(kwargs: dict) -> None:
    s = random_sample(np.random.default_rng(3), **kwargs)
    back = decode_sample(encode_sample(s))
    assert back.equals(s)
    assert back.num_polylines == s.num_polylines
    if kwargs.get("future_steps", 30) is None:
        assert back.target_future_xy is None and back.target_future_valid is None


def test_round_trip_keeps_enums_track_dtype_and_nan_sizes() -> None:
    s = random_sample(np.random.default_rng(5), num_agents=4)
    s.location = "ünïcode"
    s.dataset, s.split = DatasetName.ARGOVERSE2, Split.VAL
    s.agent_track_id = np.array(["00000000-0000-0000-0000-000000000001", "AV", "x", "y"])
    s.agent_size[1] = np.nan
    back = decode_sample(encode_sample(s))
    assert back.location == s.location
    assert back.dataset is DatasetName.ARGOVERSE2 and back.split is Split.VAL
    assert back.agent_track_id.dtype == s.agent_track_id.dtype
    assert np.isnan(back.agent_size[1]).all()
    assert back.equals(s)
    # decoded arrays are writable and independent of the payload buffer
    back.agent_xy[0, 0, 0] = 123.0
    assert s.agent_xy[0, 0, 0] != 123.0


def test_v1_layout_matches_documentation() -> None:
    """Parse a v1 payload (what caches of format 1 / 2 hold) by hand, as documented."""
    s = random_sample(np.random.default_rng(7))
    b = encode_sample_v1(s)
    assert b[:4] == MAGIC_V1
    (hlen,) = struct.unpack("<I", b[4:8])
    header = json.loads(b[8 : 8 + hlen])
    data_start = (8 + hlen + 7) // 8 * 8
    assert len(b) == data_start + header["data_bytes"]
    assert header["sample_id"] == s.sample_id
    assert header["scenario_label"] == s.scenario_label.value
    for name, dtype, shape, offset, nbytes in header["arrays"]:
        assert offset % 8 == 0
        arr = np.frombuffer(
            b, dtype=np.dtype(dtype), count=int(np.prod(shape)), offset=data_start + offset
        ).reshape(shape)
        assert arr.nbytes == nbytes
        np.testing.assert_array_equal(arr, getattr(s, name))


def _with_header(payload: bytes, **changes: object) -> bytes:
    """``payload`` with its JSON header updated by ``changes`` (arrays unchanged)."""
    (hlen,) = struct.unpack("<I", payload[4:8])
    header = {**json.loads(payload[8 : 8 + hlen]), **changes}
    hb = json.dumps(header).encode()
    out = MAGIC_V1 + struct.pack("<I", len(hb)) + hb
    return out + b"\0" * (-len(out) % 8) + payload[(8 + hlen + 7) // 8 * 8 :]


def test_header_has_no_extras_and_older_versions_with_extras_decode() -> None:
    """Version 3 dropped the always-empty ``extras``; versions 1 and 2 payloads still decode."""
    s = random_sample(np.random.default_rng(6))
    payload = encode_sample_v1(s)
    (hlen,) = struct.unpack("<I", payload[4:8])
    header = json.loads(payload[8 : 8 + hlen])
    assert header["v"] == 3 and "extras" not in header  # v is SCHEMA_VERSION_V1
    assert READABLE_SCHEMA_VERSIONS == (1, 2, 3, 4)
    for v in (1, 2):
        back = decode_sample(_with_header(payload, v=v, extras={"note": "ignored"}))
        assert back.equals(s) and not hasattr(back, "extras")


@pytest.mark.parametrize(
    ("field", "value"),
    [("dataset", "nuscenes"), ("split", "dev"), ("scenario_label", "tunnel")],
)
def test_unknown_enum_value_in_header_raises(field: str, value: str) -> None:
    payload = _with_header(
        encode_sample_v1(random_sample(np.random.default_rng(6))), **{field: value}
    )
    with pytest.raises(SampleDecodeError, match=value):
        decode_sample(payload)


@pytest.mark.parametrize("cut", [1, 3, 8, 100], ids=lambda c: f"cut{c}")
def test_truncated_payload_raises(cut: int) -> None:
    b = encode_sample(random_sample(np.random.default_rng(1)))
    with pytest.raises(SampleDecodeError):
        decode_sample(b[:-cut])


@pytest.mark.parametrize(
    "payload",
    [
        pytest.param(b"", id="empty"),
        pytest.param(b"GNS", id="short"),
        pytest.param(b"XXXX" + b"\0" * 40, id="bad-magic"),
        pytest.param(MAGIC + struct.pack("<I", 10**6) + b"{}", id="header-too-long"),
        pytest.param(MAGIC_V1 + struct.pack("<I", 5) + b"nojso" + b"\0" * 3, id="bad-json"),
        pytest.param(MAGIC_V1 + struct.pack("<I", 2) + b"{}" + b"\0" * 6, id="empty-header"),
        pytest.param(MAGIC + struct.pack("<I", 2) + b"\0" * 8, id="v2-short-header"),
    ],
)
def test_garbage_raises_cache_error(payload: bytes) -> None:
    with pytest.raises(CacheError):
        decode_sample(payload)


def test_tampered_array_table_raises() -> None:
    s = random_sample(np.random.default_rng(2))
    b = encode_sample_v1(s)
    (hlen,) = struct.unpack("<I", b[4:8])
    header = json.loads(b[8 : 8 + hlen])
    header["arrays"][0][2] = [10**4, 10, 2]  # shape no longer matches its bytes
    forged = _with_header(b, arrays=header["arrays"])
    with pytest.raises(SampleDecodeError, match="agent_xy"):
        decode_sample(forged)


def test_peek_sample_id() -> None:
    s = random_sample(np.random.default_rng(4), sample_id="interaction/val/DR_A/12/3")
    assert peek_sample_id(encode_sample(s)) == "interaction/val/DR_A/12/3"
    assert peek_sample_id(encode_sample_v1(s)) == "interaction/val/DR_A/12/3"


def test_schema_json_describes_every_field_and_enum() -> None:
    doc = json.loads(schema_json())
    assert {a["name"] for a in doc["arrays"]} == set(ARRAY_FIELDS)
    s = random_sample(np.random.default_rng(0))
    for a in doc["arrays"]:
        assert np.dtype(a["dtype"]) == getattr(s, a["name"]).dtype.newbyteorder("<")
        assert len(a["shape"]) == getattr(s, a["name"]).ndim
    for enum in (AgentType, MapElementType, ScenarioLabel):
        assert doc["enums"][enum.__name__] == {m.value: m.code for m in enum}


def test_documented_minimal_reader_reads_a_payload() -> None:
    """The numpy-only reader in docs/cache_format.md decodes a real payload."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[3] / "docs" / "cache_format.md").read_text()
    code = doc.split("Minimal reader (Python, numpy only):\n\n```python\n", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(code, namespace)
    s = random_sample(np.random.default_rng(8), future_steps=None)
    h = namespace["read_payload"](encode_sample(s))
    assert h["sample_id"] == s.sample_id and "target_future_xy" not in h
    for name in ("agent_xy", "agent_valid", "map_points", "map_offsets", "timestamps_s"):
        np.testing.assert_array_equal(h[name], getattr(s, name))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    polylines=st.integers(0, 12),
    future=st.one_of(st.none(), st.integers(1, 40)),
    track=st.text(min_size=1, max_size=6),
)
def test_header_is_compact_json_dumps_of_itself(
    seed: int, polylines: int, future: int | None, track: str
) -> None:
    """The header text is what json.dumps(separators=(",", ":")) writes for its content."""
    s = random_sample(
        np.random.default_rng(seed),
        num_polylines=polylines,
        future_steps=future,
        sample_id=f'interaction/train/L/"{track}"/{track}',
    )
    s.location = f"ü\n{track}"  # non-ASCII and control characters in the header
    payload = encode_sample_v1(s)
    (hlen,) = struct.unpack_from("<I", payload, 4)
    text = payload[8 : 8 + hlen].decode()
    header = json.loads(text)
    assert text == json.dumps(header, separators=(",", ":"), allow_nan=False)
    assert [a[0] for a in header["arrays"]] == [
        n for n in ARRAY_FIELDS if getattr(s, n) is not None
    ]
    assert decode_sample(payload).equals(s)


@pytest.mark.parametrize(
    "header",
    [
        pytest.param(b"[1,2]", id="json-list"),
        pytest.param(b'{"v":3} x', id="extra-data"),
        pytest.param(b"\xff\xfe{}", id="not-utf8"),
        pytest.param(b"   ", id="blank"),
    ],
)
def test_malformed_header_text_raises(header: bytes) -> None:
    pad = -(len(header) + 8) % 8
    payload = MAGIC_V1 + struct.pack("<I", len(header)) + header + b"\0" * pad
    with pytest.raises(SampleDecodeError, match="malformed payload header"):
        decode_sample(payload)


def test_decoded_arrays_are_writable_private_copies() -> None:
    s = random_sample(np.random.default_rng(9))
    payload = bytearray(encode_sample(s))
    back = decode_sample(payload)
    assert all(
        getattr(back, n).flags.writeable for n in ARRAY_FIELDS if getattr(back, n) is not None
    )
    payload[-8:] = b"\xff" * 8  # the caller's buffer changes; the sample does not
    assert back.equals(s)


# ------------------------------------------------------------- gneva-ndarray-v2 (issue 21)
def test_v2_layout_matches_documentation() -> None:
    """Parse a v2 payload by hand: fixed header, strings, arrays in ARRAY_FIELDS order."""
    s = random_sample(np.random.default_rng(17), num_agents=3)
    s.agent_track_id = np.array(["7", "AV", "12345"])
    b = encode_sample(s)
    assert b[:4] == MAGIC
    (hlen,) = struct.unpack_from("<I", b, 4)
    fields = HEADER_V2.unpack_from(b, 8)
    v, ds, sp, lab, flags, chars, a, h, t, p, npts, heading, radius, data_bytes = fields[:14]
    assert (v, flags, chars) == (4, 1, 5)
    assert (a, h, t, p, npts) == (
        3,
        s.history_steps,
        s.future_steps,
        s.num_polylines,
        len(s.map_points),
    )
    assert (ds, sp, lab) == (s.dataset.code, s.split.code, s.scenario_label.code)
    assert (heading, radius) == (s.heading_rad, s.map_radius_m)
    l1, l2, l3 = fields[14:]
    q = 8 + HEADER_V2.size
    assert b[q : q + l1].decode() == s.sample_id and 8 + HEADER_V2.size + l1 + l2 + l3 == 8 + hlen
    off = (8 + hlen + 7) // 8 * 8
    assert len(b) == off + data_bytes
    for name in ARRAY_FIELDS:
        want = getattr(s, name)
        got = np.frombuffer(b, want.dtype, want.size, off).reshape(want.shape)
        np.testing.assert_array_equal(got, want)
        off += (want.nbytes + 7) // 8 * 8
    ids = np.frombuffer(b, "<U5", 3, off)
    assert ids.tolist() == ["7", "AV", "12345"]


def test_v1_payloads_still_decode_equal() -> None:
    """Caches of format version 1 / 2 (gneva-ndarray-v1 payloads) read as before."""
    for seed in range(5):
        s = random_sample(np.random.default_rng(seed), future_steps=None if seed % 2 else 30)
        v1, v2 = decode_sample(encode_sample_v1(s)), decode_sample(encode_sample(s))
        assert v1.equals(s) and v2.equals(s) and v1.equals(v2)
        assert v1.agent_track_id.dtype == v2.agent_track_id.dtype


def _patch_header(payload: bytes, **values: int) -> bytes:
    names = ["v", "dataset", "split", "label", "flags", "chars", "a", "h", "t", "p", "npts"]
    fields = list(HEADER_V2.unpack_from(payload, 8))
    for k, x in values.items():
        fields[names.index(k)] = x
    out = bytearray(payload)
    HEADER_V2.pack_into(out, 8, *fields)
    return bytes(out)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        pytest.param({"v": 9}, "schema version 9", id="version"),
        pytest.param({"dataset": 200}, "unknown enum code", id="dataset-code"),
        pytest.param({"label": 77}, "unknown enum code", id="label-code"),
        pytest.param({"flags": 6}, "flags", id="unknown-flag"),
        pytest.param({"npts": 10**6}, "array sizes", id="points-count"),
        pytest.param({"a": 2}, "array sizes", id="agent-count"),
        pytest.param({"t": 31}, "array sizes", id="future-steps"),
    ],
)
def test_v2_forged_header_raises(change: dict, match: str) -> None:
    b = encode_sample(random_sample(np.random.default_rng(11), num_agents=4))
    with pytest.raises(SampleDecodeError, match=match):
        decode_sample(_patch_header(b, **change))


def test_v2_bad_track_id_code_point_raises() -> None:
    s = random_sample(np.random.default_rng(12), num_agents=2)
    b = bytearray(encode_sample(s))
    b[-8:-4] = b"\xff\xff\xff\xff"  # the first id, an impossible code point
    with pytest.raises(SampleDecodeError, match="code points"):
        decode_sample(bytes(b))


@pytest.mark.parametrize(
    "breaks",
    [
        pytest.param(lambda s: setattr(s, "timestamps_s", s.timestamps_s[:-1]), id="timestamps"),
        pytest.param(lambda s: setattr(s, "target_future_vel", None), id="mixed-future"),
        pytest.param(lambda s: setattr(s, "agent_track_id", np.arange(3)), id="int-track-ids"),
        pytest.param(lambda s: setattr(s, "map_points", None), id="missing-array"),
    ],
)
def test_v2_encode_refuses_inconsistent_samples(breaks: object) -> None:
    from gneva_data.errors import SampleError

    s = random_sample(np.random.default_rng(13), num_agents=3)
    breaks(s)  # type: ignore[operator]
    with pytest.raises(SampleError, match=r"sample interaction/"):
        encode_sample(s)
