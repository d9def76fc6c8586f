"""The walkable-surface field of a stage: the baked one, or one built from its geometry.

Stages that never went through ``scenic-usd convert`` (made in a DCC) have no baked field;
their meshes and point clouds are gathered in world space, converted to metres and Z up, and
rasterised on the fly.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from scenic_usd.errors import InputError
from scenic_usd.geometry import triangulate
from scenic_usd.scene.surface import SurfaceField
from scenic_usd.stage import character as stage_character
from scenic_usd.stage import goals as stage_goals
from scenic_usd.stage import scene as stage_scene
from scenic_usd.stage.apischemas import has_api
from scenic_usd.stage.contract import StageFrame

DEFAULT_CELL_M = 0.05


def surface_for_stage(stage: Usd.Stage, cell_m: float = DEFAULT_CELL_M) -> SurfaceField:
    prim = stage_scene.scene_prim(stage)
    if prim is not None:
        arrays = stage_scene.read_surface_arrays(prim)
        if arrays is not None:
            return SurfaceField.from_arrays(arrays)
    return build_from_geometry(stage, cell_m)


def scene_point_prims(stage: Usd.Stage):
    """Mesh and Points prims that are scene: not guides or proxies, not under a SkelRoot, a
    character or a goal (the previewer draws the same set)."""
    it = iter(Usd.PrimRange(stage.GetPseudoRoot()))
    for p in it:
        if p.IsA(UsdSkel.Root) or has_api(p, stage_character.API) or has_api(p, stage_goals.API):
            it.PruneChildren()
            continue
        if not p.IsA(UsdGeom.PointBased):
            continue
        if UsdGeom.Imageable(p).ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            continue
        yield p


def scene_geometry(stage: Usd.Stage) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-space scene triangles and cloud points, in metres with Z up.

    Returns (vertices (V, 3), triangles (T, 3), cloud points (P, 3)). Guides, proxies and
    anything under a SkelRoot (characters) are not scene.
    """
    frame = StageFrame.of(stage)
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    verts, tris, clouds, offset = [], [], [], 0
    for p in scene_point_prims(stage):
        pts = UsdGeom.PointBased(p).GetPointsAttr().Get()
        if not pts:
            continue
        world = np.array(cache.GetLocalToWorldTransform(p), dtype=np.float64)  # row-vector convention
        pts = np.asarray(pts, dtype=np.float64)
        pts = pts @ world[:3, :3] + world[3, :3]
        pts = frame.to_internal(pts)
        if p.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(p)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
            indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
            if len(counts) == 0 or counts.sum() != len(indices) or indices.max(initial=-1) >= len(pts):
                raise InputError(str(p.GetPath()), "mesh topology is malformed")
            verts.append(pts)
            tris.append(triangulate(counts, indices) + offset)
            offset += len(pts)
        elif p.IsA(UsdGeom.Points):
            clouds.append(pts)
    v = np.concatenate(verts) if verts else np.zeros((0, 3))
    t = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    c = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    return v, t, c


def build_from_geometry(stage: Usd.Stage, cell_m: float = DEFAULT_CELL_M) -> SurfaceField:
    v, t, c = scene_geometry(stage)
    where = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
    if len(t):
        return SurfaceField.from_triangles(v, t, cell=cell_m, ceilings=False)
    if len(c):
        return SurfaceField.from_points(c, cell=cell_m)
    raise InputError(where, "no scene geometry (no meshes or point clouds) to walk on")


def surface_below(field, position, search_up_m: float = 0.5) -> tuple[float, float, float] | None:
    """``position`` moved onto the supporting surface below it (looking up to ``search_up_m``
    above it, so a point just under a step lands on it), or None where there is none."""
    x, y, z = (float(v) for v in position)
    h = float(field.height_below(np.array([[x, y, z + search_up_m]]))[0])
    return (x, y, h) if np.isfinite(h) else None


def snap_to_surface(stage: Usd.Stage, position, search_up_m: float = 0.5) -> tuple[float, float, float]:
    """Move a point onto the supporting surface below it (looking up to ``search_up_m`` above)."""
    snapped = surface_below(surface_for_stage(stage), position, search_up_m)
    if snapped is None:
        x, y, z = (float(v) for v in position)
        raise InputError("--snap", f"no walkable surface below ({x:g}, {y:g}, {z:g})")
    return snapped
