"""The one writer every converter shares: ``SceneData`` → a stage that follows the contract.

Order of work: check the data, normalise it to metres and Z up, bake the surface field, and
only then author USD into an in-memory layer, which is exported atomically. A failure at any
point leaves no output file.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Kind, Sdf, Tf, Usd, UsdGeom, Vt

import scenic_usd
from scenic_usd.converters.base import CONVERTER_VERSION, MeshPart, PointCloud, SceneData
from scenic_usd.geometry import rotation_between, triangulate
from scenic_usd.stage import goals as stage_goals
from scenic_usd.stage import scene as stage_scene
from scenic_usd.stage.character import CharacterStart, define_character
from scenic_usd.stage.contract import SCENE, create_stage, save_stage
from scenic_usd.stage.prims import child_name, define_mesh, define_points

GEOMETRY = SCENE.AppendChild("Geometry")
REFERENCE_MOTIONS = SCENE.AppendChild("ReferenceMotions")
DEFAULT_CELL_M = 0.05
DEFAULT_SCENE_COLOR = (0.7, 0.7, 0.7)  # displayColor of a part without colours


@dataclass
class WriteOptions:
    cell_m: float = DEFAULT_CELL_M  # surface-field cell size
    start: CharacterStart | None = None  # default: above the surface at the field's centre
    content_hash: str = ""


def normalise(data: SceneData) -> tuple[np.ndarray, float]:
    """Rotate the source's up direction onto +Z and scale to metres, in place. Returns the
    rotation and scale applied (reference motions are placed with the same)."""
    r = rotation_between(data.up, (0.0, 0.0, 1.0))
    s = float(data.meters_per_unit)
    identity = np.allclose(r, np.eye(3)) and s == 1.0
    if not identity:
        for m in data.meshes:
            m.points = (np.asarray(m.points, np.float64) @ r.T * s).astype(np.float32)
            if m.normals is not None:
                m.normals = (np.asarray(m.normals, np.float64) @ r.T).astype(np.float32)
        for c in data.clouds:
            c.points = (np.asarray(c.points, np.float64) @ r.T * s).astype(np.float32)
            c.width *= s
    data.up = (0.0, 0.0, 1.0)
    data.meters_per_unit = 1.0
    return r, s


def build_surface(data: SceneData, cell_m: float):
    """The walkable-surface field of normalised scene data (meshes first, else clouds)."""
    from scenic_usd.scene.surface import SurfaceField

    walkable = [m for m in data.meshes if m.walkable]
    if walkable:
        # Ceilings are not baked into the stage, so do not rasterise downward faces.
        if len(walkable) == 1:  # the common case: no concatenation copies
            m = walkable[0]
            return SurfaceField.from_triangles(m.points, triangulate(m.face_counts, m.face_indices), cell=cell_m,
                                               ceilings=False)
        verts, faces, offset = [], [], 0
        for m in walkable:
            verts.append(np.asarray(m.points, np.float32))
            faces.append(triangulate(m.face_counts, m.face_indices) + offset)
            offset += len(m.points)
        return SurfaceField.from_triangles(np.concatenate(verts), np.concatenate(faces), cell=cell_m, ceilings=False)
    points = np.concatenate([np.asarray(c.points, np.float32) for c in data.clouds])
    return SurfaceField.from_points(points, cell=cell_m)


def write_scene_stage(data: SceneData, out_path: str | os.PathLike, options: WriteOptions | None = None) -> Path:
    options = options or WriteOptions()
    data.check()
    rotation, scale = normalise(data)
    lo, hi = _bounds(data)
    stage = create_stage(out_path)
    scene_prim = _author_scene(stage, data, options, Path(out_path))
    field = build_surface(data, options.cell_m)  # on USD's copy of the geometry
    stage_scene.author_surface_arrays(scene_prim, field.to_arrays())
    n_frames = _author_reference_animations(stage, data, rotation, scale)
    if n_frames:
        stage.SetEndTimeCode(n_frames - 1)
    start = _stand_on_surface(field, options.start) if options.start else _default_start(field, lo, hi)
    define_character(stage, start)
    for g in data.goals:
        stage_goals.add_goal(stage, g)
    return save_stage(stage, out_path)


def vertex_normals(points: np.ndarray, face_counts: np.ndarray, face_indices: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted vertex normals of a polygon mesh (each face fanned into triangles
    from its first vertex): the contract promises normals, and a source without them (terrains,
    heightmaps, OBJ without vn) would otherwise render faceted or black in some hosts. A vertex
    no face uses gets +Z."""
    pts = np.asarray(points, np.float64)
    counts = np.asarray(face_counts, np.int64)
    idx = np.asarray(face_indices, np.int64)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tri_face = np.repeat(np.arange(len(counts)), counts - 2)  # face of each fan triangle
    k = np.arange(len(tri_face)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)  # 0..n-3 in its face
    a, b, c = idx[start[tri_face]], idx[start[tri_face] + k + 1], idx[start[tri_face] + k + 2]
    cross = np.cross(pts[b] - pts[a], pts[c] - pts[a])  # twice the area, along the normal
    n = np.zeros_like(pts)
    for v in (a, b, c):
        np.add.at(n, v, cross)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 1e-12, n / np.maximum(length, 1e-12), [0.0, 0.0, 1.0]).astype(np.float32)


