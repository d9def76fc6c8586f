"""Motion features, canonicalisation and normalisation (SCENIC section 3.1).

Canonical frames
----------------
A :class:`Frame` is a ground-plane frame in the world: ``origin`` (x, y, z) and ``heading``
(radians, counter-clockwise from +X). Going *into* a frame subtracts the origin and rotates by
``-heading`` about Z, so the frame's heading becomes +X and its height becomes 0.

* **Goal-centric** (the paper, ``canonicalization=True``): the frame of the current sub-goal.
  Origin = the goal's (x, y) and the *ground* height under it, heading = the goal heading.
  For a training window the goal is its last frame: the root's (x, y), the terrain height
  under it (read from the window's patch) and the pelvis heading. The motion then ends at the
  origin facing +X, and every height (root, scene) is relative to the goal's ground.
* **First-frame** (ablation, ``canonicalization=False``): the frame of the window's first
  frame (root x, y, ground under it, pelvis heading); the goal is then given to the model
  explicitly as ``goal_vector`` (its x, y, z, cos, sin of its heading in that frame).

The heading of a pose is the yaw of the pelvis forward axis, i.e. of ``R_root @ +X``.

Per-frame features (``FEATURE_DIM`` = 139)
------------------------------------------
``[0:132]``  22 local joint rotations in 6D (first two matrix rows, joint-major); joint 0 (the
             root) is expressed in the canonical frame, the others are parent-relative and
             unchanged by canonicalisation.
``[132:135]`` root (pelvis) translation in the canonical frame, metres.
``[135:139]`` foot contacts (left heel, right heel, left toe, right toe), 0/1.

:class:`Normalizer` stores the per-dimension mean and std of these features over the training
set (computed once by the training loop, saved in the model file) and maps to and from the
unit-scale space the diffusion works in.

Everything is torch (differentiable, batched over leading dimensions); numpy arrays in give
numpy arrays out where marked with ``numpy_in_out``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from scenic_usd.body._arrays import numpy_in_out
from scenic_usd.body.rotations import rotation_6d_to_matrix
from scenic_usd.body.skeleton import FOOT_JOINTS

N_JOINTS = 22
N_FRAMES = 40  # frames per window
N_SEED = 10  # clean seed (past) frames at the start of a window
ROT_SLICE = slice(0, 6 * N_JOINTS)  # 0:132
ROOT_ROT_SLICE = slice(0, 6)
ROOT_POS_SLICE = slice(132, 135)
CONTACT_SLICE = slice(135, 139)
FEATURE_DIM = 139
GOAL_DIM = 5  # x, y, z, cos(heading), sin(heading) in the reference frame
CONTACT_JOINTS = FOOT_JOINTS  # left ankle (heel), right ankle, left foot (toe), right foot


@dataclass
class Frame:
    """A canonical frame: ``origin`` (..., 3) and ``heading`` (...) radians, torch tensors."""

    origin: torch.Tensor
    heading: torch.Tensor

    def __post_init__(self):
        self.origin = torch.as_tensor(self.origin)
        self.heading = torch.as_tensor(self.heading, dtype=self.origin.dtype, device=self.origin.device)

    def to(self, *args, **kwargs) -> "Frame":
        return Frame(self.origin.to(*args, **kwargs), self.heading.to(*args, **kwargs))

    def __getitem__(self, idx) -> "Frame":
        return Frame(self.origin[idx], self.heading[idx])

    @classmethod
    def cat(cls, frames) -> "Frame":
        """Frames of several windows as one batch (along the first axis)."""
        return cls(torch.cat([f.origin for f in frames]), torch.cat([f.heading for f in frames]))

    # -- points and directions
    def points_to_local(self, p: torch.Tensor) -> torch.Tensor:
        """World (..., M, 3) -> frame coordinates; the frame broadcasts over M."""
        d = p - self.origin[..., None, :]
        return rotate_z(d, -self.heading[..., None])

    def points_to_world(self, p: torch.Tensor) -> torch.Tensor:
        return rotate_z(p, self.heading[..., None]) + self.origin[..., None, :]

    def xy_to_world(self, xy: torch.Tensor) -> torch.Tensor:
        """Frame (..., M, 2) -> world (..., M, 2)."""
        c, s = torch.cos(self.heading)[..., None], torch.sin(self.heading)[..., None]
        x, y = xy[..., 0], xy[..., 1]
        return torch.stack([c * x - s * y, s * x + c * y], -1) + self.origin[..., None, :2]


def rotate_z(v: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate (..., 3) vectors counter-clockwise by ``angle`` (broadcast to v[..., 0]) about Z."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y, z = v.unbind(-1)
    return torch.stack([c * x - s * y, s * x + c * y, z], -1)


def rotate_6d_z(d6: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """6D of ``Rz(angle) @ R`` (..., 6), R the rotation the 6D stands for
    (``rotation_6d_to_matrix``: Gram-Schmidt on its rows r0, r1); the rows of Rz @ R are
    (c r0 - s r1, s r0 + c r1, r2).

    The rows are made orthonormal first. Turned raw, rows that are not (a network's x0: on
    a captured walking segment 0.86-1.2 long and up to 0.2 off orthogonal) orthonormalise
    afterwards to another rotation than the turned one, so a motion decoded in the world moved
    with the frame's heading (a hand by up to 8.5 cm) instead of rigidly with the frame."""
    r = rotation_6d_to_matrix(d6)
    c, s = torch.cos(angle)[..., None], torch.sin(angle)[..., None]
    r0, r1 = r[..., 0, :], r[..., 1, :]
    return torch.cat([c * r0 - s * r1, s * r0 + c * r1], -1)


