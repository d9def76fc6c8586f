"""The geometry of a target object: its seat (scene.objects.find_seat), its signed distance
field (scene.objects.ObjectSDF) and its triangles on a stage (stage.objects.target_triangles)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from scenic_usd.errors import InputError
from scenic_usd.scene.objects import ObjectSDF, Seat, find_seat, min_area_rectangle, winding_number

GOAL = "/World/Goals/Goal_000"


def boxes(*parts, yaw_deg=0.0, at=(0.0, 0.0, 0.0), max_edge=None) -> np.ndarray:
    """(T, 3, 3) triangles of boxes given as (lo, hi) corners, turned by ``yaw_deg`` about the
    origin and moved to ``at``; ``max_edge`` subdivides them (another tessellation)."""
    meshes = []
    for lo, hi in parts:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        m = trimesh.creation.box(extents=hi - lo)
        m.apply_translation((lo + hi) / 2)
        meshes.append(m)
    m = trimesh.util.concatenate(meshes)
    v, f = m.vertices, m.faces
    if max_edge:
        v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge=max_edge)
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    v = v @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.asarray(at)
    return v[f]


def angle_deg(a: float, b: float) -> float:
    """Absolute difference of two angles (radians) in degrees, wrapped."""
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


def box_sdf(p, lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    q = np.abs(p - (lo + hi) / 2) - (hi - lo) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


CHAIR = [((-0.225, -0.225, 0), (0.225, 0.225, 0.45)),  # seat
         ((-0.225, -0.225, 0.45), (0.225, -0.175, 0.9))]  # backrest slab on the seat's -y side
SOFA = [((-1.0, -0.4, 0), (1.0, 0.4, 0.42)),  # seat
        ((-1.0, -0.6, 0), (1.0, -0.25, 0.85)),  # backrest, overlapping the seat's back 15 cm
        ((-1.2, -0.6, 0), (-1.0, 0.4, 0.62)), ((1.0, -0.6, 0), (1.2, 0.4, 0.62))]  # arms
BED = [((-1.0, -0.7, 0), (1.0, 0.7, 0.5)), ((-1.06, -0.7, 0), (-1.0, 0.7, 1.1))]  # headboard at -x
STOOL = [((-0.2, -0.2, 0), (0.2, 0.2, 0.45))]
LEG = 0.05
TABLE = [((-0.5, -0.3, 0.71), (0.5, 0.3, 0.75))] + [
    ((x - LEG / 2, y - LEG / 2, 0), (x + LEG / 2, y + LEG / 2, 0.71)) for x in (-0.45, 0.45) for y in (-0.25, 0.25)]


# ------------------------------------------------------------------------------ find_seat


def test_chair_faces_away_from_its_backrest():
    yaw, at = 30.0, (2.0, 1.0, 0.0)
    seat = find_seat(boxes(*CHAIR, yaw_deg=yaw, at=at), "sit", GOAL)
    assert isinstance(seat, Seat) and seat.action == "sit"
    assert abs(seat.top - 0.45) < 0.01
    assert angle_deg(seat.yaw, math.radians(yaw + 90)) < 5  # backrest at -y: faces +y, turned
    assert angle_deg(seat.approach_heading, seat.yaw + math.pi) < 1e-6
    assert seat.origin[2] == 0.0
    # The approach point: on the front axis, 0.35 m beyond the seat's front edge (the box's).
    front = np.array([math.cos(seat.yaw), math.sin(seat.yaw)])
    rel = np.asarray(seat.approach) - np.asarray(at[:2])
    assert abs(rel @ front - (0.225 + 0.35)) < 0.01
    local = seat.to_local([[*seat.approach, 0.0]])[0]
    assert abs(local[0] - (seat.half[0] + 0.35)) < 1e-9 and abs(local[1]) < 1e-9
    # The seat under the backrest is covered: the footprint is the open part, 0.4 deep.
    assert abs(2 * seat.half[0] - 0.4) < 0.03 and abs(2 * seat.half[1] - 0.45) < 0.01
    p = np.array([[0.3, -0.2, 0.5], [1.0, 2.0, 3.0]])
    assert np.allclose(seat.to_world(seat.to_local(p)), p)
    origin, fyaw = seat.frame()
    assert origin.shape == (3,) and fyaw == seat.yaw


def test_sofa_sit_and_lie_face_the_open_side_whatever_the_tessellation():
    for edge in (None, 0.3):
        tri = boxes(*SOFA, yaw_deg=-100, at=(-1.0, 3.0, 0.0), max_edge=edge)
        sit = find_seat(tri, "sit", GOAL)
        assert abs(sit.top - 0.42) < 0.01
        assert angle_deg(sit.yaw, math.radians(-10)) < 5  # the backrest side was -y
        assert abs(sit.half[0] - 0.325) < 0.03 and abs(sit.half[1] - 1.0) < 0.02
        lie = find_seat(tri, "lie", GOAL)
        assert angle_deg(lie.yaw, math.radians(-10)) < 5  # approached from the open side
        assert lie.half[1] > lie.half[0]  # the body lies along the frame's y


def test_bed_lies_along_its_long_axis_and_takes_the_side_facing_the_character():
    tri = boxes(*BED, yaw_deg=20)
    lie = find_seat(tri, "lie", GOAL)
    assert abs(lie.top - 0.5) < 0.01
    assert abs(lie.half[0] - 0.7) < 0.02 and abs(lie.half[1] - 1.0) < 0.03  # long axis along y
    assert angle_deg(lie.yaw, math.radians(-70)) < 5  # both long sides open: the one nearer +X
    side = np.array([math.cos(math.radians(110)), math.sin(math.radians(110))]) * 3
    lie = find_seat(tri, "lie", GOAL, from_xy=side)
    assert angle_deg(lie.yaw, math.radians(110)) < 5
    local = lie.to_local([[*lie.approach, 0.0]])[0]
    assert abs(local[0] - (0.7 + 0.35)) < 0.03


def test_stool_ties_go_to_the_character_else_world_x():
    tri = boxes(*STOOL, yaw_deg=10, max_edge=0.15)
    assert angle_deg(find_seat(tri, "sit", GOAL).yaw, math.radians(10)) < 5
    for toward in (190, 100, -80):
        d = np.array([math.cos(math.radians(toward)), math.sin(math.radians(toward))])
        seat = find_seat(tri, "sit", GOAL, from_xy=3 * d + 0.1)
        assert angle_deg(seat.yaw, math.radians(toward)) < 5


def test_heading_override_sets_the_yaw():
    seat = find_seat(boxes(*CHAIR), "sit", GOAL, heading_deg=45.0)
    assert angle_deg(seat.yaw, math.radians(45)) < 1e-9
    assert angle_deg(seat.approach_heading, math.radians(225)) < 1e-9
    d = np.array([math.cos(math.radians(45)), math.sin(math.radians(45))])
    # The approach point is 0.35 m beyond the footprint's edge along the heading.
    edge = seat.half[0]
    assert abs(np.asarray(seat.approach) @ d - seat.origin[0] * d[0] - seat.origin[1] * d[1] - edge - 0.35) < 1e-9
    assert abs(edge - (0.225 * d[0] + 0.2 * d[1])) < 0.02  # the 0.45 x 0.4 footprint's support


def test_floor_height_and_raised_objects():
    tri = boxes(*CHAIR, at=(0, 0, 0.3))
    assert abs(find_seat(tri, "sit", GOAL).top - 0.45) < 0.01  # floor: the lowest vertex
    seat = find_seat(tri, "sit", GOAL, floor_z=0.0)  # on a platform, from the room's floor
    assert abs(seat.top - 0.75) < 0.01 and seat.origin[2] == 0.0


def test_refusals_name_the_goal_and_the_target():
    with pytest.raises(InputError, match=r"target /World/Cabinet has no seat surface between 0\.3 and 0\.9 m "
                                         r"above the floor") as err:
        find_seat(boxes(((0, 0, 0), (0.8, 0.4, 1.2))), "sit", GOAL, target="/World/Cabinet")
    assert err.value.where == GOAL and "\n" not in str(err.value)
    with pytest.raises(InputError, match=r"too small to lie on \(needs 1\.4 x 0\.5 m\)"):
        find_seat(boxes(*TABLE), "lie", GOAL, target="/World/Table")
    with pytest.raises(InputError, match="too small to sit on"):
        find_seat(boxes(((0, 0, 0), (0.2, 0.2, 0.5))), "sit", GOAL)
    with pytest.raises(InputError, match="has no surface to lie on between 0.2 and 0.9 m"):
        find_seat(boxes(((0, 0, 0), (2.0, 1.0, 0.1))), "lie", GOAL)  # a rug
    with pytest.raises(InputError, match="action must be 'sit' or 'lie'"):
        find_seat(boxes(*CHAIR), "dance", GOAL)
    with pytest.raises(InputError, match="has no triangles"):
        find_seat(np.zeros((0, 3, 3)), "sit", GOAL)
    # The table is a seat, though (at 0.75 m: a high one).
    assert abs(find_seat(boxes(*TABLE), "sit", GOAL).top - 0.75) < 0.01


def test_min_area_rectangle_is_exact_for_a_turned_rectangle():
    rng = np.random.default_rng(0)
    a = math.radians(25)
    u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    pts = rng.uniform(-1, 1, (500, 1)) * 0.8 * u + rng.uniform(-1, 1, (500, 1)) * 0.3 * v + [1.0, 2.0]
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
    pts = np.concatenate([pts, (corners[:, :1] * 0.8 * u + corners[:, 1:] * 0.3 * v) + [1.0, 2.0]])
    centre, angle, half = min_area_rectangle(pts)
    assert np.allclose(centre, [1.0, 2.0]) and np.allclose(sorted(half), [0.3, 0.8])
    assert -math.pi / 4 <= angle < math.pi / 4


# ------------------------------------------------------------------------------ ObjectSDF


def test_winding_number_inside_outside_and_on_the_surface():
    tri = boxes(((0, 0, 0), (1, 1, 1)))
    w = winding_number([[0.5, 0.5, 0.5], [2, 0.5, 0.5], [0.5, 0.5, 1.0], [0.3, 0.3, 0.0]], tri)
    assert np.allclose(w, [1, 0, 0.5, 0.5], atol=1e-4)


def test_sdf_of_a_box_matches_the_analytic_one():
    lo, hi = (-0.225, -0.225, 0.0), (0.225, 0.225, 0.45)
    for edge in (None, 0.1):
        sdf = ObjectSDF.from_triangles(boxes((lo, hi), max_edge=edge))
        assert abs(float(sdf.distance([[0, 0, 0.225]])[0]) + 0.225) < 0.02  # the centre
        rng = np.random.default_rng(2)
        p = rng.uniform(-0.4, 0.4, (4000, 3)) + [0, 0, 0.225]
        exact = box_sdf(p, lo, hi)
        near = np.abs(exact) < 0.1
        got = sdf.distance(p)
        assert np.abs(got - exact)[near].max() < 0.015
        assert np.all((got > 0) == (exact > 0))
    # Beyond the grid: positive, at least the border's value, growing.
    far = sdf.distance([[0, 0, 1.0], [0, 0, 3.0]])
    assert far[0] > 0.4 and far[1] > far[0] + 1.9


def test_sdf_sign_of_overlapping_boxes_and_of_an_open_box():
    a, b = ((0, 0, 0), (1.0, 0.4, 0.4)), ((0.6, 0.1, 0), (1.4, 0.5, 0.6))
    tri = boxes(a, b)  # two closed surfaces crossing each other: not one closed surface
    sdf = ObjectSDF.from_triangles(tri)
    rng = np.random.default_rng(3)
    p = rng.uniform([-0.2, -0.2, -0.2], [1.6, 0.7, 0.8], (4000, 3))
    exact = np.minimum(box_sdf(p, *a), box_sdf(p, *b))  # exact outside, a bound inside
    got = sdf.distance(p)
    clear = np.abs(exact) > 0.02
    assert np.all((got < 0)[clear] == (exact < 0)[clear])
    outside = (exact > 0) & (exact < 0.1)
    assert np.abs(got - exact)[outside].max() < 0.015
    # Inside the union the inner faces do not count: the overlap's middle is deep.
    assert sdf.distance([[0.8, 0.25, 0.2]])[0] < -0.17  # -0.2 (inner faces: -0.15)
    # A box with no bottom (a scan on the floor) still has an inside.
    m = trimesh.creation.box(extents=(0.6, 0.6, 0.5))
    m.apply_translation((0, 0, 0.25))
    open_box = m.vertices[m.faces[m.face_normals[:, 2] > -0.5]]
    d = ObjectSDF.from_triangles(open_box).distance([[0, 0, 0.25], [0, 0, 0.45], [0, 0, 0.7]])
    assert d[0] < -0.2 and d[1] < -0.03 and d[2] > 0.15


def test_sdf_query_is_differentiable_and_batched():
    sdf = ObjectSDF.from_triangles(boxes(((-0.3, -0.3, 0), (0.3, 0.3, 0.4))), cell=0.04)
    p = torch.tensor([[[0.05, -0.02, 0.45], [0.1, 0.0, 0.2]]], dtype=torch.float64, requires_grad=True)
    d = sdf.query(p)
    assert d.shape == (1, 2) and d.dtype == torch.float64
    d.sum().backward()
    g = p.grad[0]
    assert torch.isfinite(g).all()
    assert g[0, 2] > 0.9  # just above the top: up is away
    q = torch.tensor([[5.0, 0.0, 0.2]], requires_grad=True)  # outside the grid
    sdf.to("cpu").query(q).sum().backward()
    assert q.grad[0, 0] > 0.9
    assert sdf.values.dtype == torch.float32 and sdf.values.shape == tuple(reversed(sdf.shape))


# ------------------------------------------------------------------------- target_triangles


CUBE_POINTS = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
CUBE_QUADS = [0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 3, 7, 6, 2, 0, 4, 7, 3, 1, 2, 6, 5]  # outward


def _cube(stage, path, lo, size, extra=None):
    """A quad-mesh box in the stage's own units (lo corner, size (3,))."""
    from pxr import UsdGeom

    pts = np.asarray(CUBE_POINTS, float) * np.asarray(size) + np.asarray(lo)
    mesh = UsdGeom.Mesh.Define(stage, path)
    counts, idx = [4] * 6, list(CUBE_QUADS)
    if extra is not None:  # a second box in the same mesh
        pts = np.concatenate([pts, np.asarray(CUBE_POINTS, float) * np.asarray(extra[1]) + np.asarray(extra[0])])
        counts, idx = counts * 2, idx + [i + 8 for i in CUBE_QUADS]
    mesh.CreatePointsAttr().Set(pts.tolist())
    mesh.CreateFaceVertexCountsAttr().Set(counts)
    mesh.CreateFaceVertexIndicesAttr().Set(idx)
    return mesh


