"""The triangles of a goal's target object (the sofa to sit on), read from a stage.

The target may be a ``Mesh``, a face ``GeomSubset`` of one (how the Replica converter writes
each object of a scan: one mesh, one subset per object), or any prim with meshes below it (an
Xform of pieces). Triangles come back in world space, metres, Z up (``StageFrame``), wound so
that a right-handed reading of each triangle gives its authored outward normal (a
``leftHanded`` mesh or a mirroring transform is flipped back), which the winding numbers and the
upward-face test of ``scenic_usd.scene.objects`` rely on.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom

from scenic_usd.errors import InputError
from scenic_usd.geometry import triangulate
from scenic_usd.stage.contract import StageFrame

__all__ = ["target_triangles"]


def target_triangles(stage: Usd.Stage, path: str, name: str) -> np.ndarray:
    """(T, 3, 3) world triangles of the target prim at ``path``, for the goal ``name``."""
    prim = stage.GetPrimAtPath(path) if path and path.startswith("/") else None
    if not prim or not prim.IsValid():
        raise InputError(name, f"target {path or '(none)'} does not exist")
    frame = StageFrame.of(stage)
    if prim.IsA(UsdGeom.Subset):
        tris = _subset_triangles(prim, frame, name, path)
    else:
        meshes = [p for p in Usd.PrimRange(prim, Usd.TraverseInstanceProxies())
                  if p.IsA(UsdGeom.Mesh)
                  and UsdGeom.Imageable(p).ComputePurpose() not in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)]
        parts = [_mesh_triangles(p, frame, name, path) for p in meshes]
        tris = np.concatenate(parts) if parts else np.zeros((0, 3, 3))
    if len(tris) == 0:
        raise InputError(name, f"target {path} has no mesh geometry")
    return tris


def _subset_triangles(prim: Usd.Prim, frame: StageFrame, name: str, path: str) -> np.ndarray:
    subset = UsdGeom.Subset(prim)
    kind = subset.GetElementTypeAttr().Get()
    if kind != UsdGeom.Tokens.face:
        raise InputError(name, f"target {path} is a GeomSubset of {kind}, not of faces")
    parent = prim.GetParent()
    if not parent.IsA(UsdGeom.Mesh):
        raise InputError(name, f"target {path} is a GeomSubset that is not under a mesh")
    faces = np.asarray(subset.GetIndicesAttr().Get() or [], dtype=np.int64)
    if len(faces) == 0:
        raise InputError(name, f"target {path} is an empty GeomSubset")
    return _mesh_triangles(parent, frame, name, path, faces)


def _mesh_triangles(prim: Usd.Prim, frame: StageFrame, name: str, path: str, faces=None) -> np.ndarray:
    """One mesh's triangles in internal world coordinates (only polygons ``faces`` if given)."""
    mesh = UsdGeom.Mesh(prim)
    pts = np.asarray(mesh.GetPointsAttr().Get() or [], dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    if len(counts) == 0 or len(pts) == 0:
        return np.zeros((0, 3, 3))
    if counts.min() < 0 or counts.sum() != len(indices) or indices.max(initial=-1) >= len(pts) \
            or indices.min(initial=0) < 0:
        raise InputError(name, f"target {path}: mesh {prim.GetPath()} has malformed topology")
    if faces is not None:
        if faces.min() < 0 or faces.max() >= len(counts):
            raise InputError(name, f"target {path} has face indices outside mesh {prim.GetPath()} "
                                   f"({len(counts)} faces)")
        counts, indices = _select_faces(counts, indices, faces)
    world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()),
                     dtype=np.float64)  # row vectors: p' = p M[:3, :3] + M[3, :3]
    pts = frame.to_internal(pts @ world[:3, :3] + world[3, :3])
    tri = triangulate(counts, indices)
    if len(tri) == 0:
        return np.zeros((0, 3, 3))
    flip = (mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded) != (np.linalg.det(world[:3, :3]) < 0)
    if flip:
        tri = tri[:, [0, 2, 1]]
    return pts[tri]


def _select_faces(counts: np.ndarray, indices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The counts and flat indices of polygons ``faces`` only (vectorised: no loop per face)."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    sel = counts[faces]
    new_starts = np.cumsum(sel) - sel
    flat = np.repeat(starts[faces] - new_starts, sel) + np.arange(int(sel.sum()))
    return sel, indices[flat]