def heading_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """Yaw (...) of ``R @ +X`` for a (..., 6) root rotation: atan2(R[1,0], R[0,0])."""
    return torch.atan2(d6[..., 3], d6[..., 0])


@numpy_in_out
def heading_from_matrix(r: torch.Tensor) -> torch.Tensor:
    """Yaw (...) of ``R @ +X`` for (..., 3, 3) root rotations."""
    return torch.atan2(r[..., 1, 0], r[..., 0, 0])


def wrap_angle(a):
    """Wrap radians to [-pi, pi)."""
    if isinstance(a, torch.Tensor):
        return torch.remainder(a + math.pi, 2 * math.pi) - math.pi
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- frames


def window_frame(root_pos: torch.Tensor, rot6d: torch.Tensor, ground_z: torch.Tensor, index: int) -> Frame:
    """Frame of frame ``index`` of a window: (root x, y, ground_z) and the pelvis heading.

    root_pos (..., N, 3); rot6d (..., N, 22, 6) or (..., N, 6) root only; ground_z (...).
    """
    d6 = rot6d[..., index, 0, :] if rot6d.dim() >= 3 and rot6d.shape[-2] == N_JOINTS else rot6d[..., index, :]
    origin = torch.cat([root_pos[..., index, :2], torch.as_tensor(ground_z, dtype=root_pos.dtype)[..., None]], -1)
    return Frame(origin, heading_from_6d(d6))


def goal_vector(goal: Frame, ref: Frame) -> torch.Tensor:
    """(..., 5): the goal's position and heading (cos, sin) in the reference frame."""
    p = ref.points_to_local(goal.origin[..., None, :])[..., 0, :]
    h = goal.heading - ref.heading
    return torch.cat([p, torch.cos(h)[..., None], torch.sin(h)[..., None]], -1)


def goal_from_vector(vec: torch.Tensor, ref: Frame) -> Frame:
    p = ref.points_to_world(vec[..., None, :3])[..., 0, :]
    return Frame(p, ref.heading + torch.atan2(vec[..., 4], vec[..., 3]))


# --------------------------------------------------------------------------- features


