"""Every shipped sample follows the contract and validates without errors."""

import numpy as np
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


def test_vertex_normals_of_a_box_and_a_quad_fan():
    import trimesh

    from scenic_usd.stage.scene_writer import vertex_normals

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    n = vertex_normals(box.vertices, np.full(len(box.faces), 3), box.faces.reshape(-1))
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert (np.sum(n * box.vertices, axis=1) > 0).all()  # every corner's normal points outwards
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]], float)  # + an unused vertex
    n = vertex_normals(quad, np.array([4]), np.array([0, 1, 2, 3]))
    assert np.allclose(n, [0, 0, 1])


@pytest.mark.parametrize("path", sorted(SAMPLES.glob("*.usda")), ids=lambda p: p.name)
def test_every_sample_mesh_has_normals(path):
    from pxr import UsdGeom

    stage = open_stage(path)
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and "Scene" in str(p.GetPath())]
    assert meshes
    for m in meshes:
        normals = m.GetNormalsAttr().Get()
        assert normals is not None and len(normals) == len(m.GetPointsAttr().Get()), m.GetPath()
