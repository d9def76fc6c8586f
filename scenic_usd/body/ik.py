"""Analytic two-bone IK (hip - knee - ankle) in plain batched numpy, and its use on a clip's legs.

``two_bone_ik(hip, knee, ankle, target, pole=None, hinge=None)`` moves the ankle of the chain
hip -> knee -> ankle onto ``target`` (any leading batch shape ``...``, all positions (..., 3),
world frame) in three rotations, all returned as *world-frame* deltas that left-multiply the
bones' global rotations (R_new = D @ R_old):

1. **knee**: the shin turns about the knee hinge ``n`` until the hip-ankle distance is the
   target distance d, by the law of cosines. ``hinge=None`` takes n from the current bend,
   n = thigh x shin (the standard solution; the current bend is the positive side); a given
   hinge (e.g. the thigh's lateral axis, as ``solve_leg_ik`` does) is made perpendicular to
   the thigh, and the shin's component along it is kept. With s_perp the shin part
   perpendicular to n, |ankle - hip|^2 = l1^2 + l2^2 + 2 l1 |s_perp| cos(phi), phi the signed
   bend about n (0 = straight, > 0 = flexed). d is clamped to
   [|l1 - l2| + eps, (l1 + l2) * max_extension] (exactly that range for ``hinge=None``; for a
   given hinge the geometric range of that hinge, scaled the same way), and phi is taken on
   the positive side, so the knee never straightens fully nor bends backwards.
2. **swing**: the whole leg turns about the hip by the shortest rotation taking the new
   hip->ankle direction onto the hip->target direction.
3. **pole** (only when ``pole``, a point (..., 3), is given): the leg turns about the
   hip->target axis until the knee lies in the plane (hip, target, pole), on the pole's side.
   Without a pole, step 2's shortest rotation keeps the knee in its current plane whenever
   the target lies in that plane, and moves it least otherwise; a pole equal to the current
   knee pins the plane (hip, target, current knee) exactly, but that plane is ill-conditioned
   when the leg is nearly straight, so the clip helper uses no pole.

The ankle reaches the target exactly (up to rounding) whenever d needed no clamping, and
otherwise lands on the hip->target ray at the clamped distance.

``solve_leg_ik(clip, side, ankle_target)`` applies it to the left or right leg of an SMPL22
``MotionClip`` (hinge = the knee's axis, fixed in the thigh's frame and carried by the hip's
global rotation): the hip and knee local rotations change, and the ankle's local rotation is
recomputed so the foot keeps its world orientation (the toes, a child of the foot, follow it
rigidly).

The knee's axis (``knee_hinge``) is measured on the clip rather than taken as SMPL's rest +Y:
a retargeted clip's thigh frames may carry any constant twist about the bone (Bandai Namco
walks through ``motion.retarget``: ~90 deg left, ~180 deg right), and with +Y assumed there the
IK bends knees sideways or backwards and ``knee_flexion`` reads a walk's knees as
hyper-extended. ``knee_flexion``, ``leg_reach`` and ``solve_leg_ik`` take ``hinge=None`` (measured,
the default), ``"rest"`` (SMPL's +Y) or a (3,) axis in the thigh's frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["IKResult", "two_bone_ik", "axis_angle_matrix", "shortest_rotation", "knee_hinge", "knee_flexion",
           "leg_reach", "solve_leg_ik", "LEG_JOINTS"]

LEG_JOINTS = {"left": (1, 4, 7), "right": (2, 5, 8)}  # hip, knee, ankle (SMPL22)
_EY = np.array([0.0, 1.0, 0.0])  # the body's left in the rest pose: the knee's flexion axis


class IKResult(NamedTuple):
    thigh_delta: np.ndarray  # (..., 3, 3) world-frame delta for the thigh (hip joint's global rotation)
    shin_delta: np.ndarray  # (..., 3, 3) world-frame delta for the shin (knee joint's global rotation)
    knee: np.ndarray  # (..., 3) new knee position
    ankle: np.ndarray  # (..., 3) new ankle position
    distance: np.ndarray  # (...) hip-ankle distance used (the clamped target distance)
    clamped: np.ndarray  # (...) bool: the target distance was out of range
    flexion: np.ndarray  # (...) new knee bend about the hinge, radians (> 0)
    thigh_rot: np.ndarray | None = None  # thigh_delta @ thigh_rot, when thigh_rot was given
    shin_rot: np.ndarray | None = None


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _normalize(v, eps: float = 1e-12):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0]


def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3) unit axes and (...) angles -> (..., 3, 3) rotations (Rodrigues)."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)[..., None, None]
    k = _skew(axis)
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _perpendicular(u):
    """A unit vector perpendicular to each unit u (..., 3)."""
    pick = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    return _normalize(np.cross(u, pick))[0]


def shortest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) the smallest rotation turning direction a onto direction b (unit or not)."""
    a = _normalize(np.asarray(a, dtype=np.float64))[0]
    b = _normalize(np.asarray(b, dtype=np.float64))[0]
    v = np.cross(a, b)
    c = _dot(a, b)
    k = _skew(v)
    near_flip = c < -1.0 + 1e-9
    scale = 1.0 / np.where(near_flip, 1.0, 1.0 + c)
    r = np.eye(3) + k + (k @ k) * scale[..., None, None]
    if np.any(near_flip):  # opposite directions: a half turn about any perpendicular axis
        flip = axis_angle_matrix(_perpendicular(a), np.full(a.shape[:-1], np.pi))
        r = np.where(near_flip[..., None, None], flip, r)
    return r


