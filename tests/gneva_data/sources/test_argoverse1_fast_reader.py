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


def _read_all(adapter: av.Argoverse1Adapter, root: Path) -> dict[str, object]:
    """key → Scenario or the error text, reading every discovered CSV in order."""
    out: dict[str, object] = {}
    for item in adapter.discover(("train",)):
        try:
            out[item.key] = list(adapter.read(item))
        except GnevaError as e:
            out[item.key] = str(e)
    return out


def test_batched_parse_reads_what_one_file_at_a_time_reads(
    tmp_path: Path, argoverse1_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = tmp_path / "raw" / "train" / "data"
    data.mkdir(parents=True)
    real = sorted((argoverse1_root / "forecasting_sample" / "data").glob("*.csv"))
    for src in real:
        (data / src.name).symlink_to(src)
    # odd and bad files among the good ones: CRLF, no final newline, another column order,
    # a non-numeric value (fails the joined parse), quotes, a header only
    text = real[0].read_text()
    (data / "a_crlf.csv").write_bytes(text.replace("\n", "\r\n").encode())
    (data / "b_no_newline.csv").write_text(text.rstrip("\n"))
    lines = text.splitlines()
    cols = lines[0].split(",")
    order = [cols.index(c) for c in reversed(cols)]
    (data / "c_columns.csv").write_text(
        "\n".join(",".join(line.split(",")[i] for i in order) for line in lines) + "\n"
    )
    (data / "d_quoted.csv").write_text(text.replace(",AGENT,", ',"AGENT",'))
    (data / "e_header_only.csv").write_text(lines[0] + "\n")
    (data / "f_bad_value.csv").write_text("\n".join([*lines[:5], "x" + lines[5], *lines[6:]]))
    (data / "0_blank_line.csv").write_text("\n".join([*lines[:5], "", *lines[5:]]) + "\n")
    root = tmp_path / "raw"
    (root / "map_files").symlink_to(argoverse1_root / "map_files")
    one_by_one = _read_all(av.Argoverse1Adapter(root), root)
    parsed: list[int] = []
    real_batch = av.fast_columns_batch

    def spy(paths: list[Path]) -> dict:
        prepared = real_batch(paths)
        parsed.append(len(prepared))
        return prepared

    monkeypatch.setattr(av, "PREFETCH_FILES", 16)  # several batches, one with the bad file
    monkeypatch.setattr(av, "fast_columns_batch", spy)
    batched = av.Argoverse1Adapter(root)
    batched.prefetch_inputs(batched.discover(("train",)))
    got = _read_all(batched, root)
    # 56 files: the first batch has the blank line (left out), the last f_bad_value.csv
    assert parsed == [15, 16, 16, 0]
    monkeypatch.setattr(av, "fast_columns_batch", real_batch)
    assert sorted(got) == sorted(one_by_one)
    for key, want in one_by_one.items():
        if isinstance(want, str):
            assert got[key] == want, key  # the same error, naming file and line
        else:
            assert isinstance(got[key], list) and len(got[key]) == len(want), key
            for a, b in zip(got[key], want):  # type: ignore[arg-type]
                _assert_same(a, b)
    assert isinstance(one_by_one["train/data/f_bad_value.csv"], str)
    # the joined parse takes every plain file (and leaves out what it cannot represent)
    good = [*(data / p.name for p in real), data / "b_no_newline.csv"]
    frames = av.read_csv_batch([*good, data / "a_crlf.csv", data / "d_quoted.csv"])
    assert sorted(frames) == sorted(good)
    assert av.read_csv_batch([data / "f_bad_value.csv", *good[:3]]) == {}