def portable_source(source: str, out_path: Path) -> str:
    """The source as the stage records it: its path relative to the stage's folder (forward
    slashes) when it lies inside that folder, else its name alone; never a host path of the
    converting machine (the content hash says which data it was). Descriptions that are not
    an existing file or folder are kept as given."""
    src = Path(source)
    if not src.exists():
        return str(source)
    try:
        rel = Path(os.path.relpath(src.resolve(), out_path.resolve().parent))
    except ValueError:  # another drive (Windows)
        return src.resolve().name
    return src.resolve().name if rel.parts[:1] == ("..",) else rel.as_posix()


def _author_scene(stage: Usd.Stage, data: SceneData, options: WriteOptions, out_path: Path) -> Usd.Prim:
    scene_prim = UsdGeom.Xform.Define(stage, SCENE).GetPrim()
    Usd.ModelAPI(scene_prim).SetKind(Kind.Tokens.component)
    stage_scene.author_scene_info(
        scene_prim,
        dataset=data.dataset,
        fmt=data.format,
        source=portable_source(str(data.source_file), out_path),
        content_hash=options.content_hash,
        version=f"scenic-usd {scenic_usd.__version__}, converter {CONVERTER_VERSION}",
    )
    UsdGeom.Scope.Define(stage, GEOMETRY)
    names: set[str] = set()
    for m in data.meshes:
        _author_mesh(stage, GEOMETRY.AppendChild(child_name(m.name, used=names)), m)
    for c in data.clouds:
        _author_points(stage, GEOMETRY.AppendChild(child_name(c.name, used=names)), c)
    if data.texts:
        stage_scene.author_texts(
            scene_prim,
            [t.text for t in data.texts],
            [(t.start_frame, t.end_frame) for t in data.texts],
            [t.motion for t in data.texts],
        )
    if data.motions:
        UsdGeom.Scope.Define(stage, REFERENCE_MOTIONS)
        motion_names: set[str] = set()
        for mo in data.motions:
            prim = UsdGeom.Scope.Define(stage, REFERENCE_MOTIONS.AppendChild(child_name(mo.name, used=motion_names))).GetPrim()
            prim.CreateAttribute("scenic:ref:fps", Sdf.ValueTypeNames.Float).Set(float(mo.fps))
            prim.CreateAttribute("scenic:ref:name", Sdf.ValueTypeNames.String).Set(mo.name)
            for key, arr in sorted(mo.arrays.items()):
                arr = np.asarray(arr, dtype=np.float32)
                ident = Tf.MakeValidIdentifier(key)
                prim.CreateAttribute(f"scenic:ref:{ident}", Sdf.ValueTypeNames.FloatArray).Set(
                    Vt.FloatArray.FromNumpy(np.ascontiguousarray(arr.reshape(-1))))
                prim.CreateAttribute(f"scenic:ref:{ident}:shape", Sdf.ValueTypeNames.IntArray).Set(
                    Vt.IntArray([int(s) for s in arr.shape]))
            described = {t.motion for t in data.texts}
            if mo.texts and mo.name not in described:  # not already on the scene root
                stage_scene.author_texts(prim, mo.texts, [(0, -1)] * len(mo.texts), [mo.name] * len(mo.texts))
    return scene_prim


def reference_clip(mo, rotation: np.ndarray, scale: float):
    """A reference motion's raw SMPL parameters as a clip placed in the normalised scene, or
    None when its parameters are not SMPL poses (kept raw only)."""
    from scenic_usd.motion.smpl_params import smpl_to_clip

    a = mo.arrays
    if "poses" in a and "trans" in a:  # HPS
        poses, trans = np.asarray(a["poses"]), np.asarray(a["trans"])
    elif {"global_orient", "transl", "body_pose"} <= set(a):  # LaserHuman
        poses = np.concatenate([a["global_orient"], a["body_pose"]], axis=1)
        trans = np.asarray(a["transl"])
    else:
        return None
    clip = smpl_to_clip(poses, trans, mo.fps, up="z", name=mo.name)
    # LaserHuman motions live in the LiDAR frame; dense_R/T place them in the scan.
    place_r = np.asarray(a["dense_R"], np.float64).reshape(3, 3) if "dense_R" in a else np.eye(3)
    place_t = np.asarray(a["dense_T"], np.float64).reshape(3) if "dense_T" in a else np.zeros(3)
    r = rotation @ place_r
    clip.root_pos = ((clip.root_pos @ place_r.T + place_t) @ rotation.T) * scale
    clip.local_rot = clip.local_rot.copy()
    clip.local_rot[:, 0] = r @ clip.local_rot[:, 0]
    return clip.resample(30.0) if abs(clip.fps - 30.0) > 1e-6 else clip


