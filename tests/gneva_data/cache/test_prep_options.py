"""``PrepOptions.checked``: every prep option is checked once, in the library, before the lock."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from gneva_cli.main import cli

from gneva_data.cache import guard
from gneva_data.cache.prep import PrepOptions
from gneva_data.errors import ConfigError, OptionUsageError
from tests.helpers import link_argoverse


@pytest.mark.parametrize(
    "options, error, message",
    [
        pytest.param(
            PrepOptions(map_radius_m=-1.0),
            ConfigError,
            "--map-radius-m: must be a finite number >= 0 m, found -1.0",
            id="radius",
        ),
        pytest.param(
            PrepOptions(splits=("train", "dev")),
            ConfigError,
            "--splits: unknown split(s) 'dev'",
            id="splits",
        ),
        pytest.param(PrepOptions(workers=0), ConfigError, "--workers: must be >= 1", id="workers"),
        pytest.param(PrepOptions(limit=0), ConfigError, "--limit: must be >= 1", id="limit"),
        pytest.param(
            PrepOptions(shard=(3, 2)),
            OptionUsageError,
            "--shard: expected 0 <= I < N, found 3/2",
            id="shard",
        ),
        pytest.param(
            PrepOptions(adapter_values={"no_val_list": True}),
            OptionUsageError,
            "--no-val-list applies to --dataset interaction, not argoverse1",
            id="adapter-option",
        ),
    ],
)
def test_bad_options_are_refused_naming_the_option(
    tmp_path: Path, options: PrepOptions, error: type[Exception], message: str
) -> None:
    with pytest.raises(error) as info:
        options.checked("argoverse", tmp_path)
    assert message in str(info.value)


def test_raw_must_be_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="folder not found"):
        PrepOptions().checked("interaction", tmp_path / "nowhere")
    (tmp_path / "raw.txt").write_text("x")
    with pytest.raises(ConfigError, match="is a file, not the raw dataset folder"):
        PrepOptions().checked("interaction", tmp_path / "raw.txt")


def test_adapter_values_become_adapter_options(tmp_path: Path) -> None:
    given = PrepOptions(
        adapter_options={"map_format": "osm"},
        adapter_values={"recordings": "exclude", "val_list": None, "no_val_list": True},
    )
    checked = given.checked("interaction", tmp_path)
    assert checked.adapter_values is None
    assert checked.adapter_options == {
        "map_format": "osm",
        "include_recordings": False,
        "use_val_list": False,
    }
    assert checked.checked("interaction", tmp_path) == checked  # checking twice changes nothing


@pytest.mark.realdata
def test_cli_prep_takes_the_lock_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argoverse1_root: Path
) -> None:
    """One lock for the whole ``gneva prep`` (options checked, units run, merged)."""
    taken: list[Any] = []
    real = guard._lock_file

    @contextlib.contextmanager
    def counting(path: Path, exclusive: bool) -> Iterator[None]:
        taken.append((path.name, exclusive))
        with real(path, exclusive):
            yield

    monkeypatch.setattr(guard, "_lock_file", counting)
    raw = link_argoverse(tmp_path / "raw", argoverse1_root)
    args = ["prep", "--dataset", "argoverse", "--raw", raw, "--out", tmp_path / "c", "--limit",
            "2", "--map-radius-m", "0", "--workers", "1", "--no-progress"]  # fmt: skip
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert result.exit_code == 0 and "samples: 2 (merged)" in result.output, result.output
    assert taken == [(".lock-all", True)]
