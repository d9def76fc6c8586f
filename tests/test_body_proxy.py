"""The body proxy: closed outward parts, standing height, rigid posing."""

from collections import Counter

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from scenic_usd.body import smpl_neutral
from scenic_usd.body.geoms import Box, Capsule, Sphere
from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import BodyProxy, geom_mesh, pose_points, surface_points
from scenic_usd.body.skeleton import SMPL22

J = SMPL22.num_joints


@pytest.fixture(scope="module")
def proxy():
    return BodyProxy.build()


def edges_shared_twice(faces):
    edges = Counter(tuple(sorted(e)) for f in faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])))
    return set(edges.values()) == {2}


EXTRA = (
    Capsule(0, (0.0, 0.0, 0.0), (0.3, -0.2, 0.1), 0.05),  # oblique
    Capsule(0, (0.0, 0.0, 0.0), (0.0, 0.0, -0.2), 0.05),  # axis along -Z
    Capsule(0, (0.1, 0.1, 0.1), (0.1, 0.1, 0.1), 0.05),  # degenerate: a sphere
    Box(0, (0.0, 0.1, 0.0), (0.1, 0.2, 0.3), tuple(np.roll(Rotation.from_rotvec([0.3, 0.2, 0.1]).as_quat(), 1))),
)


@pytest.mark.parametrize("geom", smpl_neutral.GEOMS + EXTRA, ids=lambda g: type(g).__name__)
def test_each_part_is_closed_and_outward(geom):
    v, f = geom_mesh(geom, segments=12)
    assert edges_shared_twice(f)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    exact = {
        Sphere: lambda g: 4 / 3 * np.pi * g.radius**3,
        Capsule: lambda g: np.pi * g.radius**2 * (np.linalg.norm(np.subtract(g.end, g.start)) + 4 / 3 * g.radius),
        Box: lambda g: 8 * np.prod(g.half_size),
    }[type(geom)](geom)
    assert 0.85 * exact < mesh.volume <= exact * (1 + 1e-9)  # inscribed tessellation


def test_whole_mesh(proxy):
    assert proxy.faces.dtype == np.int64 and proxy.faces.max() < len(proxy.vertices_rest)
    assert edges_shared_twice(proxy.faces)
    assert trimesh.Trimesh(proxy.vertices_rest, proxy.faces, process=False).is_watertight
    assert proxy.vertex_joint.shape == (len(proxy.vertices_rest),)
    assert set(proxy.vertex_joint.tolist()) == set(range(J))


def test_stands_on_floor_with_human_height(proxy):
    z = proxy.vertices_rest[:, 2]
    assert z.min() == pytest.approx(0.0, abs=1e-12)
    assert 1.6 <= proxy.height <= 1.8
    assert 0.85 < proxy.joints_rest[0, 2] < 1.0  # pelvis height
    # T-pose arms out along Y; facing +X, so the toe boxes reach further forward than the heels.
    assert np.ptp(proxy.vertices_rest[:, 1]) > 1.4
    feet = proxy.vertices_rest[proxy.vertex_joint == SMPL22.index("left_foot")]
    assert feet[:, 0].max() > proxy.joints_rest[SMPL22.index("left_ankle"), 0] + 0.15


def test_bind_pose_reproduces_rest(proxy):
    eye = np.broadcast_to(np.eye(3), (J, 3, 3))
    np.testing.assert_allclose(proxy.pose(eye, proxy.joints_rest), proxy.vertices_rest, atol=1e-12)
    pos, rot = forward_kinematics(proxy.joints_rest[0], eye)
    np.testing.assert_allclose(pos, proxy.joints_rest, atol=1e-12)


