"""Analytic two-bone IK (scenic_usd.body.ik) and its use on a clip's legs."""

from __future__ import annotations

import numpy as np
import pytest

from scenic_usd.body.ik import (axis_angle_matrix, knee_flexion, leg_reach, shortest_rotation, solve_leg_ik,
                                two_bone_ik)
from scenic_usd.motion.clip import MotionClip


def _chains(shape, seed=0):
    rng = np.random.default_rng(seed)
    hip = rng.normal(size=shape + (3,))
    knee = hip + rng.normal(size=shape + (3,)) * 0.3
    ankle = knee + rng.normal(size=shape + (3,)) * 0.3
    return rng, hip, knee, ankle


def _apply(res, hip, knee, ankle):
    """Knee and ankle rebuilt from the deltas (checks the rotations, not the returned positions)."""
    k = hip + (res.thigh_delta @ (knee - hip)[..., None])[..., 0]
    a = k + (res.shin_delta @ (ankle - knee)[..., None])[..., 0]
    return k, a


def _is_rotation(r):
    eye = np.broadcast_to(np.eye(3), r.shape)
    return np.allclose(np.swapaxes(r, -1, -2) @ r, eye, atol=1e-10) and np.allclose(np.linalg.det(r), 1.0)


def _reachable_targets(rng, hip, knee, ankle, lo=0.05, hi=0.95):
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    d = np.abs(l1 - l2) + (l1 + l2 - np.abs(l1 - l2)) * rng.uniform(lo, hi, size=l1.shape)
    u = rng.normal(size=hip.shape)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return hip + u * d[..., None], l1, l2


@pytest.mark.parametrize("pole", [False, True])
def test_reaches_a_reachable_target_exactly(pole):
    rng, hip, knee, ankle = _chains((6, 5))
    target, l1, l2 = _reachable_targets(rng, hip, knee, ankle)
    # stay off the 0.999 straight-leg clamp
    far = np.linalg.norm(target - hip, axis=-1) > 0.998 * (l1 + l2)
    target[far] = hip[far] + (target[far] - hip[far]) * 0.99
    p = hip + rng.normal(size=hip.shape) if pole else None
    res = two_bone_ik(hip, knee, ankle, target, pole=p)
    k, a = _apply(res, hip, knee, ankle)
    assert not res.clamped.any()
    np.testing.assert_allclose(a, target, atol=1e-6)
    np.testing.assert_allclose(res.ankle, target, atol=1e-6)
    np.testing.assert_allclose(k, res.knee, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(k - hip, axis=-1), l1, atol=1e-9)  # rigid bones
    np.testing.assert_allclose(np.linalg.norm(a - k, axis=-1), l2, atol=1e-9)
    assert _is_rotation(res.thigh_delta) and _is_rotation(res.shin_delta)
    assert (res.flexion > 0).all()


def test_unreachable_targets_are_clamped():
    rng, hip, knee, ankle = _chains((8,), seed=1)
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    u = rng.normal(size=hip.shape)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    res = two_bone_ik(hip, knee, ankle, hip + u * (3.0 * (l1 + l2))[:, None])  # too far
    _, a = _apply(res, hip, knee, ankle)
    assert res.clamped.all()
    np.testing.assert_allclose(np.linalg.norm(a - hip, axis=-1), 0.999 * (l1 + l2), atol=1e-9)
    np.testing.assert_allclose((a - hip) / np.linalg.norm(a - hip, axis=-1, keepdims=True), u, atol=1e-9)
    assert (res.flexion > np.radians(2.0)).all()  # never fully straight
    res = two_bone_ik(hip, knee, ankle, hip + u * 1e-3, eps=1e-4)  # too close
    _, a = _apply(res, hip, knee, ankle)
    assert res.clamped.all()
    np.testing.assert_allclose(np.linalg.norm(a - hip, axis=-1), np.abs(l1 - l2) + 1e-4, atol=1e-9)


def test_knee_stays_on_the_pole_side():
    rng, hip, knee, ankle = _chains((50,), seed=2)
    target, _, _ = _reachable_targets(rng, hip, knee, ankle, 0.2, 0.9)
    pole = hip + rng.normal(size=hip.shape)
    res = two_bone_ik(hip, knee, ankle, target, pole=pole)
    u = (target - hip) / np.linalg.norm(target - hip, axis=-1, keepdims=True)
    perp = lambda v: v - np.sum(v * u, -1, keepdims=True) * u  # noqa: E731
    k_perp, p_perp = perp(res.knee - hip), perp(pole - hip)
    cos = np.sum(k_perp * p_perp, -1) / np.linalg.norm(k_perp, axis=-1) / np.linalg.norm(p_perp, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)  # in the plane (hip, target, pole), on the pole's side


