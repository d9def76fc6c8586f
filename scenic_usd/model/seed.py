"""The first seed of a rollout: a standing pose taken from the training data, never the T-pose.

A rollout needs ``k`` = 10 seed frames before its first window. The rest pose (every joint
rotation the identity) is a T-pose no clip in the data holds, so the model's first window
spent about 10 frames dropping the arms. Instead the model ships a *standing seed*: the
medoid of the training windows labelled ``stand`` (their first ``k`` frames; the window
nearest, in joint rotations and pelvis height, to all others), computed by ``scenic-usd
train`` when it exports the model (``standing_seed``) and stored in the bundle.

The seed is kept in its own *seed frame*: the ground point below the last seed frame's pelvis
at the origin, its heading along +X. ``place_seed`` moves it to the character's start; a
model exported before the standing seed existed gets ``arms_down_seed``, the rest pose with
the arms lowered to the sides, so no output frame is a T-pose there either.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

from scenic_usd.body.rotations import matrix_to_rotation_6d
from scenic_usd.model.features import N_JOINTS, Frame, from_canonical, to_canonical, window_frame

MAX_CANDIDATES = 512  # medoid over at most this many windows (O(n^2) distances)
MIN_STAND_WINDOWS = 8  # fewer stand windows than this: use the stillest windows instead
STILL_FRACTION = 0.05
LEFT_SHOULDER, RIGHT_SHOULDER = 16, 17
ARMS_DOWN_DEG = 75.0  # how far the fallback lowers each arm from the T-pose


def standing_seed(root_pos: np.ndarray, rot6d: np.ndarray, ground_z: Callable[[np.ndarray], np.ndarray],
                  labels: np.ndarray | None, stand_label: int | None, n_seed: int,
                  allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(root_pos (k, 3), rot6d (k, 22, 6)) of the medoid standing window, in its seed frame.

    root_pos (W, N, 3), rot6d (W, N, 22, 6): training windows (world); ground_z(indices) -> the
    ground height below frame ``k - 1`` of those windows; labels (W, N) class ids and ``stand_label``
    the id of ``stand`` (None: no such class); allowed (W,) bool: the windows it may come from
    (default all). Candidates are the allowed windows whose first ``k`` frames are all
    ``stand``; with fewer than ``MIN_STAND_WINDOWS`` of them, the 5% of allowed windows whose
    pelvis moves least over those frames.
    """
    k = n_seed
    pos, rot = root_pos[:, :k], rot6d[:, :k]
    ok = np.ones(len(pos), bool) if allowed is None else np.asarray(allowed, bool)
    idx = np.array([], np.int64)
    if labels is not None and stand_label is not None:
        idx = np.flatnonzero((labels[:, :k] == stand_label).all(1) & ok)
    if len(idx) < MIN_STAND_WINDOWS:
        travel = np.linalg.norm(np.diff(pos, axis=1), axis=-1).sum(1)
        pool = np.flatnonzero(ok)
        idx = pool[np.argsort(travel[pool])[:max(MIN_STAND_WINDOWS, int(len(pool) * STILL_FRACTION))]]
    if len(idx) > MAX_CANDIDATES:  # evenly spread, deterministic
        idx = idx[np.linspace(0, len(idx) - 1, MAX_CANDIDATES).round().astype(np.int64)]
    p = torch.from_numpy(np.ascontiguousarray(pos[idx], np.float32))
    r = torch.from_numpy(np.ascontiguousarray(rot[idx], np.float32))
    frame = window_frame(p, r, torch.from_numpy(np.asarray(ground_z(idx), np.float32)), k - 1)
    pc, rc = to_canonical(p, r, frame)
    # distance: all joint rotations and the pelvis height, over the k frames
    feat = torch.cat([rc.flatten(1), 4.0 * pc[..., 2]], 1).double()
    medoid = int(torch.cdist(feat, feat).sum(1).argmin())
    return pc[medoid].numpy(), rc[medoid].numpy()


def arms_down_seed(n_seed: int, pelvis_height: float) -> tuple[np.ndarray, np.ndarray]:
    """The fallback seed: the rest pose with both arms lowered by ``ARMS_DOWN_DEG``, standing
    still in the seed frame (SMPL's rest has the arms along +-Y, its front along +X)."""
    rot = np.tile(np.eye(3, dtype=np.float32), (n_seed, N_JOINTS, 1, 1))
    a = math.radians(ARMS_DOWN_DEG)
    c, s = math.cos(a), math.sin(a)
    # about the forward axis (+X): -a takes the left arm (+Y) down towards -Z, +a the right one
    rot[:, LEFT_SHOULDER] = [[1, 0, 0], [0, c, s], [0, -s, c]]
    rot[:, RIGHT_SHOULDER] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    pos = np.zeros((n_seed, 3), np.float32)
    pos[:, 2] = pelvis_height
    return pos, matrix_to_rotation_6d(torch.from_numpy(rot)).numpy()


def place_seed(seed_pos: np.ndarray, seed_rot6d: np.ndarray, start, heading_deg: float):
    """A seed in its seed frame -> world tensors (k, 3), (k, 22, 6): its last frame standing on
    the ground point ``start`` (x, y, z), facing ``heading_deg``."""
    frame = Frame(torch.tensor([start], dtype=torch.float32), torch.tensor([math.radians(heading_deg)]))
    pos, rot = from_canonical(torch.from_numpy(seed_pos)[None], torch.from_numpy(seed_rot6d)[None], frame)
    return pos[0], rot[0]