def _signed_angle(a, b, axis):
    """Angle from a to b about ``axis`` (all (..., 3); a, b perpendicular to the axis)."""
    return np.arctan2(_dot(np.cross(a, b), axis), _dot(a, b))


def two_bone_ik(hip, knee, ankle, target, pole=None, hinge=None, thigh_rot=None, shin_rot=None,
                eps: float = 1e-4, max_extension: float = 0.999) -> IKResult:
    """Analytic two-bone IK (see the module doc). All inputs broadcast over leading dims.

    hip, knee, ankle, target: (..., 3) world positions. pole: optional (..., 3) point the
    knee should point towards. hinge: optional (..., 3) knee axis (flexion = a positive
    rotation of the shin about it). thigh_rot, shin_rot: optional (..., 3, 3) current global
    rotations of the thigh (the hip joint) and the shin (the knee joint); when given, the
    result also carries the new ones. eps: metres kept off the fully folded distance;
    max_extension: fraction of the straight-leg reach the target distance is clamped to.
    """
    h, k, a, t = (np.asarray(v, dtype=np.float64) for v in (hip, knee, ankle, target))
    shape = np.broadcast_shapes(h.shape, k.shape, a.shape, t.shape)
    h, k, a, t = (np.broadcast_to(v, shape) for v in (h, k, a, t))
    thigh = k - h
    shin = a - k
    t_hat, l1 = _normalize(thigh)
    l2 = np.linalg.norm(shin, axis=-1)

    # ---- the hinge n, perpendicular to the thigh
    if hinge is None:
        n, nlen = _normalize(np.cross(t_hat, shin))
        straight = nlen < 1e-9 * np.maximum(l2, 1e-12)
        if np.any(straight):
            if pole is not None:
                alt = np.cross(t_hat, np.broadcast_to(np.asarray(pole, dtype=np.float64), shape) - h)
                alt, alen = _normalize(alt)
                alt = np.where((alen > 1e-12)[..., None], alt, _perpendicular(t_hat))
            else:
                alt = _perpendicular(t_hat)
            n = np.where(straight[..., None], alt, n)
    else:
        n0 = np.broadcast_to(np.asarray(hinge, dtype=np.float64), shape)
        n, nlen = _normalize(n0 - _dot(n0, t_hat)[..., None] * t_hat)
        n = np.where((nlen > 1e-12)[..., None], n, _perpendicular(t_hat))
    s_par = _dot(shin, n)[..., None] * n
    s_perp = shin - s_par
    sp_hat, l2p = _normalize(s_perp)

    # ---- step 1: bend the knee to the (clamped) target distance
    to_target = t - h
    d_want = np.linalg.norm(to_target, axis=-1)
    q = l1 * l1 + l2 * l2
    lo = np.sqrt(np.maximum(q - 2.0 * l1 * l2p, 0.0)) + eps  # = |l1 - l2| + eps for the bend-plane hinge
    hi = np.sqrt(q + 2.0 * l1 * l2p) * max_extension  # = (l1 + l2) * max_extension for it
    d = np.clip(d_want, lo, np.maximum(hi, lo))
    clamped = (d_want < lo) | (d_want > hi)
    cos_phi = np.clip((d * d - q) / np.maximum(2.0 * l1 * l2p, 1e-12), -1.0, 1.0)
    phi_new = np.arccos(cos_phi)  # in [0, pi]: the flexed side of the hinge
    phi_old = _signed_angle(t_hat, sp_hat, n)
    r_knee = axis_angle_matrix(n, phi_new - phi_old)
    shin1 = (r_knee @ shin[..., None])[..., 0]
    reach = thigh + shin1  # hip -> new ankle, length d

    # ---- step 2: swing the leg so the ankle lies on the hip -> target ray
    u, ulen = _normalize(to_target)
    u = np.where((ulen > 1e-12)[..., None], u, _normalize(reach)[0])
    r_swing = shortest_rotation(reach, u)

    # ---- step 3: turn about the hip -> target axis towards the pole
    if pole is not None:
        p = np.broadcast_to(np.asarray(pole, dtype=np.float64), shape) - h
        k2 = (r_swing @ thigh[..., None])[..., 0]
        k_perp = k2 - _dot(k2, u)[..., None] * u
        p_perp = p - _dot(p, u)[..., None] * u
        ok = (np.linalg.norm(k_perp, axis=-1) > 1e-9) & (np.linalg.norm(p_perp, axis=-1) > 1e-9)
        gamma = np.where(ok, _signed_angle(k_perp, p_perp, u), 0.0)
        r_swing = axis_angle_matrix(u, gamma) @ r_swing

    thigh_delta = r_swing
    shin_delta = r_swing @ r_knee
    new_knee = h + (thigh_delta @ thigh[..., None])[..., 0]
    new_ankle = h + d[..., None] * u
    out = IKResult(thigh_delta, shin_delta, new_knee, new_ankle, d, clamped, phi_new)
    if thigh_rot is not None:
        out = out._replace(thigh_rot=thigh_delta @ np.asarray(thigh_rot, dtype=np.float64))
    if shin_rot is not None:
        out = out._replace(shin_rot=shin_delta @ np.asarray(shin_rot, dtype=np.float64))
    return out


