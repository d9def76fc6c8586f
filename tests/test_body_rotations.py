"""Rotation conversions against scipy, round trips, and the awkward angles (0 and pi)."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from scenic_usd.body import rotations as r

RNG = np.random.default_rng(0)
N = 64


def random_rotations(n=N):
    return Rotation.random(n, random_state=1)


def wxyz(rot: Rotation) -> np.ndarray:
    return np.roll(rot.as_quat(), 1, axis=-1)  # scipy is (x, y, z, w)


def same_quat(a, b, atol=1e-10):
    """q and -q are one rotation."""
    d = np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))
    return np.all(d < atol)


def test_against_scipy_from_axis_angle():
    rot = random_rotations()
    aa = rot.as_rotvec()
    np.testing.assert_allclose(r.axis_angle_to_matrix(aa), rot.as_matrix(), atol=1e-12)
    assert same_quat(r.axis_angle_to_quaternion(aa), wxyz(rot))


def test_against_scipy_to_axis_angle_and_quaternion():
    rot = random_rotations()
    m = rot.as_matrix()
    np.testing.assert_allclose(r.matrix_to_axis_angle(m), rot.as_rotvec(), atol=1e-10)
    q = r.matrix_to_quaternion(m)
    assert same_quat(q, wxyz(rot))
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(r.quaternion_to_matrix(wxyz(rot)), m, atol=1e-12)
    np.testing.assert_allclose(r.quaternion_to_axis_angle(wxyz(rot)), rot.as_rotvec(), atol=1e-10)


def test_quaternion_to_matrix_normalizes():
    q = wxyz(random_rotations())
    np.testing.assert_allclose(r.quaternion_to_matrix(3.0 * q), r.quaternion_to_matrix(q), atol=1e-12)
    np.testing.assert_allclose(r.quaternion_to_matrix(-q), r.quaternion_to_matrix(q), atol=1e-12)


def test_round_trips():
    m = random_rotations().as_matrix()
    np.testing.assert_allclose(r.axis_angle_to_matrix(r.matrix_to_axis_angle(m)), m, atol=1e-10)
    np.testing.assert_allclose(r.quaternion_to_matrix(r.matrix_to_quaternion(m)), m, atol=1e-12)
    np.testing.assert_allclose(r.rotation_6d_to_matrix(r.matrix_to_rotation_6d(m)), m, atol=1e-12)
    q = r.matrix_to_quaternion(m)
    np.testing.assert_allclose(r.axis_angle_to_quaternion(r.quaternion_to_axis_angle(q)), q, atol=1e-10)


def test_6d_is_first_two_rows():
    m = random_rotations().as_matrix()
    np.testing.assert_array_equal(r.matrix_to_rotation_6d(m), m[:, :2, :].reshape(-1, 6))
    # Gram-Schmidt: a scaled, skewed second row still gives back the same matrix.
    d6 = np.concatenate([2 * m[:, 0], 0.5 * m[:, 1] + 0.3 * m[:, 0]], -1)
    np.testing.assert_allclose(r.rotation_6d_to_matrix(d6), m, atol=1e-12)


@pytest.mark.parametrize("order", ["ZYX", "XYZ", "YXZ", "ZXY", "XZY", "YZX", "ZXZ", "xyz", "zyx", "yzx"])
def test_euler_orders_match_scipy(order):
    angles = RNG.uniform(-np.pi, np.pi, size=(N, 3))
    want = Rotation.from_euler(order, angles).as_matrix()
    np.testing.assert_allclose(r.euler_to_matrix(angles, order), want, atol=1e-12)


def test_euler_bvh_zyx_is_rz_ry_rx():
    a = np.array([0.3, -0.7, 1.1])
    rz, ry, rx = (r.euler_to_matrix(np.array(v), "XYZ") for v in ([0, 0, a[0]], [0, a[1], 0], [a[2], 0, 0]))
    np.testing.assert_allclose(r.euler_to_matrix(a, "ZYX"), rz @ ry @ rx, atol=1e-12)


def test_euler_rejects_bad_orders():
    for bad in ("XY", "XxY", "XXY", "ABC"):
        with pytest.raises(ValueError):
            r.euler_to_matrix(np.zeros(3), bad)


def test_quaternion_algebra():
    a, b = random_rotations(), Rotation.random(N, random_state=2)
    qa, qb = wxyz(a), wxyz(b)
    assert same_quat(r.quaternion_multiply(qa, qb), wxyz(a * b))
    np.testing.assert_allclose(r.quaternion_to_matrix(r.quaternion_invert(qa)), a.inv().as_matrix(), atol=1e-12)
    v = RNG.normal(size=(N, 3))
    np.testing.assert_allclose(r.quaternion_apply(qa, v), a.apply(v), atol=1e-12)
    # Broadcasting: one quaternion, many points.
    np.testing.assert_allclose(r.quaternion_apply(qa[0], v), a[0].apply(v), atol=1e-12)
    flipped = r.standardize_quaternion(-qa)
    assert np.all(flipped[:, 0] >= 0) and same_quat(flipped, qa)


def test_slerp():
    a, b = random_rotations(), Rotation.random(N, random_state=2)
    qa, qb = wxyz(a), wxyz(b)
    assert same_quat(r.quaternion_slerp(qa, qb, 0.0), qa) and same_quat(r.quaternion_slerp(qa, -qb, 1.0), qb)
    t = RNG.random(N)
    mid = r.quaternion_slerp(qa, qb, t)
    # Constant angular speed: the angle to q0 is t times the full angle (shortest arc).
    full = (a.inv() * b).magnitude()
    np.testing.assert_allclose((a.inv() * Rotation.from_quat(np.roll(mid, -1, -1))).magnitude(), t * full, atol=1e-9)
    # Nearly identical inputs take the lerp branch and stay unit.
    near = r.quaternion_slerp(qa, qa + 1e-9, 0.5)
    np.testing.assert_allclose(np.linalg.norm(near, axis=-1), 1.0, atol=1e-12)


def test_batched_shapes_and_torch_dtype():
    aa = torch.randn(2, 5, 7, 3, dtype=torch.float32)
    m = r.axis_angle_to_matrix(aa)
    assert m.shape == (2, 5, 7, 3, 3) and m.dtype == torch.float32
    assert r.matrix_to_quaternion(m).shape == (2, 5, 7, 4)
    assert r.matrix_to_rotation_6d(m).shape == (2, 5, 7, 6)
    assert r.rotation_6d_to_matrix(r.matrix_to_rotation_6d(m)).shape == (2, 5, 7, 3, 3)
    assert r.matrix_to_axis_angle(m).shape == (2, 5, 7, 3)
    assert r.euler_to_matrix(aa, "ZYX").shape == (2, 5, 7, 3, 3)
    assert isinstance(r.axis_angle_to_matrix(aa.numpy()), np.ndarray)


def test_small_angles_are_accurate():
    axis = np.array([0.48, -0.6, 0.64])
    for angle in (0.0, 1e-12, 1e-7, 1e-4, 1e-3, 2e-3):
        aa = np.tile(angle * axis, (1, 1))
        rot = Rotation.from_rotvec(aa)
        np.testing.assert_allclose(r.axis_angle_to_matrix(aa), rot.as_matrix(), atol=1e-15)
        assert same_quat(r.axis_angle_to_quaternion(aa), wxyz(rot), atol=1e-15)
        np.testing.assert_allclose(r.matrix_to_axis_angle(rot.as_matrix()), aa, atol=1e-15)
        np.testing.assert_allclose(r.quaternion_to_axis_angle(wxyz(rot)), aa, atol=1e-15)


def test_gradients_finite_at_zero():
    aa = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    (r.axis_angle_to_matrix(aa).sum() + r.axis_angle_to_quaternion(aa).sum()).backward()
    assert torch.isfinite(aa.grad).all()
    # d R / d aa at 0 is the skew generator: dR[2,1]/d aa_x = 1.
    g = torch.autograd.functional.jacobian(lambda v: r.axis_angle_to_matrix(v)[2, 1], torch.zeros(3).double())
    np.testing.assert_allclose(g.numpy(), [1, 0, 0], atol=1e-12)
    m = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1).requires_grad_(True)
    r.matrix_to_axis_angle(m).sum().backward()
    assert torch.isfinite(m.grad).all()
    q = torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64, requires_grad=True)
    r.quaternion_to_axis_angle(q).sum().backward()
    assert torch.isfinite(q.grad).all()


def test_gradcheck_away_from_singularities():
    aa = torch.tensor([[0.3, -0.2, 0.5], [1e-4, 2e-4, -1e-4]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(r.axis_angle_to_matrix, (aa,))
    assert torch.autograd.gradcheck(lambda v: r.matrix_to_axis_angle(r.axis_angle_to_matrix(v)), (aa,))
    d6 = torch.randn(3, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(r.rotation_6d_to_matrix, (d6,))


def test_near_pi():
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]], dtype=np.float64)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for angle in (np.pi, np.pi - 1e-7, np.pi - 1e-3):
        rot = Rotation.from_rotvec(angle * axes)
        m = rot.as_matrix()
        aa = r.matrix_to_axis_angle(m)
        np.testing.assert_allclose(r.axis_angle_to_matrix(aa), m, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(aa, axis=-1), angle, atol=1e-9)
        assert same_quat(r.matrix_to_quaternion(m), wxyz(rot), atol=1e-9)
    # float32 too: Shepperd's branch keeps quaternions accurate at 180 degrees.
    m32 = torch.tensor(Rotation.from_rotvec(np.pi * axes).as_matrix(), dtype=torch.float32)
    back = r.quaternion_to_matrix(r.matrix_to_quaternion(m32))
    torch.testing.assert_close(back, m32, atol=1e-6, rtol=0)


def test_6d_pullback_is_autograds():
    """``rotation_6d_to_matrix_with_pullback``'s hand-written adjoint of Gram-Schmidt against
    autograd, on raw (neither unit nor orthogonal) 6D rows."""
    g = torch.Generator().manual_seed(0)
    d6 = torch.randn(5, 7, 6, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.randn(5, 7, 3, 3, generator=g, dtype=torch.float64)
    (r.rotation_6d_to_matrix(d6) * w).sum().backward()
    mats, pullback = r.rotation_6d_to_matrix_with_pullback(d6.detach())
    torch.testing.assert_close(mats, r.rotation_6d_to_matrix(d6.detach()))
    torch.testing.assert_close(pullback(w), d6.grad)
