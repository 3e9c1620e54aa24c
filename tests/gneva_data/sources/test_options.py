"""Adapter options of the registry → adapter keywords (``gneva_data.sources.adapter_keywords``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gneva_data.errors import ConfigError, OptionUsageError
from gneva_data.sources import INTERACTION_OPTIONS, adapter_keywords, adapter_options


@pytest.mark.parametrize(
    "values, keywords",
    [
        pytest.param({}, {}, id="nothing"),
        pytest.param({"recordings": "auto", "no_val_list": False}, {}, id="defaults"),
        pytest.param({"recordings": "include"}, {"include_recordings": True}, id="include"),
        pytest.param({"recordings": "exclude"}, {"include_recordings": False}, id="exclude"),
        pytest.param({"no_val_list": True}, {"use_val_list": False}, id="no-val-list"),
    ],
)
def test_interaction_values_give_the_adapter_keywords(
    values: dict[str, object], keywords: dict[str, object]
) -> None:
    assert adapter_keywords("interaction", values) == keywords  # type: ignore[arg-type]


def test_a_val_list_is_passed_as_an_absolute_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    got = adapter_keywords("interaction", {"val_list": Path("list.txt")})
    assert got == {"val_list": str(tmp_path.resolve() / "list.txt")}


def test_refusals_name_the_options() -> None:
    with pytest.raises(OptionUsageError, match=r"^--recordings applies to --dataset interaction"):
        adapter_keywords("av2", {"recordings": "include"})
    with pytest.raises(OptionUsageError, match="--val-list and --no-val-list exclude each other"):
        adapter_keywords("interaction", {"val_list": "a.txt", "no_val_list": True})
    with pytest.raises(ConfigError, match=r"unknown adapter option\(s\) colour"):
        adapter_keywords("interaction", {"colour": "red"})
    with pytest.raises(ConfigError, match="--recordings: expected one of auto, include, exclude"):
        adapter_keywords("interaction", {"recordings": "some"})


def test_every_option_is_listed_once_with_its_datasets() -> None:
    listed = adapter_options()
    assert [o.flag for o, _ in listed.values()] == [o.flag for o in INTERACTION_OPTIONS]
    assert {owners for _, owners in listed.values()} == {("interaction",)}
    for option, _ in listed.values():
        for other in option.excludes:  # an excluded flag is one of the same adapter
            assert other in {o.flag for o in INTERACTION_OPTIONS}
