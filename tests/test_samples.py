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


# ----------------------------------------------------------------------------- the sit / lie room

SIT_ROOM = SAMPLES / "sit_room.usda"
SIT_ROOM_FRONTS = {"chair": (1.0, 0.0), "sofa": (0.0, -1.0), "bed": (0.0, 1.0)}  # open side, outwards


def _labelled_objects(stage) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """{GeomSubset path: (class label, lo, hi)} of the converted room's objects, the box
    measured from the faces the subset holds."""
    from pxr import UsdGeom

    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Subset):
            continue
        labels = prim.GetAttribute("semantics:labels:class").Get()
        if not labels:
            continue
        mesh = UsdGeom.Mesh(prim.GetParent())
        points = np.asarray(mesh.GetPointsAttr().Get())
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        faces = np.asarray(UsdGeom.Subset(prim).GetIndicesAttr().Get())
        used = np.concatenate([indices[starts[f]:starts[f] + counts[f]] for f in faces])
        out[str(prim.GetPath())] = (str(labels[0]), points[used].min(axis=0), points[used].max(axis=0))
    return out


def test_sit_room_has_chair_sofa_and_bed_and_its_goals_sit_and_lie_on_them():
    stage = open_stage(SIT_ROOM)
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    objects = _labelled_objects(stage)
    by_class = {}
    for path, (label, _, _) in objects.items():
        by_class.setdefault(label, []).append(path)
    assert {k: len(v) for k, v in by_class.items()} == {"floor": 1, "wall": 4, "chair": 1, "sofa": 1, "bed": 1,
                                                        "table": 1}
    goals = read_goals(stage)
    assert [g.action for g in goals] == ["", "sit", "", "lie"]
    assert [g.target for g in goals if not g.action] == ["", ""]
    for goal, label, top in ((goals[1], "chair", 0.45), (goals[3], "sofa", 0.42)):
        assert stage.GetPrimAtPath(goal.target), goal.target
        assert objects[goal.target][0] == label
        _, lo, hi = objects[goal.target]
        assert lo[0] < goal.position[0] < hi[0] and lo[1] < goal.position[1] < hi[1]  # over the seat
        assert goal.position[2] == pytest.approx(top, abs=1e-6)  # at seat height
        assert goal.heading_deg == {"chair": 0.0, "sofa": -90.0}[label]  # facing out of the open side
    for goal in (goals[0], goals[2]):
        assert goal.position[2] == pytest.approx(0.0, abs=1e-3)  # on the floor


def test_sit_room_open_sides_have_a_metre_of_free_floor_and_the_backs_stand_higher():
    from scenic_usd.stage.surface import surface_for_stage

    stage = open_stage(SIT_ROOM)
    field = surface_for_stage(stage)
    objects = {label: (lo, hi) for label, lo, hi in _labelled_objects(stage).values()
               if label in SIT_ROOM_FRONTS}
    for label, (fx, fy) in SIT_ROOM_FRONTS.items():
        lo, hi = objects[label]
        centre, half = (lo + hi)[:2] / 2, (hi - lo)[:2] / 2
        front = np.array([fx, fy])
        side = np.array([-fy, fx])
        reach = abs(front @ half)  # centre to the open edge
        width = abs(side @ half)
        ds, ws = np.meshgrid(np.arange(reach + 0.1, reach + 1.0 + 1e-9, 0.05), np.linspace(-width, width, 9))
        xy = centre + ds.reshape(-1, 1) * front + ws.reshape(-1, 1) * side
        floor = field.height_below(np.column_stack([xy, np.full(len(xy), 2.0)]))
        assert np.abs(floor).max() < 0.02, f"the floor in front of the {label} is not free"
        seat = field.height_below(np.array([[*centre, 2.0]]))[0]
        back = field.height_below(np.array([[*(centre - (reach - 0.02) * front), 2.0]]))[0]
        if label != "bed":  # the bed's back is the wall; its headboard stands at its east end
            assert back > seat + 0.3, f"the {label}'s back rest is not behind its seat"
    lo, hi = objects["bed"]
    head = field.height_below(np.array([[hi[0] - 0.03, (lo[1] + hi[1]) / 2, 2.0]]))[0]
    assert head == pytest.approx(1.0, abs=0.02)


def test_sit_room_rebuilds_with_the_same_goals(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(SAMPLES))
    import make_samples

    out = tmp_path / "sit_room.usda"
    make_samples.make_sit_room(out)
    assert read_goals(open_stage(out)) == read_goals(open_stage(SIT_ROOM))
    assert [str(f) for f in validate_stage(open_stage(out)) if f.severity == ERROR] == []
