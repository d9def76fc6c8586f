"""Replica scenes (facebookresearch/Replica-Dataset), one folder per scene::

    <scene>/mesh.ply                    quad mesh with vertex colours and normals
    <scene>/habitat/mesh_semantic.ply   the Habitat export: polygons with a per-face object_id
    <scene>/habitat/info_semantic.json  classes, objects (id, class_id, class_name, oriented_bbox),
                                        id_to_label and, in some exports, gravity_dir
    (textures/, glass.sur, preseg.*, semantic.* are not needed here)

Output: one ``MeshPart`` named after the scene folder, faces kept as they are (quads; the
semantic mesh also has other polygons), with vertex normals and colours, and one
``LabelledFaces`` per object id: ``labels = {"class": [class_name], "object_id": ["<id>"]}``.

Which geometry carries the labels: the semantic mesh is a separate mesh, not a per-face
annotation of ``mesh.ply`` (its polygons and face order differ). Labels therefore live on the
semantic mesh's own geometry, which covers the same surfaces: when ``habitat/mesh_semantic.ply``
is present *its* points, faces, normals and colours form the output mesh. Only if both files have
identical faces (same counts, same index lists) is ``mesh.ply`` used with the semantic labels
applied by face index. Without ``habitat/`` the plain ``mesh.ply`` is converted, with a warning.

Units are metres. ``up`` is ``-gravity_dir`` when ``info_semantic.json`` has one, else ``+Z``
(Replica scenes are Z-up).
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from scenic_usd.converters._ply import PlyMesh, read_ply_header, read_ply_mesh
from scenic_usd.converters.base import Converter, ConverterConfig, LabelledFaces, MeshPart, SceneData, mesh_part, safe_name
from scenic_usd.errors import InputError

__all__ = ["ReplicaConfig", "ReplicaConverter", "group_faces"]

log = logging.getLogger(__name__)

_MARKERS = ("habitat", "textures", "glass.sur", "semantic.json", "preseg.json", "semantic.bin")


@dataclass
class ReplicaConfig(ConverterConfig):
    semantic: bool = True  # read habitat/ labels when present


def group_faces(ids: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """``[(id, face indices with that id)]`` for every distinct id, ids ascending (vectorised)."""
    if len(ids) == 0:
        return []
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    uniq, starts = np.unique(sorted_ids, return_index=True)
    ends = np.append(starts[1:], len(ids))
    return [(int(u), order[s:e].astype(np.int32)) for u, s, e in zip(uniq, starts, ends)]


class ReplicaConverter(Converter):
    name: ClassVar[str] = "replica"
    description: ClassVar[str] = "Replica scene folder (mesh.ply + habitat/mesh_semantic.ply, info_semantic.json)"
    priority: ClassVar[int] = 10
    Config: ClassVar[type[ConverterConfig]] = ReplicaConfig

    @classmethod
    def recognises(cls, source: Path) -> bool:
        source = Path(source)
        if not source.is_dir() or not (source / "mesh.ply").is_file():
            return False
        return any((source / m).exists() for m in _MARKERS)

    def input_files(self, source: Path) -> list[Path]:
        """mesh.ply and, when present, habitat/info_semantic.json and (``semantic``)
        habitat/mesh_semantic.ply: textures/, glass.sur, preseg.* and the rest are not read."""
        root, mesh_path, sem_path, info_path = _scene_paths(Path(source))
        cfg: ReplicaConfig = self.config  # type: ignore[assignment]
        wanted = [mesh_path, info_path] + ([sem_path] if cfg.semantic else [])
        return [f for f in wanted if f.is_file()]

    def load(self, source: Path) -> SceneData:
        source = Path(source)
        root, mesh_path, sem_path, info_path = _scene_paths(source)
        if not root.is_dir():
            raise InputError(source, "not a Replica scene folder (expected a folder holding mesh.ply)")
        if not mesh_path.is_file():
            raise InputError(mesh_path, "missing: a Replica scene folder holds mesh.ply (and habitat/)")
        cfg: ReplicaConfig = self.config  # type: ignore[assignment]
        name = safe_name(root.name, "replica")

        info: dict[str, Any] | None = None
        if info_path.is_file():
            info = _read_info(info_path)
        up = _up_from_info(info, info_path) if info is not None else (0.0, 0.0, 1.0)

        if not cfg.semantic or not sem_path.is_file():
            if cfg.semantic:
                warnings.warn(f"{root}: no habitat/mesh_semantic.ply; converting mesh.ply without labels", stacklevel=2)
            ply = read_ply_mesh(mesh_path, faces="required")
            part = mesh_part(ply, name)
            return SceneData(dataset="replica", format="ply", source_file=str(root), up=up, meshes=[part])

        if info is None:
            warnings.warn(f"{root}: no habitat/info_semantic.json; objects are labelled by id only", stacklevel=2)
        sem = read_ply_mesh(sem_path, faces="required")
        if "object_id" not in sem.face_props:
            raise InputError(sem_path, "'face' element has no 'object_id' property")
        object_ids = sem.face_props["object_id"]
        if object_ids.dtype.kind not in "iu":
            raise InputError(sem_path, f"face property 'object_id' is {object_ids.dtype}, expected an integer type")

        part = self._labelled_geometry(name, mesh_path, sem)
        part.subsets = _object_subsets(object_ids, info)
        return SceneData(dataset="replica", format="ply+habitat", source_file=str(root), up=up, meshes=[part])

    @staticmethod
    def _labelled_geometry(name: str, mesh_path: Path, sem: PlyMesh) -> MeshPart:
        """mesh.ply when its faces are the semantic mesh's faces, else the semantic mesh itself."""
        hdr = read_ply_header(mesh_path)
        v, f = hdr.element("vertex"), hdr.element("face")
        same_counts = v is not None and f is not None and v.count == sem.n_vertices and f.count == sem.n_faces
        if same_counts:
            mesh = read_ply_mesh(mesh_path, faces="required")
            if np.array_equal(mesh.face_counts, sem.face_counts) and np.array_equal(mesh.face_indices, sem.face_indices):
                log.info("%s: faces match habitat/mesh_semantic.ply; labels applied by face index", mesh_path)
                return mesh_part(mesh, name)
            same_points = mesh.points.shape == sem.points.shape and np.array_equal(mesh.points, sem.points)
            if same_points:  # borrow what the semantic export lacks
                if sem.normals is None:
                    sem.normals = mesh.normals
                if sem.colors is None:
                    sem.colors = mesh.colors
        log.info(
            "%s: habitat/mesh_semantic.ply is a separate mesh (%d faces vs %s in mesh.ply); "
            "using its geometry as the labelled mesh", mesh_path.parent, sem.n_faces, f.count if f else "?",
        )
        return mesh_part(sem, name)