def knee_hinge(positions: np.ndarray, global_rot: np.ndarray, side: str, min_bend_deg: float = 10.0) -> np.ndarray:
    """(3,) unit knee flexion axis of a clip's leg, in the thigh's frame (the hip joint's global rotation).

    SMPL's convention puts it on the thigh's rest +Y (the body's left), but a retargeted clip
    need not follow it: its thigh frames may carry any constant twist about the bone (Bandai
    Namco walks on ``motion.retarget``: ~90 deg on the left thigh, ~180 deg on the right), while
    the knee still turns about one fixed axis of the thigh. So the axis is measured: the shin's
    direction in the thigh's frame sweeps a cone about the hinge as the knee bends, and the
    hinge is the normal of the plane fitted to those directions (when they sweep a clear arc:
    a walk's 0 - 70 deg does); otherwise the mean bend-plane normal thigh x shin (in the thigh's
    frame, over the frames bent more than ``min_bend_deg``); without any bend, the rest +Y. The
    sign is set anatomically, so that in the world the axis points to the body's left (the
    pelvis's rest +Y): flexion, the shin swinging backwards, is then a positive rotation about
    it whatever the clip does, and a hyper-extended knee still reads negative.
    positions (T, 22, 3), global_rot (T, 22, 3, 3) as from ``forward_kinematics``.
    """
    jh, jk, ja = LEG_JOINTS[side]
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 22, 3)
    rot = np.asarray(global_rot, dtype=np.float64).reshape(-1, 22, 3, 3)
    thigh = pos[:, jk] - pos[:, jh]
    shin = pos[:, ja] - pos[:, jk]
    axis = None
    u = _normalize(np.einsum("tji,tj->ti", rot[:, jh], shin))[0]  # the shin's direction in the thigh's frame
    if len(u) >= 3:
        w, v = np.linalg.eigh(np.cov(u.T))  # ascending
        if w[1] > 1e-4 and w[0] < 0.05 * w[1]:  # an arc, in a plane
            axis = v[:, 0]
    if axis is None:
        n = np.cross(thigh, shin)
        sin_b = np.linalg.norm(n, axis=-1) / np.maximum(
            np.linalg.norm(thigh, axis=-1) * np.linalg.norm(shin, axis=-1), 1e-12)
        bent = sin_b > np.sin(np.radians(min_bend_deg))
        if not bent.any():
            return _EY.copy()
        local = np.einsum("tji,tj->ti", rot[bent, jh], n[bent])  # |n| = l1 l2 sin(bend): a weight already
        # the bend normal flips where a knee hyper-extends: align every frame with the dominant line first
        axis = np.linalg.svd(local, full_matrices=False)[2][0]
        axis = np.sum(np.where((local @ axis)[:, None] < 0, -local, local), axis=0)
    axis = axis / max(np.linalg.norm(axis), 1e-12)
    left = rot[:, 0] @ _EY  # the body's left, per frame
    if np.median(np.einsum("tij,j,ti->t", rot[:, jh], axis, left)) < 0:
        axis = -axis
    return axis


def _hinge_world(global_rot, side, hinge):
    jh = LEG_JOINTS[side][0]
    return global_rot[:, jh] @ (_EY if hinge is None else np.asarray(hinge, dtype=np.float64))


def _resolve_hinge(positions, global_rot, side, hinge):
    """A thigh-frame hinge: measured (``knee_hinge``) for None or "auto", SMPL's rest +Y for "rest"."""
    if hinge is None or (isinstance(hinge, str) and hinge == "auto"):
        return knee_hinge(positions, global_rot, side)
    if isinstance(hinge, str):
        if hinge != "rest":
            raise ValueError(f"hinge must be None, 'auto', 'rest' or a (3,) thigh-frame axis, got {hinge!r}")
        return _EY.copy()
    return np.asarray(hinge, dtype=np.float64)