def test_no_pole_keeps_the_knee_in_its_plane():
    # a leg in the XZ plane, knee bent forward (+X); targets in that plane
    hip = np.array([0.0, 0.0, 1.0])
    knee = np.array([0.08, 0.0, 0.6])
    ankle = np.array([0.0, 0.0, 0.2])
    targets = np.array([[0.2, 0.0, 0.35], [-0.25, 0.0, 0.4], [0.1, 0.0, 0.6], [0.0, 0.0, 0.25]])
    res = two_bone_ik(hip, knee, ankle, targets)
    np.testing.assert_allclose(res.ankle, targets, atol=1e-9)
    np.testing.assert_allclose(res.knee[:, 1], 0.0, atol=1e-12)
    line = targets - hip
    side = np.cross(line, res.knee - hip)[:, 1]  # same sign as the original bend
    assert (np.sign(side) == np.sign(np.cross(ankle - hip, knee - hip)[1])).all()


def test_target_at_the_ankle_changes_nothing():
    rng, hip, knee, ankle = _chains((10,), seed=3)
    for hinge in (None, np.cross(knee - hip, ankle - knee)):
        res = two_bone_ik(hip, knee, ankle, ankle, hinge=hinge)
        np.testing.assert_allclose(res.thigh_delta, np.broadcast_to(np.eye(3), (10, 3, 3)), atol=1e-9)
        np.testing.assert_allclose(res.shin_delta, np.broadcast_to(np.eye(3), (10, 3, 3)), atol=1e-9)


def test_given_hinge_never_hyperextends():
    # knee bent *backwards* about +Y (hyper-extended); the hinge says flexion is about +Y
    hip = np.array([0.0, 0.0, 1.0])
    knee = np.array([-0.05, 0.0, 0.6])
    ankle = np.array([0.0, 0.0, 0.2])
    target = np.array([0.05, 0.0, 0.35])
    res = two_bone_ik(hip, knee, ankle, target, hinge=np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(res.ankle, target, atol=1e-9)
    thigh, shin = res.knee - hip, res.ankle - res.knee
    assert np.cross(thigh, shin)[1] > 0  # shin turned backwards of the thigh: flexed
    assert res.flexion > 0


def test_batched_and_broadcast_shapes():
    rng, hip, knee, ankle = _chains((2, 3, 4), seed=4)
    target, _, _ = _reachable_targets(rng, hip, knee, ankle)
    res = two_bone_ik(hip, knee, ankle, target)
    assert res.thigh_delta.shape == (2, 3, 4, 3, 3) and res.knee.shape == (2, 3, 4, 3)
    assert res.distance.shape == (2, 3, 4) and res.clamped.shape == (2, 3, 4)
    # the same chain as a batch of one matches element by element
    one = two_bone_ik(hip[1, 2, 3], knee[1, 2, 3], ankle[1, 2, 3], target[1, 2, 3])
    np.testing.assert_allclose(one.shin_delta, res.shin_delta[1, 2, 3], atol=1e-12)
    # one chain, many targets
    many = two_bone_ik(hip[0, 0, 0], knee[0, 0, 0], ankle[0, 0, 0], target[0].reshape(-1, 3))
    assert many.ankle.shape == (12, 3)
    rots = np.eye(3) + np.zeros((2, 3, 4, 3, 3))
    withrot = two_bone_ik(hip, knee, ankle, target, thigh_rot=rots, shin_rot=rots)
    np.testing.assert_allclose(withrot.thigh_rot, res.thigh_delta)


def test_rotation_helpers():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    r = shortest_rotation(a, b)
    out = (r @ a[..., None])[..., 0]
    np.testing.assert_allclose(out / np.linalg.norm(out, axis=-1, keepdims=True),
                               b / np.linalg.norm(b, axis=-1, keepdims=True), atol=1e-12)
    flip = shortest_rotation(np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]))
    np.testing.assert_allclose(flip @ [1.0, 0, 0], [-1.0, 0, 0], atol=1e-12)
    assert _is_rotation(flip) and _is_rotation(r)
    np.testing.assert_allclose(axis_angle_matrix(np.array([0, 0, 1.0]), np.pi / 2) @ [1.0, 0, 0], [0, 1, 0],
                               atol=1e-12)


def _standing_clip(t=12):
    rng = np.random.default_rng(6)
    rot = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    rot[:, 0] = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), rng.uniform(-1, 1, t))  # turned pelvis
    rot[:, 4] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), rng.uniform(0.1, 0.6, t))  # bent knees
    rot[:, 10] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.full(t, -0.3))  # toes bent
    return MotionClip(np.tile([0.0, 0.0, 0.9], (t, 1)), rot)


