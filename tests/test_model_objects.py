"""The interaction model's object representation (``scenic_usd.model.objects``) and the object
frame of a training window (``scenic_usd.data.objects.interaction_frame``)."""

import numpy as np
import pytest
import torch
import trimesh

from scenic_usd.data.objects import Box, box_triangles, interaction_frame
from scenic_usd.geometry import point_triangle_distance
from scenic_usd.model.objects import (
    BPS_POINTS, OBJECT_DIM, OBJECT_JOINTS, VOXELS, basis_points, object_features, object_shape, stack_shapes,
)


def box_sdf(p, half):
    q = np.abs(p) - np.asarray(half)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def test_point_triangle_distance_matches_a_box_and_a_brute_force_sample():
    half = (0.5, 1.0, 0.25)
    tri = trimesh.creation.box(np.multiply(half, 2)).triangles
    p = np.random.default_rng(0).uniform(-2, 2, (3000, 3))
    np.testing.assert_allclose(point_triangle_distance(p, tri), np.abs(box_sdf(p, half)), atol=1e-9)
    # an arbitrary triangle: the exact distance is never above a dense sample's, and close to it
    t = np.array([[[0.1, 0.2, 0.0], [1.3, -0.4, 0.5], [0.2, 1.1, -0.3]]])
    uv = np.random.default_rng(1).random((200000, 2))
    uv[uv.sum(1) > 1] = 1 - uv[uv.sum(1) > 1]
    s = t[0, 0] + uv[:, :1] * (t[0, 1] - t[0, 0]) + uv[:, 1:] * (t[0, 2] - t[0, 0])
    q = np.random.default_rng(2).uniform(-1, 2, (50, 3))
    brute = np.linalg.norm(q[:, None] - s[None], axis=-1).min(1)
    exact = point_triangle_distance(q, t, chunk=7)  # tiny chunks: the chunking is exercised
    assert np.all(exact <= brute + 1e-9) and np.abs(exact - brute).max() < 0.01


def test_basis_points_are_fixed_and_uniform_in_the_unit_ball():
    b = basis_points()
    assert b.shape == (BPS_POINTS, 3) and np.array_equal(b, basis_points())
    r = np.linalg.norm(b, axis=1)
    assert r.max() <= 1.0 and abs(np.median(r) - 0.5 ** (1 / 3)) < 0.05  # uniform in volume
    assert not np.array_equal(b, basis_points(seed=1))


def test_object_shape_of_a_box():
    half = np.array([0.4, 0.3, 0.25])
    centre = np.array([0.1, -0.2, 0.25])
    tri = trimesh.creation.box(half * 2).triangles + centre
    s = object_shape(tri)
    np.testing.assert_allclose(s.centre, centre, atol=1e-6)
    np.testing.assert_allclose(s.bps, np.abs(box_sdf(basis_points(), half)), atol=1e-5)
    # the surface passes through the outer layer of voxels only
    occ = s.occupied.reshape(VOXELS, VOXELS, VOXELS)
    assert occ[1:-1, 1:-1, 1:-1].sum() == 0
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, :, -1].all()
    assert s.voxel_centres.shape == (VOXELS ** 3, 3)


def test_object_features_zero_unoccupied_voxels():
    tri = trimesh.creation.box((0.8, 0.6, 0.5)).triangles
    shape = stack_shapes([object_shape(tri)] * 2)
    joints = torch.zeros(2, 22, 3)
    joints[1, list(OBJECT_JOINTS)] = torch.tensor([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [-0.3, 0.0, 1.0]])
    f = object_features(shape, joints)
    assert f.shape == (2, OBJECT_DIM)
    d = f[:, BPS_POINTS:].reshape(2, len(OBJECT_JOINTS), -1)
    occ = shape["occupied"].bool()
    assert (d[:, :, ~occ[0]] == 0).all() and (d[:, :, occ[0]] > 0).all()
    want = torch.linalg.vector_norm(shape["voxels"][1] - joints[1, 0], dim=-1)[occ[1]]
    torch.testing.assert_close(d[1, 0, occ[1]], want)
    assert not torch.equal(d[0], d[1])  # the body's place changes the features, the BPS part does not
    torch.testing.assert_close(f[0, :BPS_POINTS], f[1, :BPS_POINTS])


def test_box_triangles_close_every_box():
    boxes = [Box((1.0, 2.0, 0.2), (0.3, 0.2, 0.2), 0.7, "seat"), Box((1.0, 2.3, 0.6), (0.3, 0.05, 0.3), 0.7, "backrest")]
    tri = box_triangles(boxes)
    assert tri.shape == (24, 3, 3)
    for k, b in enumerate(boxes):
        m = trimesh.Trimesh(tri[12 * k:12 * (k + 1)].reshape(-1, 3), np.arange(36).reshape(-1, 3))
        m.merge_vertices()
        assert m.is_watertight and abs(m.volume - 8 * np.prod(b.half)) < 1e-9


def test_interaction_frame_seat_faces_the_hips_and_lie_faces_the_approach():
    seat = Box((1.0, 2.0, 0.2), (0.25, 0.25, 0.2), 0.5, "seat")
    assert interaction_frame([seat], np.zeros((40, 2))) == (1.0, 2.0, 0.5)
    lie = Box((0.0, 0.0, 0.2), (1.0, 0.4, 0.2), 0.0, "lie")  # long axis along x
    walk_in_from_minus_y = np.stack([np.zeros(40), np.linspace(-1.5, -0.2, 40)], 1)
    assert interaction_frame([lie], walk_in_from_minus_y)[2] == pytest.approx(-np.pi / 2)
    assert interaction_frame([lie], -walk_in_from_minus_y)[2] == pytest.approx(np.pi / 2)
    assert interaction_frame([lie], np.zeros((40, 2)))[2] == pytest.approx(np.pi / 2)  # lying throughout
    assert interaction_frame([Box((0, 0, 0.2), (1, 1, 0.2), 0.0, "obstacle")], np.zeros((40, 2))) is None
