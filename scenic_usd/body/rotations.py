"""Batched rotation conversions, in the spirit of PyTorch3D's ``rotation_conversions``.

Representations (``...`` = any batch shape, broadcast where two inputs meet):

* axis-angle ``(..., 3)``: unit axis times angle in radians.
* quaternion ``(..., 4)`` in **(w, x, y, z)** order, scalar first (scipy uses (x, y, z, w)!).
  Functions that *return* quaternions standardize them to ``w >= 0`` unless said otherwise.
* rotation matrix ``(..., 3, 3)``, acting on column vectors: ``v' = R @ v``.
* 6D ``(..., 6)``: the first two **rows** of the matrix, flattened, exactly as PyTorch3D
  (Zhou et al. 2019) -- continuous, so a network can regress it.
* Euler angles ``(..., 3)`` in radians, with a scipy-style order string (see ``euler_to_matrix``).

Everything is written in torch (differentiable, dtype and device preserved, finite
gradients at angle 0). Every function also accepts numpy arrays and then returns numpy
(``numpy_in_out``); that is the only numpy path.
"""

from __future__ import annotations

import numpy as np
import torch

from scenic_usd.body._arrays import numpy_in_out

# Below this squared angle the closed forms lose precision (and sqrt has no gradient at 0),
# so we switch to Taylor series in theta^2, which are exact to ~1e-20 there.
_SMALL_SQ = 1e-6


def _safe_sqrt_where(x_sq: torch.Tensor, small: torch.Tensor) -> torch.Tensor:
    # sqrt(x) where x is not small, 1 elsewhere: the unused torch.where branch must not
    # produce inf/NaN gradients, or they leak through (0 * inf = NaN).
    return torch.sqrt(torch.where(small, torch.ones_like(x_sq), x_sq))


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix: skew(a) @ b == a x b."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


# --------------------------------------------------------------------------- axis-angle


@numpy_in_out
def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3) matrix, by Rodrigues: R = I + a K + b K^2."""
    th2 = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = th2 < _SMALL_SQ
    th = _safe_sqrt_where(th2, small)
    # a = sin(t)/t, b = (1 - cos t)/t^2 written as 2 sin^2(t/2)/t^2 to avoid cancellation.
    a = torch.where(small, 1 - th2 / 6 + th2 * th2 / 120, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24 + th2 * th2 / 720, 2 * torch.sin(th / 2) ** 2 / (th * th))
    k = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * k + b * (k @ k)


@numpy_in_out
def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 4) quaternion (w, x, y, z), w >= 0 for angles <= pi."""
    th2 = (axis_angle * axis_angle).sum(-1, keepdim=True)
    small = th2 < _SMALL_SQ
    th = _safe_sqrt_where(th2, small)
    w = torch.where(small, 1 - th2 / 8 + th2 * th2 / 384, torch.cos(th / 2))
    s = torch.where(small, 0.5 - th2 / 48 + th2 * th2 / 3840, torch.sin(th / 2) / th)  # sin(t/2)/t
    return torch.cat([w, axis_angle * s], dim=-1)


@numpy_in_out
def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z), any sign -> (..., 3) axis-angle with angle in [0, pi]."""
    q = standardize_quaternion(quaternion)
    w, xyz = q[..., :1], q[..., 1:]
    n2 = (xyz * xyz).sum(-1, keepdim=True)
    small = n2 < _SMALL_SQ * _SMALL_SQ  # |xyz| < 1e-6, i.e. angle < ~2e-6
    n = _safe_sqrt_where(n2, small)
    # angle / |xyz| = 2 atan2(n, w) / n  ->  2/w (1 - n^2 / (3 w^2)) as n -> 0.
    f = torch.where(small, 2 / w * (1 - n2 / (3 * w * w)), 2 * torch.atan2(n, w) / n)
    return xyz * f


@numpy_in_out
def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3) axis-angle, angle in [0, pi]; via the quaternion, robust near pi."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


# --------------------------------------------------------------------------- quaternions


@numpy_in_out
def standardize_quaternion(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) -> (..., 4): pick the sign with w >= 0 (q and -q are the same rotation)."""
    return torch.where(quaternion[..., :1] < 0, -quaternion, quaternion)


