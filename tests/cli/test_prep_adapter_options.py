"""``gneva prep`` builds, shows and passes the adapters' own options from the adapter registry."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from gneva_cli import data_commands
from gneva_cli.main import cli

from gneva_data import sources
from gneva_data.errors import InputError
from gneva_data.sources import AdapterOption
from gneva_data.sources.options import OptionKind
from gneva_data.types import DatasetName


class EchoAdapter:
    """An adapter that refuses to discover anything, naming the options it was built with."""

    name = "argoverse2"
    history_steps = 10
    future_steps = 30

    def __init__(self, raw_root: Path, **options: Any) -> None:
        self.options = options

    def discover(self, splits: tuple[str, ...]) -> list[Any]:
        raise InputError(None, f"echo adapter built with {sorted(self.options.items())}")


ECHO_OPTIONS = (
    AdapterOption(
        "--echo-level",
        "level",
        OptionKind.CHOICE,
        "How loud the echo is.",
        choices=(("quiet", None), ("loud", 11)),
        default="quiet",
    ),
    AdapterOption("--echo-twice", "twice", OptionKind.FLAG, "Echo twice.", flag_value=True),
)


@pytest.fixture
def echo_prep(monkeypatch: pytest.MonkeyPatch) -> Any:
    """A ``gneva prep`` built from a registry whose argoverse2 entry is the echo adapter."""
    spec = replace(
        sources.adapter_spec("argoverse2"),
        target=f"{__name__}:EchoAdapter",
        options=ECHO_OPTIONS,
    )
    assert spec.name is DatasetName.ARGOVERSE2
    monkeypatch.setitem(sources._BY_NAME, "argoverse2", spec)
    return data_commands.prep_command()


def _invoke(command: Any, *args: object) -> tuple[int, str]:
    result = CliRunner().invoke(command, [str(a) for a in args])
    return result.exit_code, result.output


def test_an_option_of_the_registry_is_in_help_with_its_datasets(echo_prep: Any) -> None:
    code, text = _invoke(echo_prep, "--help")
    assert code == 0, text
    adapter_section = text.split("Dataset adapter options:")[1]
    assert "--echo-level [quiet|loud]" in adapter_section
    assert "--dataset argoverse2: How loud the echo is." in adapter_section
    assert "--echo-twice" in adapter_section and "--recordings" in adapter_section
    assert "--echo-level" not in text.split("Dataset adapter options:")[0]


def test_an_option_of_the_registry_reaches_the_adapter(echo_prep: Any, tmp_path: Path) -> None:
    base = ("--dataset", "av2", "--raw", tmp_path, "--workers", "1", "--no-progress")
    code, text = _invoke(echo_prep, *base, "--out", tmp_path / "a", "--echo-level", "loud")
    assert code == 1 and "echo adapter built with [('level', 11)]" in text, text
    code, text = _invoke(echo_prep, *base, "--out", tmp_path / "b", "--echo-twice")
    assert code == 1 and "echo adapter built with [('twice', True)]" in text, text
    code, text = _invoke(echo_prep, *base, "--out", tmp_path / "c")  # the default sets nothing
    assert code == 1 and "echo adapter built with []" in text, text


def test_an_echo_option_with_interaction_is_refused(echo_prep: Any, tmp_path: Path) -> None:
    code, text = _invoke(echo_prep, "--dataset", "interaction", "--raw", tmp_path, "--out",
                         tmp_path / "o", "--echo-twice")  # fmt: skip
    assert code == 2 and "--echo-twice applies to --dataset argoverse2, not interaction" in text


@pytest.mark.parametrize(
    "args, message",
    [
        pytest.param(
            ("--recordings", "include"),
            "--recordings applies to --dataset interaction, not argoverse1",
            id="recordings",
        ),
        pytest.param(
            ("--no-val-list",),
            "--no-val-list applies to --dataset interaction, not argoverse1",
            id="no-val-list",
        ),
        pytest.param(
            ("--val-list", "list.txt", "--no-val-list"),
            "--val-list / --no-val-list apply to --dataset interaction, not argoverse1",
            id="both",
        ),
    ],
)
def test_an_interaction_flag_with_another_dataset_is_a_usage_error(
    tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    code, text = _invoke(cli, "prep", "--dataset", "argoverse", "--raw", tmp_path, "--out",
                         tmp_path / "o", *args)  # fmt: skip
    assert code == 2 and message in text, text
    assert not (tmp_path / "o").exists()  # refused before anything is written


def test_val_list_and_no_val_list_exclude_each_other(tmp_path: Path) -> None:
    code, text = _invoke(cli, "prep", "--dataset", "interaction", "--raw", tmp_path, "--out",
                         tmp_path / "o", "--val-list", "list.txt", "--no-val-list")  # fmt: skip
    assert code == 2 and "--val-list and --no-val-list exclude each other" in text, text
