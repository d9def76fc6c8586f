"""What every converter produces, and the base class they share.

A converter only *reads*: it turns one scene source into a ``SceneData`` in the source's own
units and up axis, declared in ``meters_per_unit`` and ``up``. One writer
(``scenic_usd.stage.scene_writer``) normalises to the internal convention (metres, Z up), bakes
the walkable-surface field and authors the USD stage, so no converter touches USD.

Third-party converters register under the entry-point group ``scenic_usd.converters``::

    [project.entry-points."scenic_usd.converters"]
    mydata = "my_package.mydata:MyDataConverter"
"""

from __future__ import annotations

import hashlib
import json
import os
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from scenic_usd.errors import InputError
from scenic_usd.goal import Goal
from scenic_usd.io.hashing import update_with_file
from scenic_usd.stage.prims import child_name

if TYPE_CHECKING:
    from scenic_usd.converters._ply import PlyMesh

CONVERTER_VERSION = "1"


@dataclass
class LabelledFaces:
    """A named set of faces of one mesh with semantic labels (becomes a GeomSubset)."""

    name: str
    face_indices: np.ndarray  # (K,) int32 indices into the mesh's faces
    labels: dict[str, list[str]]  # taxonomy -> labels, e.g. {"class": ["sofa"], "mpcat40": ["sofa"]}


@dataclass
class MeshPart:
    """A polygon mesh (triangles or quads or mixed)."""

    name: str
    points: np.ndarray  # (V, 3) float
    face_counts: np.ndarray  # (F,) int32, vertices per face
    face_indices: np.ndarray  # (sum(face_counts),) int32
    normals: np.ndarray | None = None  # (V, 3) per-vertex
    colors: np.ndarray | None = None  # (V, 3) float in [0, 1]
    labels: dict[str, list[str]] = field(default_factory=dict)  # labels of the whole mesh
    subsets: list[LabelledFaces] = field(default_factory=list)
    walkable: bool = True  # whether its faces may support the character


@dataclass
class PointCloud:
    """A point cloud (scanned scenes: HPS, LaserHuman)."""

    name: str
    points: np.ndarray  # (N, 3) float
    colors: np.ndarray | None = None  # (N, 3) float in [0, 1]
    width: float = 0.02  # display diameter in source units
    labels: dict[str, list[str]] = field(default_factory=dict)


@dataclass
class TextAnnotation:
    """A description that came with the scene (LaserHuman), optionally tied to a motion."""

    text: str
    motion: str = ""  # name of the ReferenceMotion it describes, if any
    start_frame: int = 0
    end_frame: int = -1


@dataclass
class ReferenceMotion:
    """Human motion recorded in the scene, kept as its raw SMPL parameters."""

    name: str
    fps: float
    arrays: dict[str, np.ndarray]  # e.g. poses (T, 72), trans (T, 3), betas (10,)
    texts: list[str] = field(default_factory=list)


@dataclass
class SceneData:
    """Everything a converter read from one source, before normalisation."""

    dataset: str  # "replica", "matterport3d", "hps", "laserhuman", "heightmap", "mesh", "terrain"
    format: str  # e.g. "ply", "house+ply", "pointcloud-zip", "pfnn-txt"
    source_file: str
    meters_per_unit: float = 1.0
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)  # the source's up direction, in its own axes
    meshes: list[MeshPart] = field(default_factory=list)
    clouds: list[PointCloud] = field(default_factory=list)
    texts: list[TextAnnotation] = field(default_factory=list)
    motions: list[ReferenceMotion] = field(default_factory=list)
    goals: list[Goal] = field(default_factory=list)  # already in internal coordinates

    def check(self) -> None:
        """Reject what would make a broken stage: empty, non-finite, out-of-range indices."""
        src = self.source_file
        if not self.meshes and not self.clouds:
            raise InputError(src, "no geometry found")
        for m in self.meshes:
            if len(m.points) == 0 or len(m.face_counts) == 0:
                raise InputError(src, f"mesh '{m.name}' is empty")
            if not np.isfinite(m.points).all():
                raise InputError(src, f"mesh '{m.name}' has NaN or infinite coordinates")
            if int(m.face_counts.sum()) != len(m.face_indices):
                raise InputError(src, f"mesh '{m.name}': face counts do not match the index list")
            if (m.face_counts < 3).any():
                raise InputError(src, f"mesh '{m.name}' has faces with fewer than 3 vertices")
            if m.face_indices.min() < 0 or m.face_indices.max() >= len(m.points):
                raise InputError(src, f"mesh '{m.name}' has face indices out of range")
        for c in self.clouds:
            if len(c.points) == 0:
                raise InputError(src, f"point cloud '{c.name}' is empty")
            if not np.isfinite(c.points).all():
                raise InputError(src, f"point cloud '{c.name}' has NaN or infinite coordinates")


