"""Foot contacts (heel and toe) from height above the ground and speed.

A foot point k (left heel = ankle, right heel, left toe = foot joint, right toe) is in contact
at frame t when both hold:

* **height**: ``z_k(t) - ground(x_k, y_k) - height_k < height_tol`` (default 3 cm), where
  ``height_k`` is how high the joint sits above the sole when the foot is flat on the ground.
  SCENIC's code uses 5.3 cm for the heel and 4.3 cm for the toe (``SCENIC_FOOT_HEIGHTS``). The
  SMPL neutral body (PHC's MuJoCo model, data README ``smpl/``) has its ankle 7.0 cm and its
  foot joint 1.45 cm above the sole (``SMPL_FOOT_HEIGHTS``), and that is the default, because
  every ``MotionClip`` is SMPL22: measured on retargeted walks (PFNN LocomotionFlat04, CMU
  16_01, TerrainRLSim 0007_Walking001, DeepMimic walk), SCENIC's numbers leave the SMPL heel in
  contact on 0-4 % of the frames, SMPL's on 37-80 % (toes ~50 % either way). Pass
  ``heights=SCENIC_FOOT_HEIGHTS`` for SCENIC's exact rule on its own skeleton, or
  ``heights="auto"`` for a foreign skeleton on flat ground: each point type (heels, toes) then
  stands at its own 5th-percentile height over the clip.
* **speed**: the joint's 3-D speed (central differences) is below ``speed`` metres per frame
  *at 30 fps* (default 1.5 cm/frame = 0.45 m/s); other frame rates are converted, so the
  threshold is a real speed and 120 fps data is not 4x stricter.

The ground is a constant height, a callable ``ground(xy) -> z`` for terrain (vectorised:
(N, 2) -> (N,)), or None: a per-clip estimate, the ``ground_percentile`` (5 %) of the lowest
sole height over the four points, ``min_k(z_k - height_k)``, which also absorbs a constant
error in ``heights``. On uneven terrain pass the terrain.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["SCENIC_FOOT_HEIGHTS", "SMPL_FOOT_HEIGHTS", "SPEED_PER_FRAME_30FPS", "foot_contacts", "estimate_ground"]

SCENIC_FOOT_HEIGHTS = (0.053, 0.053, 0.043, 0.043)  # heel, heel, toe, toe (metres)
SMPL_FOOT_HEIGHTS = (0.070, 0.070, 0.0145, 0.0145)
SPEED_PER_FRAME_30FPS = 0.015  # metres per frame at 30 fps


def estimate_ground(feet: np.ndarray, heights=SMPL_FOOT_HEIGHTS, percentile: float = 5.0) -> float:
    """Constant ground height of a clip: a low percentile of the lowest per-frame sole height."""
    sole = feet[..., 2] - np.asarray(heights)[None, :]
    return float(np.percentile(sole.min(axis=1), percentile))


def foot_contacts(
    feet: np.ndarray,
    fps: float,
    ground: float | Callable[[np.ndarray], np.ndarray] | None = None,
    heights=SMPL_FOOT_HEIGHTS,
    height_tol: float = 0.03,
    speed: float = SPEED_PER_FRAME_30FPS,
    ground_percentile: float = 5.0,
) -> np.ndarray:
    """(T, 4, 3) foot points (heel L, heel R, toe L, toe R) -> (T, 4) contacts in {0., 1.}."""
    feet = np.asarray(feet, dtype=np.float64)
    if feet.ndim != 3 or feet.shape[1:] != (4, 3):
        raise ValueError(f"feet must be (T, 4, 3), got {feet.shape}")
    t = feet.shape[0]
    if t == 0:
        return np.zeros((0, 4))
    if isinstance(heights, str):
        if heights != "auto":
            raise ValueError(f"heights must be 4 numbers or 'auto', got {heights!r}")
        heel = np.percentile(feet[:, :2, 2], ground_percentile)
        toe = np.percentile(feet[:, 2:, 2], ground_percentile)
        base = min(heel, toe)
        heights = np.array([heel - base, heel - base, toe - base, toe - base])
    heights = np.asarray(heights, dtype=np.float64)
    if ground is None:
        g = np.full((t, 4), estimate_ground(feet, heights, ground_percentile))
    elif callable(ground):
        g = np.asarray(ground(feet[..., :2].reshape(-1, 2)), dtype=np.float64).reshape(t, 4)
    else:
        g = np.full((t, 4), float(ground))
    low = (feet[..., 2] - g - heights[None, :]) < height_tol
    if t > 1:
        vel = np.gradient(feet, axis=0)  # metres per frame at this fps
        spd = np.linalg.norm(vel, axis=-1) * (fps / 30.0)  # the same speed, per 30 fps frame
    else:
        spd = np.zeros((t, 4))
    slow = spd < speed
    return (low & slow).astype(np.float64)