@numpy_in_out
def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z), need not be unit -> (..., 3, 3) matrix."""
    w, x, y, z = quaternion.unbind(-1)
    s = 2.0 / (quaternion * quaternion).sum(-1)  # dividing by |q|^2 normalizes for free
    m = [
        1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
        s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
        s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(m, dim=-1).reshape(quaternion.shape[:-1] + (3, 3))


@numpy_in_out
def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion (w, x, y, z), w >= 0.

    Shepperd's method: of the four ways to read q off R, use the one whose divisor
    (2 |w|, 2 |x|, 2 |y| or 2 |z|) is largest -- at least 1, so no precision loss near pi.
    """
    m = matrix
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2 (for an exact rotation matrix).
    sq4 = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1
    ).clamp(min=0)
    # Row i is 4 q_i * (w, x, y, z).
    cand = torch.stack(
        [
            torch.stack([sq4[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, sq4[..., 1], m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, sq4[..., 2], m12 + m21], dim=-1),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, sq4[..., 3]], dim=-1),
        ],
        dim=-2,
    )
    best = sq4.argmax(-1, keepdim=True)  # (..., 1)
    row = torch.take_along_dim(cand, best[..., None], dim=-2)[..., 0, :]
    # The chosen 4 q_i^2 is >= 1, so this sqrt is far from 0 (finite gradient).
    denom = 2 * torch.sqrt(torch.take_along_dim(sq4, best, dim=-1))
    return standardize_quaternion(row / denom)


@numpy_in_out
def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) quaternions: the rotation "b, then a".

    quaternion_to_matrix(a * b) == quaternion_to_matrix(a) @ quaternion_to_matrix(b).
    Not standardized (the raw product, so w may be negative).
    """
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


@numpy_in_out
def quaternion_invert(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternion -> its inverse, the conjugate (w, -x, -y, -z)."""
    return quaternion * quaternion.new_tensor([1.0, -1.0, -1.0, -1.0])


@numpy_in_out
def quaternion_apply(quaternion: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Rotate (..., 3) points by (..., 4) unit quaternions: v + 2w (u x v) + 2 u x (u x v)."""
    batch = torch.broadcast_shapes(quaternion.shape[:-1], points.shape[:-1])
    v = points.expand(batch + (3,))
    w, u = quaternion[..., :1].expand(batch + (1,)), quaternion[..., 1:].expand(batch + (3,))
    uv = torch.linalg.cross(u, v, dim=-1)
    return v + 2 * (w * uv + torch.linalg.cross(u, uv, dim=-1))


@numpy_in_out
def quaternion_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation along the shortest arc; returns unit (..., 4).

    q0, q1: (..., 4) unit quaternions. t: float or (...) in [0, 1] (0 gives q0, 1 gives q1
    or -q1, the same rotation).
    """
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)  # q and -q are one rotation; take the short way
    dot = dot.abs().clamp(max=1.0)
    # Nearly equal quaternions: sin(theta) -> 0, so fall back to a normalized lerp.
    near = dot > 0.9995
    theta = torch.acos(torch.where(near, torch.zeros_like(dot), dot))
    sin_theta = torch.where(near, torch.ones_like(dot), torch.sin(theta))
    w0 = torch.where(near, 1 - t, torch.sin((1 - t) * theta) / sin_theta)
    w1 = torch.where(near, t, torch.sin(t * theta) / sin_theta)
    q = w0 * q0 + w1 * q1
    return q / q.norm(dim=-1, keepdim=True)


# --------------------------------------------------------------------------- 6D