def knee_flexion(positions: np.ndarray, global_rot: np.ndarray, side: str, hinge=None) -> np.ndarray:
    """(T,) signed knee flexion in degrees of an SMPL22 pose sequence (0 = straight, < 0 = hyper-extended).

    The shin's angle from the thigh line about the knee's hinge (``hinge``: a (3,) axis in the
    thigh's frame; None / "auto" measures it with ``knee_hinge``, "rest" takes SMPL's rest +Y),
    carried by the hip joint's global rotation and made perpendicular to the thigh, counting only
    the shin's part perpendicular to that axis; positive when the shin bends backwards.
    positions (T, 22, 3), global_rot (T, 22, 3, 3) as from ``forward_kinematics``.
    """
    jh, jk, ja = LEG_JOINTS[side]
    hinge = _resolve_hinge(positions, global_rot, side, hinge)
    t_hat = _normalize(positions[:, jk] - positions[:, jh])[0]
    shin = positions[:, ja] - positions[:, jk]
    lat = _hinge_world(global_rot, side, hinge)
    n = _normalize(lat - _dot(lat, t_hat)[..., None] * t_hat)[0]
    sp = shin - _dot(shin, n)[..., None] * n
    return np.degrees(_signed_angle(t_hat, _normalize(sp)[0], n))


def leg_reach(positions: np.ndarray, global_rot: np.ndarray, side: str, max_extension: float = 0.999,
              hinge=None) -> np.ndarray:
    """(T,) the largest hip-ankle distance ``solve_leg_ik`` can give that leg, per frame.

    The same range as ``two_bone_ik`` with the knee's hinge (``hinge`` as for ``knee_flexion``):
    the shin's part along the hinge is kept, so the reach is
    sqrt(l1^2 + l2^2 + 2 l1 |s_perp|) * max_extension.
    """
    jh, jk, ja = LEG_JOINTS[side]
    hinge = _resolve_hinge(positions, global_rot, side, hinge)
    thigh = positions[:, jk] - positions[:, jh]
    shin = positions[:, ja] - positions[:, jk]
    t_hat, l1 = _normalize(thigh)
    lat = _hinge_world(global_rot, side, hinge)
    n = _normalize(lat - _dot(lat, t_hat)[..., None] * t_hat)[0]
    l2 = np.linalg.norm(shin, axis=-1)
    l2p = np.linalg.norm(shin - _dot(shin, n)[..., None] * n, axis=-1)
    return np.sqrt(l1 * l1 + l2 * l2 + 2.0 * l1 * l2p) * max_extension


def solve_leg_ik(clip, side: str, ankle_target: np.ndarray, pole: np.ndarray | None = None,
                 keep_foot: bool = True, positions=None, global_rot=None, hinge=None, **opts):
    """A copy of ``clip`` whose ``side`` ("left"/"right") ankle is moved onto ``ankle_target`` (T, 3).

    The hip and knee local rotations are replaced; with ``keep_foot`` the ankle's local
    rotation is recomputed so the foot keeps its world orientation. The knee hinge is a fixed
    axis of the thigh: ``hinge`` (3,) in the thigh's frame, None / "auto" = measured from the
    clip (``knee_hinge``; SMPL's rest +Y when the leg never bends), "rest" = the rest +Y.
    ``positions`` / ``global_rot`` (from ``clip``'s forward kinematics)
    may be passed to skip that step; they must belong to ``clip`` as given (the other leg is
    independent, so both legs may be solved from one forward-kinematics pass). ``opts`` go to
    ``two_bone_ik`` (eps, max_extension). Returns (new clip, ``IKResult``).
    """
    from scenic_usd.body.kinematics import forward_kinematics

    if positions is None or global_rot is None:
        positions, global_rot = forward_kinematics(clip.root_pos, clip.local_rot)
    jh, jk, ja = LEG_JOINTS[side]
    hinge = _resolve_hinge(positions, global_rot, side, hinge)
    res = two_bone_ik(positions[:, jh], positions[:, jk], positions[:, ja], ankle_target, pole=pole,
                      hinge=_hinge_world(global_rot, side, hinge), thigh_rot=global_rot[:, jh],
                      shin_rot=global_rot[:, jk], **opts)
    out = clip.copy()
    swap = lambda r: np.swapaxes(r, -1, -2)  # noqa: E731
    out.local_rot[:, jh] = swap(global_rot[:, 0]) @ res.thigh_rot
    out.local_rot[:, jk] = swap(res.thigh_rot) @ res.shin_rot
    if keep_foot:
        out.local_rot[:, ja] = swap(res.shin_rot) @ global_rot[:, ja]
    return out, res