def test_solve_leg_ik_on_a_clip_keeps_the_foot():
    clip = _standing_clip()
    pos, grot = clip.global_positions(), clip.global_rotations()
    target = pos[:, 7] + np.array([0.12, 0.03, 0.15])
    out, res = solve_leg_ik(clip, "left", target)
    p2, g2 = out.global_positions(), out.global_rotations()
    np.testing.assert_allclose(p2[:, 7], target, atol=1e-9)
    np.testing.assert_allclose(g2[:, 7], grot[:, 7], atol=1e-9)  # the foot keeps its world orientation
    np.testing.assert_allclose(g2[:, 10], grot[:, 10], atol=1e-9)  # and the toes follow it
    np.testing.assert_allclose(p2[:, 10] - p2[:, 7], pos[:, 10] - pos[:, 7], atol=1e-9)
    untouched = [j for j in range(22) if j not in (1, 4, 7, 10)]
    np.testing.assert_allclose(p2[:, untouched], pos[:, untouched], atol=1e-12)
    np.testing.assert_array_equal(out.local_rot[:, 10], clip.local_rot[:, 10])
    assert (knee_flexion(p2, g2, "left") > 0).all()
    assert np.all(np.linalg.norm(p2[:, 7] - p2[:, 1], axis=-1) <= leg_reach(pos, grot, "left") + 1e-9)


def test_knee_flexion_signs():
    clip = _standing_clip(3)
    rot = clip.local_rot.copy()
    rot[:, 5] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.array([0.5, 0.0, -0.4]))
    clip = MotionClip(clip.root_pos, rot)
    f = knee_flexion(clip.global_positions(), clip.global_rotations(), "right")
    assert f[0] > 30 and 0 < f[1] < 10 and f[2] < -10  # bent, rest (SMPL's ~6 deg), hyper-extended


def _twisted(clip, joint=1, child=4, angle=np.pi / 2):
    """The same poses with ``joint``'s frame twisted about its bone to ``child`` (as some retargets leave
    it): world positions unchanged, SMPL's thigh +Y no longer the knee axis."""
    from scenic_usd.body.skeleton import SMPL22

    off = SMPL22.offsets[child]
    tw = axis_angle_matrix(off / np.linalg.norm(off), angle)
    rot = clip.local_rot.copy()
    rot[:, joint] = rot[:, joint] @ tw
    rot[:, child] = tw.T @ rot[:, child]
    return MotionClip(clip.root_pos.copy(), rot)


@pytest.mark.parametrize("angle", [np.pi / 2, np.pi, -2.0])
def test_knee_hinge_is_measured_on_twisted_thighs(angle):
    from scenic_usd.body.ik import knee_hinge

    clip = _standing_clip()
    tw = _twisted(clip, angle=angle)
    pos, grot = clip.global_positions(), clip.global_rotations()
    pos2, grot2 = tw.global_positions(), tw.global_rotations()
    np.testing.assert_allclose(pos2, pos, atol=1e-9)
    np.testing.assert_allclose(knee_hinge(pos, grot, "left"), [0.0, 1.0, 0.0], atol=1e-6)  # SMPL's convention
    h = knee_hinge(pos2, grot2, "left")
    np.testing.assert_allclose(grot2[:, 1] @ h, grot[:, 1] @ [0.0, 1.0, 0.0], atol=1e-6)  # the same world axis
    np.testing.assert_allclose(knee_flexion(pos2, grot2, "left"), knee_flexion(pos, grot, "left"), atol=1e-6)
    assert np.abs(knee_flexion(pos2, grot2, "left", hinge="rest") - knee_flexion(pos, grot, "left")).max() > 5.0
    np.testing.assert_allclose(leg_reach(pos2, grot2, "left"), leg_reach(pos, grot, "left"), atol=1e-9)
    # IK on the twisted clip bends the knee forward, as on the plain one
    target = pos[:, 7] + np.array([0.12, 0.03, 0.15])
    a, _ = solve_leg_ik(clip, "left", target)
    b, _ = solve_leg_ik(tw, "left", target)
    np.testing.assert_allclose(b.global_positions(), a.global_positions(), atol=1e-6)
    assert (knee_flexion(b.global_positions(), b.global_rotations(), "left") > 0).all()


def test_knee_hinge_sign_is_anatomical():
    """A clip whose only bend is backwards (hyper-extended) still reads negative: the sign comes
    from the body's left, not from the bend."""
    from scenic_usd.body.ik import knee_hinge

    clip = _standing_clip(6)
    rot = clip.local_rot.copy()
    rot[:, 4] = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.linspace(-0.3, -0.9, 6))
    clip = MotionClip(clip.root_pos, rot)
    pos, grot = clip.global_positions(), clip.global_rotations()
    np.testing.assert_allclose(knee_hinge(pos, grot, "left"), [0.0, 1.0, 0.0], atol=1e-6)
    assert (knee_flexion(pos, grot, "left") < -10).all()
    with pytest.raises(ValueError):
        knee_flexion(pos, grot, "left", hinge="sideways")
