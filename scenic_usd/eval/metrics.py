"""Motion metrics of SCENIC's Table 1 that need no learned features, on plain arrays.

Conventions: metres, Z up, frames at ``fps`` (30). Joint positions come from
``forward_kinematics``; the scene is anything with ``height_below`` and
``penetration_depth`` (a ``SurfaceField``). Reported in centimetres and radians as the paper
does. Each formula is in its function's docstring.
"""

from __future__ import annotations

import numpy as np

from scenic_usd.body.skeleton import FOOT_JOINTS  # left heel (ankle), right heel, left toe (foot), right toe
from scenic_usd.motion.contacts import SMPL_FOOT_HEIGHTS

# joint heights above the sole: the values the dataset's contacts and terrain fitting use
SOLE_HEIGHTS = np.asarray(SMPL_FOOT_HEIGHTS, dtype=np.float64)


def soles(joints: np.ndarray) -> np.ndarray:
    """(T, 22, 3) joints -> (T, 4, 3) heel and toe sole points (joints lowered by their rest height)."""
    p = np.asarray(joints, dtype=np.float64)[:, list(FOOT_JOINTS)].copy()
    p[..., 2] -= SOLE_HEIGHTS
    return p


def penetration_cm(body_points: np.ndarray, surface, max_depth: float = 0.5) -> float:
    """Penetration of the body into the scene, in cm: per frame the depth of the deepest
    body-proxy surface point, averaged over frames.

    ``body_points`` (T, P, 3). depth = ``surface.penetration_depth`` (distance below the nearest
    upward surface above the point, 0 when above it). The per-frame maximum rather than the
    mean over all points is reported because the mean dilutes a foot sunk into a step with the
    hundreds of points of a body that is clear of the scene: a body standing 5 cm too low
    scores 5 cm here, not a fraction of a millimetre.
    """
    d = surface.penetration_depth(np.asarray(body_points, dtype=np.float64), max_depth=max_depth)
    return float(np.mean(d.max(axis=-1)) * 100.0)


def contact_distance_cm(joints: np.ndarray, contacts: np.ndarray, surface, search_up: float = 0.3) -> float:
    """Mean distance of the heel and toe soles to the scene on frames where they are in contact, in cm.

    distance = |sole z - height of the surface below it| for every (frame, foot) with contact
    > 0.5; mean over those. NaN when no foot is ever in contact.
    """
    p = soles(joints)
    c = np.asarray(contacts) > 0.5
    if not c.any():
        return float("nan")
    ground = surface.height_below(p + [0.0, 0.0, search_up])
    gap = np.abs(p[..., 2] - ground)[c]
    return float(np.nanmean(gap) * 100.0)


def goal_offsets(root_pos: np.ndarray, heading_rad: np.ndarray, goal_xy, goal_heading_rad: float) -> tuple[float, float]:
    """(position offset in cm, rotation offset in rad) at arrival: the last frame.

    position = horizontal distance of the root to the goal; rotation = |wrap(heading - goal)|.
    """
    root = np.asarray(root_pos, dtype=np.float64)
    pos = float(np.linalg.norm(root[-1, :2] - np.asarray(goal_xy, dtype=np.float64)) * 100.0)
    diff = (float(np.asarray(heading_rad)[-1]) - goal_heading_rad + np.pi) % (2 * np.pi) - np.pi
    return pos, abs(diff)


def foot_skate_cm(joints: np.ndarray, ground: float | np.ndarray = 0.0, h_thresh: float = 0.03) -> float:
    """DART's foot skate, in cm per frame.

    For each toe (SMPL feet 10, 11) below ``h_thresh`` (3 cm) above the ground, its horizontal
    displacement between frames is weighted by (2 - 2^(h / h_thresh)), which is 1 on the
    ground and 0 at 3 cm; mean over all toe-frame pairs (zero weight above the threshold).
    """
    toes = soles(joints)[:, 2:]  # (T, 2, 3)
    h = toes[..., 2] - np.asarray(ground)
    disp = np.linalg.norm(np.diff(toes[..., :2], axis=0), axis=-1)  # (T-1, 2)
    hh = np.maximum(h[1:], 0.0)
    w = np.where(hh < h_thresh, 2.0 - 2.0 ** (hh / h_thresh), 0.0)
    return float(np.mean(disp * w) * 100.0)


def jerk(joints: np.ndarray, fps: float = 30.0) -> float:
    """Mean magnitude of the third time derivative of joint positions, in m/s^3."""
    j = np.diff(np.asarray(joints, dtype=np.float64), n=3, axis=0) * fps**3
    return float(np.mean(np.linalg.norm(j, axis=-1)))
