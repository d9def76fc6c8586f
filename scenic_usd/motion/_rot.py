"""Small numpy rotation helpers shared by the motion modules (the math lives in body.rotations)."""

from __future__ import annotations

import numpy as np

from scenic_usd.body.rotations import matrix_to_quaternion, quaternion_slerp, quaternion_to_matrix


def yaw_matrix(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +Z (x towards y)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_angle(angle: float) -> float:
    """``angle`` in [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def resample_times(num_frames: int, fps: float, new_fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Source frame times and the new sample times covering the same span.

    The new clip starts at the first frame and has ``floor((T - 1) * new_fps / fps) + 1`` frames,
    so 121 frames at 120 fps (1 s) become 31 at 30 fps; it never extrapolates past the last frame.
    """
    if fps <= 0 or new_fps <= 0:
        raise ValueError(f"fps must be positive, got {fps} -> {new_fps}")
    src_t = np.arange(num_frames) / fps
    if num_frames == 0:
        return src_t, src_t.copy()
    n = int(np.floor((num_frames - 1) * new_fps / fps + 1e-6)) + 1
    return src_t, np.arange(n) / new_fps


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """(T, ..., 4) with the sign of each frame flipped to agree with the previous one."""
    q = q.copy()
    for t in range(1, q.shape[0]):
        flip = (q[t] * q[t - 1]).sum(-1) < 0
        q[t][flip] *= -1
    return q


def resample_rotations(rot: np.ndarray, fps: float, new_t: np.ndarray) -> np.ndarray:
    """(T, ..., 3, 3) rotations sampled at ``k / fps`` -> (len(new_t), ..., 3, 3) by slerp."""
    t_src = rot.shape[0]
    if t_src == 1:
        return np.repeat(rot, len(new_t), axis=0)
    pos = np.clip(new_t * fps, 0, t_src - 1)
    i0 = np.minimum(np.floor(pos).astype(int), t_src - 2)
    w = pos - i0
    q = matrix_to_quaternion(np.ascontiguousarray(rot))
    wb = w.reshape((-1,) + (1,) * (q.ndim - 2))
    qs = quaternion_slerp(q[i0], q[i0 + 1], np.broadcast_to(wb, q[i0].shape[:-1]).copy())
    return quaternion_to_matrix(qs)


def nearest_frames(num_frames: int, fps: float, new_t: np.ndarray) -> np.ndarray:
    """Index of the source frame nearest each new time (for labels, texts, contacts)."""
    return np.clip(np.rint(new_t * fps).astype(int), 0, max(num_frames - 1, 0))


def wahba(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The rotation R minimizing sum w_k |R src_k - dst_k|^2 (Kabsch/SVD), (K, 3) unit vectors."""
    b = (weights[:, None, None] * dst[:, :, None] * src[:, None, :]).sum(0)
    u, _, vt = np.linalg.svd(b)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def normalize(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)