def _normals(tri):
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_target_triangles_of_a_mesh_a_subset_and_an_xform():
    from pxr import Gf, UsdGeom

    from scenic_usd.stage.contract import create_stage
    from scenic_usd.stage.objects import target_triangles

    stage = create_stage()
    chair = _cube(stage, "/World/Chair", (-0.225, -0.225, 0), (0.45, 0.45, 0.45))
    UsdGeom.Xformable(chair).AddTranslateOp().Set(Gf.Vec3d(1, 2, 0))
    tri = target_triangles(stage, "/World/Chair", GOAL)
    assert tri.shape == (12, 3, 3)
    pts = tri.reshape(-1, 3)
    assert np.allclose(pts.min(0), [0.775, 1.775, 0]) and np.allclose(pts.max(0), [1.225, 2.225, 0.45])
    assert abs(find_seat(tri, "sit", GOAL).top - 0.45) < 0.01

    # One mesh holding two boxes, the second one an object of its own (Replica's layout).
    room = _cube(stage, "/World/Scene/Mesh", (0, 0, 0), (3, 3, 0.1), extra=((1, 1, 0.1), (0.5, 0.5, 0.4)))
    UsdGeom.Subset.CreateGeomSubset(room, "object_2_stool", UsdGeom.Tokens.face, list(range(6, 12)), "semantics",
                                    UsdGeom.Tokens.nonOverlapping)
    tri = target_triangles(stage, "/World/Scene/Mesh/object_2_stool", GOAL)
    assert tri.shape == (12, 3, 3)
    pts = tri.reshape(-1, 3)
    assert np.allclose(pts.min(0), [1, 1, 0.1]) and np.allclose(pts.max(0), [1.5, 1.5, 0.5])

    # An Xform of pieces, one turned and mirrored (its triangles come back outward).
    UsdGeom.Xform.Define(stage, "/World/Sofa")
    _cube(stage, "/World/Sofa/Seat", (0, 0, 0), (2, 0.8, 0.42))
    back = _cube(stage, "/World/Sofa/Back", (0, 0, 0), (2, 0.2, 0.85))
    UsdGeom.Xformable(back).AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    tri = target_triangles(stage, "/World/Sofa", GOAL)
    assert tri.shape == (24, 3, 3)
    top = np.abs(tri[:, :, 2] - 0.85).max(1) < 1e-6  # points are float32
    assert top.sum() == 2 and np.all(_normals(tri[top])[:, 2] > 0.99)
    assert winding_number([[-1.0, 0.1, 0.5]], tri)[0] > 0.99  # inside the mirrored backrest


def test_target_triangles_of_a_y_up_centimetre_stage():
    from pxr import Gf, Usd, UsdGeom

    from scenic_usd.stage.objects import target_triangles

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.Xform.Define(stage, "/World")
    # A chair in stage units: 45 cm seat (up is +Y), its backrest at stage +Z, which is -Y inside.
    UsdGeom.Xform.Define(stage, "/World/Chair")
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/Chair")).AddTranslateOp().Set(Gf.Vec3d(100, 0, -50))
    _cube(stage, "/World/Chair/Seat", (-22.5, 0, -22.5), (45, 45, 45))
    _cube(stage, "/World/Chair/Back", (-22.5, 45, 17.5), (45, 45, 5))
    tri = target_triangles(stage, "/World/Chair", GOAL)
    pts = tri.reshape(-1, 3)
    assert np.allclose(pts.min(0), [0.775, 0.275, 0]) and np.allclose(pts.max(0), [1.225, 0.725, 0.9])
    seat = find_seat(tri, "sit", GOAL)
    assert abs(seat.top - 0.45) < 0.01
    assert angle_deg(seat.yaw, math.radians(90)) < 5  # away from the backrest (internal -y)


def test_target_triangles_refusals():
    from pxr import UsdGeom

    from scenic_usd.stage.contract import create_stage
    from scenic_usd.stage.objects import target_triangles

    stage = create_stage()
    with pytest.raises(InputError, match="target /World/Nothing does not exist") as err:
        target_triangles(stage, "/World/Nothing", GOAL)
    assert err.value.where == GOAL
    UsdGeom.Xform.Define(stage, "/World/Empty")
    with pytest.raises(InputError, match="target /World/Empty has no mesh geometry"):
        target_triangles(stage, "/World/Empty", GOAL)
    mesh = _cube(stage, "/World/Box", (0, 0, 0), (1, 1, 1))
    UsdGeom.Subset.CreateGeomSubset(mesh, "nothing", UsdGeom.Tokens.face, [], "semantics")
    with pytest.raises(InputError, match="target /World/Box/nothing is an empty GeomSubset"):
        target_triangles(stage, "/World/Box/nothing", GOAL)
    UsdGeom.Subset.CreateGeomSubset(mesh, "beyond", UsdGeom.Tokens.face, [3, 9], "other")
    with pytest.raises(InputError, match="face indices outside"):
        target_triangles(stage, "/World/Box/beyond", GOAL)
    with pytest.raises(InputError, match="does not exist"):
        target_triangles(stage, "", GOAL)


def test_the_larger_surface_wins_however_finely_each_is_cut():
    # A finely cut bench (1.2 x 0.5 at 0.45 m, triangles smaller than the samples' spacing)
    # beside a shelf top of two triangles (0.8 x 0.5 at 0.7 m): the bench holds more area.
    bench = boxes(((0, 0, 0), (1.2, 0.5, 0.45)), max_edge=0.03)
    shelf = boxes(((1.5, 0, 0), (2.3, 0.5, 0.7)))
    seat = find_seat(np.concatenate([bench, shelf]), "sit", GOAL)
    assert abs(seat.top - 0.45) < 0.01 and abs(seat.origin[0] - 0.6) < 0.01
