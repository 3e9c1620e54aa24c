"""The fast Argoverse CSV reader must agree exactly with the careful (string-checking) one."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gneva_data.errors import GnevaError
from gneva_data.sources import argoverse1 as av


def _assert_same(a: object, b: object) -> None:
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        else:
            assert x == y, f.name


def test_fast_equals_careful_on_real_files(argoverse1_root: Path) -> None:
    csvs = sorted((argoverse1_root / "forecasting_sample" / "data").glob("*.csv"))
    assert csvs
    for p in csvs:
        fast = av._read_fast(p, "train")
        assert fast is not None, f"{p.name}: a real file should take the fast path"
        _assert_same(fast, av._read_careful(p, "train"))


def _write(tmp_path: Path, rows: list[str], name: str = "s.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(["TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME", *rows]) + "\n")
    return p


def _rows(n_steps: int, *, agent_id: str = "a", other_id: str = "b") -> list[str]:
    out = []
    for t in range(n_steps):
        out.append(f"{t * 0.1:.1f},{agent_id},AGENT,{t:.1f},0.0,PIT")
        out.append(f"{t * 0.1:.1f},{other_id},OTHERS,0.0,{t:.1f},PIT")
    return out


@pytest.mark.parametrize(
    "other_id",
    [
        pytest.param(" b", id="leading-space-track-id"),
        pytest.param("b ", id="trailing-space-track-id"),
        pytest.param("b", id="plain"),
    ],
)
def test_whitespace_ids_match_careful_reader(tmp_path: Path, other_id: str) -> None:
    p = _write(tmp_path, _rows(20, other_id=other_id))
    got = av.read_forecasting_csv(p, split="test")
    _assert_same(got, av._read_careful(p, "test"))
    assert got.track_ids.tolist() == ["a", "b"]  # ids are stripped, AGENT first


@pytest.mark.parametrize(
    "bad_row",
    [
        pytest.param("0.0,c,TRUCK,1.0,1.0,PIT", id="unknown-object-type"),
        pytest.param("0.0,c,OTHERS,x,1.0,PIT", id="non-numeric"),
        pytest.param("0.0,c,OTHERS,1.0,1.0,MIA", id="two-cities"),
        pytest.param("0.0,a,AGENT,1.0,1.0,PIT", id="duplicate-row"),
    ],
)
def test_bad_files_raise_the_careful_error(tmp_path: Path, bad_row: str) -> None:
    p = _write(tmp_path, [*_rows(20), bad_row])
    with pytest.raises(GnevaError) as fast_err:
        av.read_forecasting_csv(p, split="test")
    with pytest.raises(GnevaError) as careful_err:
        av._read_careful(p, "test")
    assert str(fast_err.value) == str(careful_err.value)
    assert av._read_fast(p, "test") is None