def to_canonical(root_pos: torch.Tensor, rot6d: torch.Tensor, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
    """World (..., N, 3), (..., N, 22, 6) -> the same in ``frame`` (only the root changes)."""
    pos = frame.points_to_local(root_pos)
    root = rotate_6d_z(rot6d[..., 0, :], -frame.heading[..., None])
    return pos, torch.cat([root[..., None, :], rot6d[..., 1:, :]], -2)


def from_canonical(root_pos: torch.Tensor, rot6d: torch.Tensor, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`to_canonical`."""
    pos = frame.points_to_world(root_pos)
    root = rotate_6d_z(rot6d[..., 0, :], frame.heading[..., None])
    return pos, torch.cat([root[..., None, :], rot6d[..., 1:, :]], -2)


def pack_features(rot6d: torch.Tensor, root_pos: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
    """(..., N, 22, 6), (..., N, 3), (..., N, 4) -> (..., N, 139)."""
    return torch.cat([rot6d.flatten(-2), root_pos, contacts.to(root_pos.dtype)], -1)


def unpack_features(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., N, 139) -> rot6d (..., N, 22, 6), root_pos (..., N, 3), contacts (..., N, 4)."""
    rot = x[..., ROT_SLICE].unflatten(-1, (N_JOINTS, 6))
    return rot, x[..., ROOT_POS_SLICE], x[..., CONTACT_SLICE]


@numpy_in_out
def encode_motion(
    root_pos: torch.Tensor, rot6d: torch.Tensor, contacts: torch.Tensor, origin: torch.Tensor, heading: torch.Tensor
) -> torch.Tensor:
    """World motion -> canonical features (..., N, 139) in the frame (origin, heading)."""
    pos, rot = to_canonical(root_pos, rot6d, Frame(origin, heading))
    return pack_features(rot, pos, contacts)


@numpy_in_out
def decode_motion(x: torch.Tensor, origin: torch.Tensor, heading: torch.Tensor):
    """Canonical features (..., N, 139) -> world root_pos, rot6d, contacts (inverse of encode)."""
    rot, pos, con = unpack_features(x)
    pos, rot = from_canonical(pos, rot, Frame(origin, heading))
    return pos, rot, con


# --------------------------------------------------------------------------- normalisation


class Normalizer:
    """Per-dimension mean/std of the canonical features, fitted on the training set."""

    def __init__(self, mean, std, min_std: float = 1e-2):
        self.mean = torch.as_tensor(np.asarray(mean), dtype=torch.float32)
        self.std = torch.as_tensor(np.asarray(std), dtype=torch.float32).clamp(min=min_std)
        if self.mean.shape != (FEATURE_DIM,) or self.std.shape != (FEATURE_DIM,):
            raise ValueError(f"normaliser needs ({FEATURE_DIM},) mean and std, got {tuple(self.mean.shape)}")
        self._columns = {}  # ``denormalize_columns``' gathers and scales, per columns, dtype and device

    @classmethod
    def identity(cls) -> "Normalizer":
        return cls(np.zeros(FEATURE_DIM), np.ones(FEATURE_DIM))

    @classmethod
    def fit(cls, chunks) -> "Normalizer":
        """Mean/std over every frame of an iterable of (..., 139) feature arrays/tensors.

        Accumulated in float64 (sum and sum of squares), so chunks may be streamed.
        """
        n, s, ss = 0, np.zeros(FEATURE_DIM), np.zeros(FEATURE_DIM)
        for c in chunks:
            c = (c.detach().cpu().numpy() if isinstance(c, torch.Tensor) else np.asarray(c)).reshape(-1, FEATURE_DIM)
            c = c.astype(np.float64)
            n += len(c)
            s += c.sum(0)
            ss += (c * c).sum(0)
        if n == 0:
            raise ValueError("no frames to fit the normaliser on")
        mean = s / n
        var = np.maximum(ss / n - mean * mean, 0.0)
        return cls(mean.astype(np.float32), np.sqrt(var).astype(np.float32))

    def to(self, device) -> "Normalizer":
        out = Normalizer.__new__(Normalizer)
        out.mean, out.std, out._columns = self.mean.to(device), self.std.to(device), {}
        return out

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean.to(x)) / self.std.to(x)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Features from normalised ones (a few channels of them: ``denormalize_columns``)."""
        return x * self.std.to(x) + self.mean.to(x)

    def denormalize_columns(self, x: torch.Tensor, columns: tuple[int, ...]) -> torch.Tensor:
        """``denormalize(x)[..., columns]`` (the same width as ``columns``) as one gather and one
        multiply-add, the columns' scales made once: the sampler reads the root path (5 of the 139
        channels) at every one of its steps."""
        key = (columns, x.dtype, x.device)
        if key not in self._columns:
            index = torch.tensor(columns, device=x.device)
            self._columns[key] = (index, self.std[index].to(x), self.mean[index].to(x))
        index, std, mean = self._columns[key]
        return torch.addcmul(mean, x.index_select(-1, index), std)

    def to_arrays(self) -> dict[str, torch.Tensor]:
        return {"mean": self.mean.clone(), "std": self.std.clone()}

    @classmethod
    def from_arrays(cls, d) -> "Normalizer":
        return cls(d["mean"].numpy() if isinstance(d["mean"], torch.Tensor) else d["mean"],
                   d["std"].numpy() if isinstance(d["std"], torch.Tensor) else d["std"], min_std=0.0)