def _author_reference_animations(stage: Usd.Stage, data: SceneData, rotation: np.ndarray, scale: float) -> int:
    """Recorded human motion as UsdSkel animation under its ReferenceMotions prim."""
    if not data.motions:  # most scenes: skip importing the body and torch altogether
        return 0
    from scenic_usd.body.proxy import default_proxy
    from scenic_usd.stage.skel_writer import MotionProvenance, SkelMotion, author_skel_motion

    longest = 0
    names: set[str] = set()
    for mo in data.motions:
        path = REFERENCE_MOTIONS.AppendChild(child_name(mo.name, used=names))
        clip = reference_clip(mo, rotation, scale)
        if clip is None:
            continue
        motion = SkelMotion(clip.root_pos, clip.local_rot, None, [(t, 0, clip.num_frames - 1) for t in mo.texts])
        prov = MotionProvenance(model_id=f"recorded ({data.dataset})", tool_version=scenic_usd.__version__)
        author_skel_motion(stage, motion, default_proxy(), prov, root=path)
        longest = max(longest, clip.num_frames)
    return longest


def _author_mesh(stage: Usd.Stage, path: Sdf.Path, m: MeshPart) -> None:
    pts = np.ascontiguousarray(m.points, dtype=np.float32)  # normals from the points USD stores
    normals = m.normals if m.normals is not None else vertex_normals(pts, m.face_counts, m.face_indices)
    color = DEFAULT_SCENE_COLOR if m.colors is None else m.colors
    mesh = define_mesh(stage, path, pts, m.face_counts, m.face_indices, normals=normals, display_color=color)
    stage_scene.author_labels(mesh.GetPrim(), m.labels)
    if m.subsets:
        names: set[str] = set()
        for s in m.subsets:
            subset = UsdGeom.Subset.CreateGeomSubset(
                mesh, child_name(s.name, used=names), UsdGeom.Tokens.face,
                Vt.IntArray.FromNumpy(np.ascontiguousarray(s.face_indices, np.int32)), "semantics",
                UsdGeom.Tokens.nonOverlapping)
            stage_scene.author_labels(subset.GetPrim(), s.labels)
    # From here on the part refers to USD's copy (zero-copy views), so ours can be freed: the
    # peak memory of a conversion stays near one copy of the mesh.
    m.points = np.asarray(mesh.GetPointsAttr().Get())
    m.face_counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    m.face_indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    m.normals = m.colors = None
    m.subsets = []


def _author_points(stage: Usd.Stage, path: Sdf.Path, c: PointCloud) -> None:
    color = DEFAULT_SCENE_COLOR if c.colors is None else c.colors
    points = define_points(stage, path, c.points, width=c.width, display_color=color)
    stage_scene.author_labels(points.GetPrim(), c.labels)
    c.points, c.colors = np.asarray(points.GetPointsAttr().Get()), None  # a view of USD's copy (see _author_mesh)


def _bounds(data: SceneData) -> tuple[np.ndarray, np.ndarray]:
    arrays = [np.asarray(m.points) for m in data.meshes] + [np.asarray(c.points) for c in data.clouds]
    lo = np.min([a.min(0) for a in arrays], axis=0)
    hi = np.max([a.max(0) for a in arrays], axis=0)
    return lo, hi


def _stand_on_surface(field, start: CharacterStart) -> CharacterStart:
    """Characters stand: put the given start onto the surface below it (within reach)."""
    from scenic_usd.stage.surface import surface_below

    snapped = surface_below(field, start.position)
    return dataclasses.replace(start, position=snapped) if snapped else start


def _default_start(field, lo: np.ndarray, hi: np.ndarray) -> CharacterStart:
    """Stand on the lowest surface at the middle of the scene (the floor, not a table), facing +X."""
    cx, cy = float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2)
    z = field.height_below(np.array([[cx, cy, float(lo[2]) + 0.5]]))[0]
    if not np.isfinite(z):
        z = field.height_below(np.array([[cx, cy, float(hi[2]) + 1.0]]))[0]
    return CharacterStart(position=(cx, cy, float(z) if np.isfinite(z) else float(lo[2])), heading_deg=0.0)
