"""The shared prim rules: child names, and checked mesh / point-cloud definitions."""

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from scenic_usd.errors import InputError
from scenic_usd.stage.prims import child_name, define_mesh, define_points

QUAD = dict(points=[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], face_counts=[4], face_indices=[0, 1, 2, 3])


@pytest.mark.parametrize("raw, fallback, want", [
    ("mixamorig:Hips", "part", "mixamorig_Hips"),
    ("a b-c.d/e", "part", "a_b_c_d_e"),  # every character outside [A-Za-z0-9_] becomes _
    ("café", "part", "caf"),  # non-ASCII too; the trailing _ is dropped
    ("__x__", "part", "x"),
    ("17DRP5sb8fy", "house", "_17DRP5sb8fy"),  # a leading digit is kept behind a _
    ("", "part", "part"),
    (":::", "motion", "motion"),
    ("", "3d", "_3d"),  # the fallback follows the same rule
    (42, "part", "_42"),
    ("Floor_01", "part", "Floor_01"),  # already valid: unchanged
])
def test_child_name_is_a_valid_prim_name(raw, fallback, want):
    name = child_name(raw, fallback)
    assert name == want
    assert Sdf.Path.IsValidIdentifier(name) and name.isascii()
    assert child_name(name, fallback) == name  # idempotent


def test_child_name_is_unique_among_siblings():
    used: set[str] = set()
    got = [child_name(n, used=used) for n in ("wall", "wall", "wall", "wall_1", "wall-1", "", "")]
    assert got == ["wall", "wall_1", "wall_2", "wall_1_1", "wall_1_2", "part", "part_1"]
    assert used == set(got)
    assert child_name("wall") == "wall"  # without ``used`` nothing is recorded or suffixed


def test_define_mesh_authors_a_checked_mesh():
    stage = Usd.Stage.CreateInMemory()
    mesh = define_mesh(stage, "/World/Floor", **QUAD, normals=[(0, 0, 1)] * 4, display_color=(0.5, 0.5, 0.5))
    assert mesh.GetPrim().GetTypeName() == "Mesh"
    assert list(mesh.GetFaceVertexCountsAttr().Get()) == [4]
    assert np.asarray(mesh.GetPointsAttr().Get()).dtype == np.float32
    assert [tuple(v) for v in mesh.GetExtentAttr().Get()] == [(0, 0, 0), (1, 1, 0)]
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    assert mesh.GetDoubleSidedAttr().Get() is False
    color = mesh.GetDisplayColorPrimvar()
    assert color.GetInterpolation() == UsdGeom.Tokens.constant and len(color.Get()) == 1
    per_vertex = define_mesh(stage, "/World/Tile", **QUAD, display_color=np.eye(4, 3))
    assert per_vertex.GetDisplayColorPrimvar().GetInterpolation() == UsdGeom.Tokens.vertex
    assert not per_vertex.GetNormalsAttr().HasAuthoredValue()
    animated = define_mesh(stage, "/World/Body", **QUAD, animated_extent=True)
    assert animated.GetExtentAttr() and not animated.GetExtentAttr().HasAuthoredValue()


BAD_MESHES = {
    "points (V, 2)": (dict(QUAD, points=[(0, 0), (1, 0), (1, 1)]), "shape"),
    "no points": (dict(QUAD, points=np.zeros((0, 3))), "at least one point"),
    "NaN point": (dict(QUAD, points=[(0, 0, 0), (1, 0, np.nan), (1, 1, 0), (0, 1, 0)]), "point 1 is not finite"),
    "index out of range": (dict(QUAD, face_indices=[0, 1, 2, 4]), "out of range"),
    "negative index": (dict(QUAD, face_indices=[0, 1, 2, -1]), "out of range"),
    "float indices": (dict(QUAD, face_indices=[0.0, 1.0, 2.0, 3.0]), "integers"),
    "counts and indices disagree": (dict(QUAD, face_counts=[3]), "add up to 3"),
    "a two-vertex face": (dict(QUAD, face_counts=[2, 2]), "at least 3"),
    "no faces": (dict(QUAD, face_counts=[], face_indices=[]), "at least one face"),
    "normals per face": (dict(QUAD, normals=[(0, 0, 1)]), "normals must be a \\(4, 3\\)"),
    "colours per face": (dict(QUAD, display_color=[(1, 0, 0)] * 2), "colours must be a \\(4, 3\\)"),
    "infinite colour": (dict(QUAD, display_color=(1, np.inf, 0)), "not finite"),
}


@pytest.mark.parametrize("case", sorted(BAD_MESHES))
def test_define_mesh_refuses_bad_input_and_leaves_the_stage_untouched(case):
    kwargs, message = BAD_MESHES[case]
    stage = Usd.Stage.CreateInMemory()
    before = stage.GetRootLayer().ExportToString()
    with pytest.raises(InputError, match=message) as err:
        define_mesh(stage, "/World/Floor", **kwargs)
    assert err.value.where == "/World/Floor"  # the error names the prim
    assert stage.GetRootLayer().ExportToString() == before  # nothing half written
    assert not stage.GetPrimAtPath("/World")


@pytest.mark.parametrize("path, message", [
    ("/World/1floor", "not a valid prim path"),
    ("/World/mixamorig:Hips", "not a valid prim path"),
    ("World/Floor", "not an absolute prim path"),
    ("/World/Floor.points", "not an absolute prim path"),
    ("", "not a valid prim path"),
])
def test_define_mesh_refuses_a_bad_location(path, message):
    stage = Usd.Stage.CreateInMemory()
    before = stage.GetRootLayer().ExportToString()
    with pytest.raises(InputError, match=message):
        define_mesh(stage, path, **QUAD)
    assert stage.GetRootLayer().ExportToString() == before


def test_define_mesh_does_not_retype_another_prim():
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(stage, "/World/Floor")
    before = stage.GetRootLayer().ExportToString()
    with pytest.raises(InputError, match="already a Xform"):
        define_mesh(stage, "/World/Floor", **QUAD)
    assert stage.GetRootLayer().ExportToString() == before
    define_mesh(stage, "/World/Floor/Mesh", **QUAD)  # beneath it is fine


def test_define_points_checks_then_authors():
    stage = Usd.Stage.CreateInMemory()
    pts = define_points(stage, "/World/Scan", np.eye(3), width=0.02)
    assert pts.GetWidthsInterpolation() == UsdGeom.Tokens.constant
    assert list(pts.GetWidthsAttr().Get()) == pytest.approx([0.02])
    assert not pts.GetDisplayColorPrimvar().HasAuthoredValue()  # no colour given, none authored
    before = stage.GetRootLayer().ExportToString()
    for kwargs, message in [(dict(points=np.eye(3), width=0.0), "width"),
                            (dict(points=np.eye(3), width=float("nan")), "width"),
                            (dict(points=[(0, 0, np.inf)], width=0.02), "not finite"),
                            (dict(points=np.eye(3), width=0.02, display_color=np.eye(2, 3)), "colours")]:
        with pytest.raises(InputError, match=message):
            define_points(stage, "/World/Other", **kwargs)
    assert stage.GetRootLayer().ExportToString() == before
