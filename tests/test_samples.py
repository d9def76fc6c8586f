"""Every shipped sample follows the contract and validates without errors."""

import pytest

from conftest import SAMPLES
from scenic_usd.stage.contract import open_stage
from scenic_usd.stage.goals import read_goals
from scenic_usd.stage.validate import ERROR, validate_stage

STAGES = sorted(SAMPLES.glob("*.usda"))


def test_there_are_samples():
    assert {p.name for p in STAGES} >= {"stairs.usda", "flat.usda", "rough.usda", "room.usda"}


@pytest.mark.parametrize("path", STAGES, ids=lambda p: p.name)
def test_sample_validates(path):
    stage = open_stage(path)
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    assert read_goals(stage), "a sample without goals cannot be generated on"
    assert path.stat().st_size < 2 * 2**20


@pytest.mark.parametrize("path", STAGES, ids=lambda p: p.name)
def test_cli_validate_exit_code(cli, path):
    assert cli("validate", path).exit_code == 0


@pytest.mark.parametrize("path", sorted(SAMPLES.glob("*.usda")), ids=lambda p: p.name)
def test_sample_records_no_host_path(path):
    # issue 16: the stage names its source relative to itself (or by name) and by content hash
    stage = open_stage(path)  # held: a prim of a collected stage expires
    prim = stage.GetPrimAtPath("/World/Scene")
    source = prim.GetAttribute("scenic:scene:sourceFile").Get()
    assert source and not source.startswith("/") and ".." not in source and ":" not in source, source
    assert len(prim.GetAttribute("scenic:scene:contentHash").Get()) == 64


def test_a_source_outside_the_stage_folder_is_recorded_by_name(tmp_path):
    from scenic_usd.stage.scene_writer import portable_source

    src = tmp_path / "scans" / "room_0"
    src.mkdir(parents=True)
    assert portable_source(str(src), tmp_path / "stages" / "room.usda") == "room_0"
    assert portable_source(str(src), tmp_path / "room.usda") == "scans/room_0"
    assert portable_source("dataset:test[3] from pfnn", tmp_path / "x.usda") == "dataset:test[3] from pfnn"
