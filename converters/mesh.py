"""Any mesh file: OBJ, PLY, GLB/glTF, STL, OFF.

PLY goes through the shared validated reader (``_ply``: keeps quads and n-gons, reads 1M faces
in a few tens of milliseconds, point clouds become a ``PointCloud``); every other format through
``trimesh.load_scene(..., process=False)``, one ``MeshPart`` per scene-graph node holding a
mesh, with the node's world transform baked into the points (a mirroring transform also flips
the face winding so faces keep facing outwards). Vertex colours are kept (face colours are
averaged onto vertices by trimesh; textures are sampled to vertex colours when trimesh can).
trimesh triangulates OBJ polygons; normals of non-PLY files are not carried (the writer can
compute them).

Units and axes are the file's: ``meters_per_unit`` says how long a unit is (default 1, metres)
and ``up_axis`` which axis is up. glTF/GLB are Y-up by specification, so they default to ``Y``;
everything else defaults to ``Z``. Y-up tools (Blender's OBJ exporter with default settings,
Maya, Unity) need ``up_axis="Y"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from scenic_usd.converters._ply import read_ply_mesh
from scenic_usd.converters.base import Converter, ConverterConfig, MeshPart, PointCloud, SceneData, mesh_part, point_cloud, safe_name
from scenic_usd.errors import InputError

__all__ = ["MeshConfig", "MeshConverter", "axis_vector", "check_meters_per_unit", "MESH_EXTENSIONS"]

MESH_EXTENSIONS = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
_Y_UP_EXTENSIONS = (".glb", ".gltf")

_AXES = {
    "X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0),
    "-X": (-1.0, 0.0, 0.0), "-Y": (0.0, -1.0, 0.0), "-Z": (0.0, 0.0, -1.0),
}


def axis_vector(axis: str, option: str = "up_axis") -> tuple[float, float, float]:
    """``"Z"`` -> ``(0, 0, 1)``; also ``X``, ``Y``, ``-X``, ``-Y``, ``-Z`` (case-insensitive)."""
    key = str(axis).strip().upper().replace("+", "")
    if key not in _AXES:
        raise InputError(option, f"{axis!r} is not an axis; use one of X, Y, Z, -X, -Y, -Z")
    return _AXES[key]


def check_meters_per_unit(value: float, option: str = "meters_per_unit") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(option, f"{value!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise InputError(option, f"must be a positive length in metres, got {value!r}")
    return v


@dataclass
class MeshConfig(ConverterConfig):
    meters_per_unit: float = 1.0  # length of one file unit in metres (0.01 for centimetres)
    up_axis: str | None = None  # X, Y, Z, -X, -Y, -Z; None: Y for .glb/.gltf, Z otherwise


class MeshConverter(Converter):
    name: ClassVar[str] = "mesh"
    description: ClassVar[str] = "any mesh file trimesh reads (OBJ, PLY, GLB/glTF, STL, OFF)"
    priority: ClassVar[int] = 90
    Config: ClassVar[type[ConverterConfig]] = MeshConfig

    @classmethod
    def recognises(cls, source: Path) -> bool:
        source = Path(source)
        return source.is_file() and source.suffix.lower() in MESH_EXTENSIONS

    def load(self, source: Path) -> SceneData:
        source = Path(source)
        cfg: MeshConfig = self.config  # type: ignore[assignment]
        mpu = check_meters_per_unit(cfg.meters_per_unit)
        suffix = source.suffix.lower()
        default_up = "Y" if suffix in _Y_UP_EXTENSIONS else "Z"
        up = axis_vector(cfg.up_axis if cfg.up_axis not in (None, "") else default_up)
        if not source.is_file():
            raise InputError(source, "file not found" if not source.exists() else "not a file")
        if suffix not in MESH_EXTENSIONS:
            raise InputError(source, f"not a mesh file this converter reads ({', '.join(MESH_EXTENSIONS)})")
        scene = SceneData(dataset="mesh", format=suffix.lstrip("."), source_file=str(source),
                          meters_per_unit=mpu, up=up)
        if suffix == ".ply":
            ply = read_ply_mesh(source)
            name = safe_name(source.stem, "mesh")
            if ply.n_faces:
                scene.meshes.append(mesh_part(ply, name))
            else:
                scene.clouds.append(point_cloud(ply, name))
            return scene
        meshes, clouds = _read_with_trimesh(source)
        scene.meshes.extend(meshes)
        scene.clouds.extend(clouds)
        scene.check()
        return scene


def _colors(visual, n: int) -> np.ndarray | None:
    """(n, 3) float32 vertex colours in [0, 1], or None."""
    try:
        kind = getattr(visual, "kind", None)
        if kind == "texture":
            visual = visual.to_color()
            kind = getattr(visual, "kind", None)
        if kind not in ("vertex", "face"):
            return None
        vc = np.asarray(visual.vertex_colors)
    except Exception:  # texture sampling needs images trimesh may not have; colours are optional
        return None
    if vc.ndim != 2 or len(vc) != n or vc.shape[1] < 3:
        return None
    return (vc[:, :3].astype(np.float32) / 255.0).clip(0.0, 1.0)


def _read_with_trimesh(source: Path) -> tuple[list[MeshPart], list[PointCloud]]:
    import trimesh

    try:
        loaded = trimesh.load_scene(str(source), process=False)
    except Exception as e:  # each loader raises its own types for malformed files
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise InputError(source, f"cannot read mesh ({type(e).__name__}{': ' + msg if msg else ''})") from None
    meshes: list[MeshPart] = []
    clouds: list[PointCloud] = []
    used: set[str] = set()
    nodes = list(loaded.graph.nodes_geometry)
    for node in nodes:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry.get(geom_name)
        if geom is None:
            continue
        base = source.stem if len(nodes) == 1 else str(node)
        name = safe_name(base, "part", used=used)
        T = np.asarray(transform, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        if isinstance(geom, trimesh.Trimesh):
            verts = np.asarray(geom.vertices, dtype=np.float64)
            faces = np.asarray(geom.faces)
            if len(verts) == 0 or len(faces) == 0:
                continue
            if not np.isfinite(verts).all():
                raise InputError(source, f"mesh '{geom_name}' has NaN or infinite coordinates")
            points = verts @ R.T + t
            if np.linalg.det(R) < 0:
                faces = faces[:, ::-1]
            meshes.append(MeshPart(
                name=name,
                points=points,
                face_counts=np.full(len(faces), faces.shape[1], np.int32),
                face_indices=np.ascontiguousarray(faces, dtype=np.int64).astype(np.int32).reshape(-1),
                colors=_colors(geom.visual, len(verts)),
            ))
        elif isinstance(geom, trimesh.PointCloud):
            verts = np.asarray(geom.vertices, dtype=np.float64)
            if len(verts) == 0:
                continue
            colors = None
            c = np.asarray(getattr(geom, "colors", np.zeros((0, 4))))
            if c.ndim == 2 and len(c) == len(verts) and c.shape[1] >= 3:
                colors = (c[:, :3].astype(np.float32) / 255.0).clip(0.0, 1.0)
            clouds.append(PointCloud(name=name, points=verts @ R.T + t, colors=colors))
        # paths, lines and other non-surface geometry are skipped
    if not meshes and not clouds:
        raise InputError(source, "no mesh or point geometry found")
    return meshes, clouds