def test_pose_is_rigid_per_joint(proxy):
    rot = Rotation.random(2 * J, random_state=3).as_matrix().reshape(2, J, 3, 3)
    gpos, grot = forward_kinematics(np.array([[0.0, 0, 1], [1, 2, 1]]), rot)
    posed = proxy.pose(grot, gpos)
    assert posed.shape == (2, len(proxy.vertices_rest), 3)
    # Distances within one joint's vertices are unchanged.
    sel = np.flatnonzero(proxy.vertex_joint == SMPL22.index("left_elbow"))[:50]
    d = lambda x: np.linalg.norm(x[:, None] - x[None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(d(posed[1, sel]), d(proxy.vertices_rest[sel]), atol=1e-12)
    # Torch in, torch out, same numbers, differentiable.
    grot_t = torch.tensor(grot, requires_grad=True)
    posed_t = proxy.pose(grot_t, torch.tensor(gpos))
    assert isinstance(posed_t, torch.Tensor)
    np.testing.assert_allclose(posed_t.detach().numpy(), posed, atol=1e-12)
    posed_t.sum().backward()
    assert torch.isfinite(grot_t.grad).all()


def test_surface_points_lie_on_their_geoms():
    geoms = smpl_neutral.GEOMS + EXTRA
    pts, joint = surface_points(geoms, spacing=0.02, seed=1)
    assert pts.shape == (len(joint), 3) and joint.dtype == np.int64
    start = 0
    for g in geoms:
        n = len(surface_points((g,), spacing=0.02)[0])  # points come grouped by geom
        p = pts[start : start + n]
        start += n
        assert np.all(joint[start - n : start] == g.joint)
        # Exact distance to the primitive's surface.
        if isinstance(g, Sphere):
            dist = np.linalg.norm(p - g.center, axis=-1) - g.radius
        elif isinstance(g, Capsule):
            a, b = np.asarray(g.start), np.asarray(g.end)
            ab = b - a
            t = np.clip((p - a) @ ab / max(ab @ ab, 1e-18), 0, 1)
            dist = np.linalg.norm(p - (a + t[:, None] * ab), axis=-1) - g.radius
        else:
            rot = Rotation.from_quat(np.roll(g.quat, -1)).as_matrix()
            q = np.abs((p - g.center) @ rot) - g.half_size
            dist = np.max(q, axis=-1)  # on the surface: the largest excess is 0
        np.testing.assert_allclose(dist, 0, atol=1e-12)
    assert start == len(pts)


def test_surface_point_density_and_determinism(proxy):
    a, _ = surface_points(smpl_neutral.GEOMS, spacing=0.02, seed=0)
    b, _ = surface_points(smpl_neutral.GEOMS, spacing=0.02, seed=0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, proxy.points_local)
    coarse, _ = surface_points(smpl_neutral.GEOMS, spacing=0.04)
    assert 3.5 < len(a) / len(coarse) < 4.5  # ~1 / spacing^2
    # Uniform by area: a capsule's cylinder/cap split follows the areas.
    cap = Capsule(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.4), 0.05)
    p, _ = surface_points((cap,), spacing=0.003)
    on_side = (p[:, 2] > 0) & (p[:, 2] < 0.4)
    expected = 2 * np.pi * 0.05 * 0.4 / (2 * np.pi * 0.05 * 0.4 + 4 * np.pi * 0.05**2)
    assert abs(on_side.mean() - expected) < 0.02


def test_pose_points_batched(proxy):
    rot = Rotation.random(4 * J, random_state=5).as_matrix().reshape(4, J, 3, 3)
    gpos, grot = forward_kinematics(np.zeros((4, 3)), rot)
    posed = proxy.pose_points(grot, gpos)
    assert posed.shape == (4, len(proxy.points_local), 3)
    k = 123
    j = proxy.point_joint[k]
    np.testing.assert_allclose(posed[2, k], grot[2, j] @ proxy.points_local[k] + gpos[2, j], atol=1e-12)
    np.testing.assert_allclose(pose_points(proxy.points_local, proxy.point_joint, grot, gpos), posed)
    # every point, against the per-point formula the grouped layout replaces
    ref = np.einsum("bpij,pj->bpi", grot[:, proxy.point_joint], proxy.points_local) + gpos[:, proxy.point_joint]
    np.testing.assert_allclose(posed, ref, atol=1e-12)
    # and with the joints in any order (the grid groups them) and a joint with no point
    idx = np.where(proxy.point_joint == 3, 4, proxy.point_joint)[::-1].copy()
    pts = proxy.points_local[::-1].copy()
    ref = np.einsum("bpij,pj->bpi", grot[:, idx], pts) + gpos[:, idx]
    np.testing.assert_allclose(pose_points(pts, idx, grot, gpos), ref, atol=1e-12)


def test_pose_points_at_poses_just_the_chosen_points(proxy):
    from scenic_usd.body.proxy import pose_points_at

    g = torch.Generator().manual_seed(3)
    b, n, j = 2, 5, len(proxy.joints_rest)
    rot = torch.linalg.qr(torch.randn(b, n, j, 3, 3, generator=g)).Q
    pos = torch.randn(b, n, j, 3, generator=g)
    local = torch.as_tensor(proxy.points_local, dtype=torch.float32)
    owner = torch.as_tensor(proxy.point_joint)
    every = pose_points(local, owner, rot, pos).flatten(1, 2)  # (B, N * P, 3)
    index = torch.randint(0, every.shape[1], (b, 17), generator=g)
    picked = pose_points_at(local, owner, rot, pos, index)
    torch.testing.assert_close(picked, torch.gather(every, 1, index[..., None].expand(b, 17, 3)), atol=1e-5, rtol=0)


def test_pose_points_at_pullback_is_autograds(proxy):
    from scenic_usd.body.proxy import pose_points_at, pose_points_at_with_pullback

    g = torch.Generator().manual_seed(4)
    b, n, j = 2, 5, len(proxy.joints_rest)
    rot = torch.linalg.qr(torch.randn(b, n, j, 3, 3, generator=g, dtype=torch.float64)).Q.requires_grad_(True)
    pos = torch.randn(b, n, j, 3, generator=g, dtype=torch.float64, requires_grad=True)
    local = torch.as_tensor(proxy.points_local, dtype=torch.float64)
    owner = torch.as_tensor(proxy.point_joint)
    index = torch.randint(0, n * len(local), (b, 40), generator=g)
    w = torch.randn(b, 40, 3, generator=g, dtype=torch.float64)
    (pose_points_at(local, owner, rot, pos, index) * w).sum().backward()
    posed, pullback = pose_points_at_with_pullback(local, owner, rot.detach(), pos.detach(), index)
    g_rot, g_pos = pullback(w)
    torch.testing.assert_close(g_rot, rot.grad)
    torch.testing.assert_close(g_pos, pos.grad)
