"""``gneva train --print-config``, the config files under docs/configs, ``gneva ls``, ``-V``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from gneva_cli.main import cli
from gneva_cli.model_commands import read_config_file

from gneva_model.config import GnevaConfig, TrainConfig
from gneva_model.config_doc import attribute_docs
from tests.helpers import random_samples, write_cache

ROOT = Path(__file__).resolve().parents[2]


def _printed(tmp_path: Path) -> tuple[dict, Path]:
    result = CliRunner().invoke(cli, ["train", "--print-config"])
    assert result.exit_code == 0, result.output
    path = tmp_path / "printed.json"
    path.write_text(result.output)
    return json.loads(result.output), path


def test_print_config_has_every_key_with_its_meaning(tmp_path: Path) -> None:
    printed, _ = _printed(tmp_path)
    for section, cls in (("model", GnevaConfig), ("train", TrainConfig)):
        fields = [f.name for f in dataclasses.fields(cls)]
        assert list(printed[section]) == fields
        assert printed[section] == cls().to_dict()
        assert list(printed["doc"][section]) == fields
        empty = [k for k, v in printed["doc"][section].items() if len(v) < 8]
        assert not empty, f"{section}: undocumented keys {empty}"
    assert printed["doc"]["train"]["warmup_steps"].startswith("Linear warm-up steps")


def test_printed_config_round_trips_through_config(tmp_path: Path) -> None:
    _, path = _printed(tmp_path)
    sections = read_config_file(path)  # the doc section is accepted and ignored
    assert GnevaConfig.from_dict(sections["model"]) == GnevaConfig()
    assert TrainConfig.from_dict(sections["train"]) == TrainConfig()
    # and gneva train runs with it: the run's config.json holds the file's values
    cache = write_cache(tmp_path / "cache", random_samples(4), shard="a.mcap")
    run = tmp_path / "run"
    args = ["train", "--cache", str(cache), "--out", str(run), "--config", str(path)]
    args += ["--epochs", "1", "--batch-size", "4", "--hidden-size", "8", "--quiet"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    stored = json.loads((run / "config.json").read_text())
    want = {**TrainConfig().to_dict(), "epochs": 1, "batch_size": 4}
    assert {k: stored["train"][k] for k in want} == want
    assert stored["model"]["hidden_size"] == 8
    assert stored["model"]["num_components"] == GnevaConfig().num_components


@pytest.mark.parametrize("name", ["paper.json", "budget_12min.json"])
def test_docs_config_files_are_valid(name: str) -> None:
    sections = read_config_file(ROOT / "docs" / "configs" / name)
    GnevaConfig.from_dict(sections["model"])
    TrainConfig.from_dict(sections["train"])


def test_paper_config_is_the_default_schedule() -> None:
    """The paper's config is today's defaults but for the two density options chosen on a
    tuning split (GnevaConfig's docstring), which it sets to the paper's values."""
    from dataclasses import replace

    from gneva_model.config import LEGACY_MODEL_KEYS

    sections = read_config_file(ROOT / "docs" / "configs" / "paper.json")
    paper = GnevaConfig.from_dict(sections["model"])
    assert paper == replace(GnevaConfig(), **LEGACY_MODEL_KEYS)
    assert paper != GnevaConfig()
    assert TrainConfig.from_dict(sections["train"]) == TrainConfig()


def test_attribute_docs_joins_lines_and_shared_names() -> None:
    class Example:
        """Something.

        Attributes:
            a: First
                and second line.
            b, c: Both.

        Raises:
            Nothing.
        """

    assert attribute_docs(Example) == {"a": "First and second line.", "b": "Both.", "c": "Both."}


def test_version() -> None:
    for flag in ("-V", "--version"):
        result = CliRunner().invoke(cli, [flag])
        assert result.exit_code == 0 and result.output.startswith("gneva, version ")


@pytest.fixture
def ls_cache(tmp_path: Path) -> Path:
    cache = write_cache(tmp_path / "cache", random_samples(8, seed=3), shard="a.mcap")
    return cache


def test_ls_lists_ids(ls_cache: Path) -> None:
    import polars as pl

    from gneva_data.listing import list_sample_ids

    index = pl.read_parquet(ls_cache / "index.parquet")
    result = CliRunner().invoke(cli, ["ls", str(ls_cache)])
    assert result.exit_code == 0, result.output
    assert result.output.splitlines() == index["sample_id"].to_list()
    loc = index["location"][0]
    split = index["split"][0]
    want = index.filter((pl.col("location") == loc) & (pl.col("split") == split))
    assert list_sample_ids(ls_cache, split=split, location=loc) == want["sample_id"].to_list()
    out = CliRunner().invoke(cli, ["ls", str(ls_cache), "--split", split, "--location", loc])
    assert out.output.splitlines() == want["sample_id"].to_list()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        pytest.param(["--location", "Nowhere"], "location 'Nowhere': no sample", id="location"),
        pytest.param(["--split", "nosuch"], "unknown split 'nosuch'", id="split"),
    ],
)
def test_ls_errors(ls_cache: Path, args: list[str], message: str) -> None:
    result = CliRunner().invoke(cli, ["ls", str(ls_cache), *args])
    assert result.exit_code == 1 and message in result.output, result.output