@numpy_in_out
def matrix_to_rotation_6d(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two rows, flattened (PyTorch3D convention)."""
    return matrix[..., :2, :].reshape(matrix.shape[:-2] + (6,))


@numpy_in_out
def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6), any two non-parallel rows -> (..., 3, 3) by Gram-Schmidt on the rows."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-2)


def rotation_6d_to_matrix_with_pullback(d6: torch.Tensor):
    """``rotation_6d_to_matrix`` (torch only) and its pullback: ``pullback(g)`` maps the gradient
    g (..., 3, 3) of a loss with respect to the matrices to its gradient with respect to d6
    (..., 6), in closed form (for a caller that runs its backward by hand, the guidance step).

    With b1 = a1 / |a1|, u = a2 - (b1 . a2) b1, b2 = u / |u| and b3 = b1 x b2, the adjoints are
    taken in reverse: b3 gives b2 x g3 to b1 and g3 x b1 to b2; a unit vector's adjoint is its
    gradient's part orthogonal to it, over the length it was divided by."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    n1 = a1.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    b1 = a1 / n1
    proj = (b1 * a2).sum(-1, keepdim=True)
    u = a2 - proj * b1
    nu = u.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    b2 = u / nu
    b3 = torch.linalg.cross(b1, b2, dim=-1)

    def pullback(g: torch.Tensor) -> torch.Tensor:
        g1, g2, g3 = g.unbind(-2)
        g1 = g1 + torch.linalg.cross(b2, g3, dim=-1)
        g2 = g2 + torch.linalg.cross(g3, b1, dim=-1)
        gu = (g2 - (g2 * b2).sum(-1, keepdim=True) * b2) / nu
        g_a2 = gu - (gu * b1).sum(-1, keepdim=True) * b1
        g1 = g1 - (gu * b1).sum(-1, keepdim=True) * a2 - proj * gu
        g_a1 = (g1 - (g1 * b1).sum(-1, keepdim=True) * b1) / n1
        return torch.cat([g_a1, g_a2], -1)

    return torch.stack([b1, b2, b3], dim=-2), pullback


# --------------------------------------------------------------------------- Euler


def _axis_rotation(axis: str, angle: torch.Tensor) -> torch.Tensor:
    """(...) angles -> (..., 3, 3) rotation about one of "X", "Y", "Z"."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    rows = {
        "X": (one, zero, zero, zero, c, -s, zero, s, c),
        "Y": (c, zero, s, zero, one, zero, -s, zero, c),
        "Z": (c, -s, zero, s, c, zero, zero, zero, one),
    }[axis]
    return torch.stack(rows, dim=-1).reshape(angle.shape + (3, 3))


@numpy_in_out
def euler_to_matrix(angles: torch.Tensor, order: str = "ZYX") -> torch.Tensor:
    """(..., 3) Euler angles in radians -> (..., 3, 3), with scipy's order rule.

    Upper case = intrinsic (rotating axes): "ZYX" is R = Rz(a0) @ Ry(a1) @ Rx(a2). That is
    what a BVH channel list "Zrotation Yrotation Xrotation" means, angles in that order.
    Lower case = extrinsic (fixed axes): "xyz" is R = Rz(a2) @ Ry(a1) @ Rx(a0).
    Any of the 12 orders, including repeated-axis ones like "ZXZ".
    """
    if len(order) != 3 or not (set(order) <= set("XYZ") or set(order) <= set("xyz")):
        raise ValueError(f"order must be 3 letters from XYZ (intrinsic) or xyz (extrinsic), got {order!r}")
    if order[0].upper() == order[1].upper() or order[1].upper() == order[2].upper():
        raise ValueError(f"consecutive axes must differ, got {order!r}")
    mats = [_axis_rotation(ax.upper(), angles[..., i]) for i, ax in enumerate(order)]
    if order.isupper():
        return mats[0] @ mats[1] @ mats[2]
    return mats[2] @ mats[1] @ mats[0]


# --------------------------------------------------------------------------- polar


def nearest_rotation(a: np.ndarray) -> np.ndarray:
    """Nearest rotation(s) to (..., 3, 3) matrices (scale and shear removed: the polar factor, by SVD,
    with the sign fixed so the result is a rotation, not a reflection). numpy in, numpy out."""
    gram = np.swapaxes(a, -1, -2) @ a
    if np.abs(gram - np.eye(3)).max() < 1e-5 and np.all(np.linalg.det(a) > 0):
        return a.copy()  # already rotations (unit scales): skip the SVD
    u, _, vt = np.linalg.svd(a)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt
