"""The object representation of the interaction model (SCENIC section 3.3, after BPS / COINS).

An object is seen in its own frame: origin on the floor under the centre of its seat (or of the
surface one lies on), +x its front (the way a seated person faces), z up, metres. Training
windows get that frame from their fitted boxes (``data.objects.interaction_frame``); a stage's
object gets it from its geometry (``scenic_usd.scene.objects``). In that frame the object is
``OBJECT_DIM`` = 2048 numbers, as in the paper:

* ``BPS_POINTS`` = 512 **basis-point distances**: fixed basis points (``basis_points``: seed
  ``BASIS_SEED``, uniform in a ball of radius ``BPS_RADIUS`` = 1 m, shipped inside the model)
  placed around the object's normalised centre (the centre of its bounding box), each holding
  the distance to the object's surface;
* 3 x 512 **joint-voxel distances**: the object's bounding box cut into 8 x 8 x 8 voxels; for
  the pelvis and both wrists (``OBJECT_JOINTS``: the 22-joint body has no hands, its wrists stand
  in for them) the distance to each voxel centre, zeroed for voxels the object does not occupy.
  The joints are those of the last seed frame: where the body is relative to the object when a
  segment starts (the rollout re-reads them every segment).

Where this differs from the paper: a voxel is *occupied* when the object's surface passes
through it (a dense, area-weighted sample of the surface falls into it), not when it lies inside
a solid: scans and DCC meshes are rarely closed, so "inside" is undefined on them.

Numeric only: triangles in, arrays and tensors out (the mesh comes from the caller).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from scenic_usd.geometry import point_triangle_distance

BPS_POINTS = 512
BPS_RADIUS = 1.0
BASIS_SEED = 20250301
VOXELS = 8
OBJECT_JOINTS = (0, 20, 21)  # pelvis, left wrist, right wrist
OBJECT_DIM = BPS_POINTS + len(OBJECT_JOINTS) * VOXELS ** 3  # 2048
SURFACE_SAMPLES = 20000  # area-weighted surface points that mark occupied voxels


@functools.lru_cache(maxsize=1)
def _basis(n: int, radius: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * rng.random(n) ** (1 / 3)  # uniform in volume, not in radius
    return (d * r[:, None]).astype(np.float32)


def basis_points(n: int = BPS_POINTS, radius: float = BPS_RADIUS, seed: int = BASIS_SEED) -> np.ndarray:
    """(n, 3) basis points uniform in a ball around the origin (the same for a given seed)."""
    return _basis(n, float(radius), int(seed)).copy()


@dataclass(frozen=True)
class ObjectShape:
    """One object in its frame: what the features need besides the body."""

    bps: np.ndarray  # (512,) distance from each basis point (around the centre) to the surface
    voxel_centres: np.ndarray  # (512, 3) centres of the bounding box's 8x8x8 voxels
    occupied: np.ndarray  # (512,) bool, the surface passes through the voxel
    bounds: np.ndarray  # (2, 3) bounding box (min, max)

    @property
    def centre(self) -> np.ndarray:
        return self.bounds.mean(0)


def _surface_sample(triangles: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points on the triangles, uniform by area (deterministic)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    k = rng.choice(len(triangles), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1  # fold the parallelogram back onto the triangle
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    return a[k] + u[:, None] * (b[k] - a[k]) + v[:, None] * (c[k] - a[k])


def object_shape(triangles: np.ndarray, basis: np.ndarray | None = None) -> ObjectShape:
    """The shape part of the features from the object's triangles (T, 3, 3), in its frame."""
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if len(tri) == 0:
        raise ValueError("the object has no triangles")
    basis = basis_points() if basis is None else np.asarray(basis)
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    hi = np.maximum(hi, lo + 1e-3)  # a flat object still gets a voxel grid with volume
    bps = point_triangle_distance(basis + (lo + hi) / 2, tri)
    cell = (hi - lo) / VOXELS
    g = (np.arange(VOXELS) + 0.5)
    ii, jj, kk = np.meshgrid(g, g, g, indexing="ij")
    centres = lo + np.stack([ii.ravel(), jj.ravel(), kk.ravel()], -1) * cell
    pts = _surface_sample(tri, SURFACE_SAMPLES)
    idx = np.clip(((pts - lo) / cell).astype(np.int64), 0, VOXELS - 1)
    occupied = np.zeros(VOXELS ** 3, bool)
    occupied[(idx[:, 0] * VOXELS + idx[:, 1]) * VOXELS + idx[:, 2]] = True
    return ObjectShape(bps.astype(np.float32), centres.astype(np.float32), occupied, np.stack([lo, hi]).astype(np.float32))


def stack_shapes(shapes: list[ObjectShape], device=None) -> dict[str, torch.Tensor]:
    """A batch of shapes as tensors: ``bps`` (B, 512), ``voxels`` (B, 512, 3), ``occupied`` (B, 512)."""
    return {
        "bps": torch.as_tensor(np.stack([s.bps for s in shapes]), device=device),
        "voxels": torch.as_tensor(np.stack([s.voxel_centres for s in shapes]), device=device),
        "occupied": torch.as_tensor(np.stack([s.occupied for s in shapes]).astype(np.float32), device=device),
    }


def object_features(shape: dict[str, torch.Tensor], joints: torch.Tensor) -> torch.Tensor:
    """(B, 2048) features: ``shape`` from ``stack_shapes``; ``joints`` (B, 22, 3) the last seed
    frame's joint positions in the object frame (only ``OBJECT_JOINTS`` are read)."""
    j = joints[:, list(OBJECT_JOINTS)]  # (B, 3, 3)
    d = torch.linalg.vector_norm(j[:, :, None, :] - shape["voxels"][:, None].to(j), dim=-1)  # (B, 3, 512)
    d = d * shape["occupied"][:, None].to(j)
    return torch.cat([shape["bps"].to(j), d.flatten(1)], 1)