@dataclass
class ConverterConfig:
    """Options every converter accepts. Subclasses add their own fields."""


class Converter(ABC):
    """Base class: ``detect`` a source, ``read`` it into ``SceneData``. Subclasses implement
    ``recognises`` and ``load``; the base turns I/O errors into "not mine" and ``InputError``.

    Subclasses set ``name`` (the ``--format`` value), ``description`` and, when they have
    options, ``Config`` (a dataclass subclassing ``ConverterConfig``).
    """

    name: ClassVar[str]
    description: ClassVar[str] = ""
    # Detection tries converters in ascending priority: specific dataset layouts (10) before
    # generic ones such as "any mesh trimesh reads" (90).
    priority: ClassVar[int] = 50
    Config: ClassVar[type[ConverterConfig]] = ConverterConfig

    def __init__(self, config: ConverterConfig | None = None):
        self.config = config if config is not None else self.Config()

    @classmethod
    def detect(cls, source: Path) -> bool:
        """True when ``source`` (a file or folder) looks like this converter's format."""
        try:
            return cls.recognises(Path(source))
        except OSError:  # an unreadable file or folder is simply not ours
            return False

    @classmethod
    @abstractmethod
    def recognises(cls, source: Path) -> bool:
        """The format check itself; ``detect`` turns I/O errors into "no"."""

    def read(self, source: Path) -> SceneData:
        """Read ``source``; anything unusable is an ``InputError`` naming the file."""
        try:
            return self.load(Path(source))
        except OSError as e:  # permissions, vanished files, I/O errors: name the file
            raise InputError(e.filename or source, f"cannot read ({e.strerror or e})") from None

    @abstractmethod
    def load(self, source: Path) -> SceneData:
        """The format's reader itself; ``read`` turns I/O errors into ``InputError``."""

    def input_files(self, source: Path) -> list[Path]:
        """The files ``load`` reads for ``source`` with this config: what ``cache_key`` hashes.

        The default is the file itself, or every file under a folder. A converter that reads
        only some of a folder's files (a Replica scene leaves its ``textures/`` alone) lists just
        those, so that a change to a file it never reads does not invalidate its conversions. The
        list must hold every file ``load`` would read (a missing optional file is simply left
        out), else a change to one left out would not be noticed. It must not raise for a source
        ``load`` rejects: it lists what exists and ``read`` reports the problem.
        """
        return _files_of(Path(source))

    def cache_key(self, source: Path) -> str:
        """Hash of the input bytes (``input_files``), the config and the converter version (for
        skipping work). Each file counts with its path relative to the source folder (for a
        file source: to the folder holding it), in sorted path order."""
        source = Path(source)
        base = source if source.is_dir() else source.parent
        h = hashlib.sha256()
        h.update(f"{self.name}:{CONVERTER_VERSION}:".encode())
        h.update(json.dumps(asdict(self.config), sort_keys=True, default=str).encode())
        for f in sorted(set(map(Path, self.input_files(source)))):
            h.update(os.fsencode(os.path.relpath(f, base)))
            update_with_file(h, f)
        return h.hexdigest()


def _files_of(source: Path) -> list[Path]:
    if source.is_dir():
        return sorted(p for p in source.rglob("*") if p.is_file())
    return [source]


# ----------------------------------------------------------------------------- helpers for converters


safe_name = child_name  # the stage's one naming rule (``stage.prims.child_name``), by its converter name


def mesh_part(ply: PlyMesh, name: str) -> MeshPart:
    """A ``MeshPart`` with the PLY's points, faces, normals and colours (no labels)."""
    return MeshPart(
        name=name,
        points=ply.points,
        face_counts=ply.face_counts,
        face_indices=ply.face_indices,
        normals=ply.normals,
        colors=ply.colors,
    )


def point_cloud(ply: PlyMesh, name: str, width: float = 0.02) -> PointCloud:
    """A ``PointCloud`` with the PLY's points and colours."""
    return PointCloud(name=name, points=ply.points, colors=ply.colors, width=width)