def _scene_paths(source: Path) -> tuple[Path, Path, Path, Path]:
    """(scene folder, mesh.ply, habitat/mesh_semantic.ply, habitat/info_semantic.json) of a
    scene folder or of its mesh.ply: every file ``load`` may read."""
    root = source.parent if source.is_file() and source.name == "mesh.ply" else source
    return root, root / "mesh.ply", root / "habitat" / "mesh_semantic.ply", root / "habitat" / "info_semantic.json"


def _read_info(path: Path) -> dict[str, Any]:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read ({e})") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(info, dict):
        raise InputError(path, "expected a JSON object with 'classes' and 'objects'")
    for key in ("classes", "objects"):
        if key in info and not isinstance(info[key], list):
            raise InputError(path, f"'{key}' must be a list")
    for i, obj in enumerate(info.get("objects", [])):
        if not isinstance(obj, dict) or not isinstance(obj.get("id"), int):
            raise InputError(path, f"objects[{i}] has no integer 'id'")
    for i, cls in enumerate(info.get("classes", [])):
        if not isinstance(cls, dict) or not isinstance(cls.get("id"), int):
            raise InputError(path, f"classes[{i}] has no integer 'id'")
    if "id_to_label" in info and not isinstance(info["id_to_label"], list):
        raise InputError(path, "'id_to_label' must be a list")
    return info


def _up_from_info(info: dict[str, Any], path: Path) -> tuple[float, float, float]:
    g = info.get("gravity_dir")
    if g is None:
        return (0.0, 0.0, 1.0)
    try:
        vec = [float(x) for x in g]
    except (TypeError, ValueError):
        vec = []
    norm = math.sqrt(sum(x * x for x in vec)) if len(vec) == 3 else 0.0
    if len(vec) != 3 or not all(math.isfinite(x) for x in vec) or norm == 0.0:
        raise InputError(path, f"'gravity_dir' must be a non-zero 3-vector, got {g!r}")
    return (-vec[0] / norm, -vec[1] / norm, -vec[2] / norm)


def _object_subsets(object_ids: np.ndarray, info: dict[str, Any] | None) -> list[LabelledFaces]:
    objects: dict[int, dict] = {}
    class_names: dict[int, str] = {}
    id_to_label: list = []
    if info is not None:
        objects = {int(o["id"]): o for o in info.get("objects", [])}
        class_names = {int(c["id"]): str(c.get("name", "")) for c in info.get("classes", [])}
        id_to_label = info.get("id_to_label", []) or []

    def class_of(oid: int) -> str | None:
        obj = objects.get(oid)
        if obj is not None:
            if obj.get("class_name"):
                return str(obj["class_name"])
            if isinstance(obj.get("class_id"), int) and obj["class_id"] in class_names:
                return class_names[obj["class_id"]]
        if 0 <= oid < len(id_to_label) and isinstance(id_to_label[oid], int):
            return class_names.get(id_to_label[oid])
        return None

    subsets = []
    for oid, faces in group_faces(object_ids.astype(np.int64, copy=False)):
        if oid < 0:
            continue
        cls = class_of(oid)
        labels = {"object_id": [str(oid)]}
        if cls:
            labels = {"class": [cls], "object_id": [str(oid)]}
        subsets.append(LabelledFaces(
            name=safe_name(f"object_{oid}_{cls}" if cls else f"object_{oid}", "object"),
            face_indices=faces,
            labels=labels,
        ))
    return subsets
