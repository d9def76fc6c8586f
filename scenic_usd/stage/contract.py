"""The stage contract in code: paths, root-layer metadata, units and axes.

Every stage scenic-usd writes looks like this (``schemas/README.md`` is the long form)::

    /World                    Xform, kind assembly, the defaultPrim
      /World/Scene            Xform + ScenicSceneAPI (+ ScenicTextAnnotationAPI): geometry, surface field
      /World/Goals            Xform
        /World/Goals/Goal_000 Xform + ScenicGoalAPI, visited in scenic:goal:order
      /World/Character        Xform + ScenicCharacterAPI; generated motion lives under it: a
                              kind component model with an extentsHint over every sample, a
                              motionSample variant per sample; a sample shorter than the shot
                              holds its last pose to the shot's end

Internally everything is metres, Z up, 30 frames per second. A stage in other units or with Y
up is read through ``StageFrame``, which converts both ways.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Kind, Sdf, Tf, Usd, UsdGeom

import scenic_usd
from scenic_usd.errors import InputError
from scenic_usd.io.atomic import atomic_path

WORLD = Sdf.Path("/World")
SCENE = WORLD.AppendChild("Scene")
GOALS = WORLD.AppendChild("Goals")
CHARACTER = WORLD.AppendChild("Character")

FPS = 30.0
UP_AXIS = UsdGeom.Tokens.z
METERS_PER_UNIT = 1.0
USD_SUFFIXES = (".usda", ".usdc", ".usd", ".usdz")


def provenance() -> dict:
    """customLayerData every layer we write carries. No timestamp: the same input must give
    the same bytes, so outputs can be cached and compared by hash."""
    return {"scenic_usd": {"version": scenic_usd.__version__, "generator": "scenic-usd"}}


def author_root_metadata(layer: Sdf.Layer, start: float | None = None, end: float | None = None) -> None:
    """Author the metadata USD only honours on a root layer (it ignores it in sublayers)."""
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UP_AXIS)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, METERS_PER_UNIT)
    layer.timeCodesPerSecond = FPS
    layer.framesPerSecond = FPS
    if start is not None and end is not None:
        layer.startTimeCode = float(start)
        layer.endTimeCode = float(end)
    data = dict(layer.customLayerData)
    data.update(provenance())
    layer.customLayerData = data


def create_stage(path: str | os.PathLike | None = None) -> Usd.Stage:
    """A new in-memory stage that follows the contract. ``path`` only names it for
    ``save_stage``; nothing is written until then."""
    if path is not None:
        _check_usd_suffix(path)
        layer = Sdf.Layer.CreateAnonymous(Path(path).suffix)
    else:
        layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    author_root_metadata(layer, 0, 0)
    world = UsdGeom.Xform.Define(stage, WORLD)
    Usd.ModelAPI(world).SetKind(Kind.Tokens.assembly)
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Xform.Define(stage, GOALS)
    return stage


def open_stage(path: str | os.PathLike) -> Usd.Stage:
    """Open an existing stage, turning every way that can fail into an ``InputError``."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a folder, not a USD file")
    _check_usd_suffix(path)
    try:
        # Sdf.Layer.OpenAsAnonymous would detach it from the file; we want edits to target it
        # but never save implicitly, so open the layer and keep it unsaved until save_stage.
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise InputError(path, f"not a readable USD file ({usd_error_message(exc)})") from None
    if stage is None:
        raise InputError(path, "not a readable USD file")
    return stage


def save_stage(stage: Usd.Stage, path: str | os.PathLike | None = None) -> Path:
    """Write the stage's root layer to ``path`` (default: where it came from), atomically."""
    layer = stage.GetRootLayer()
    if path is None:
        if layer.anonymous:
            raise ValueError("an in-memory stage needs a path to be saved")
        path = layer.realPath
    path = Path(path)
    _check_usd_suffix(path)
    export_layer(layer, path)
    if not layer.anonymous and Path(layer.realPath) == path.resolve():
        layer.Reload()  # the file on disk is now the truth; drop the dirty state
    return path


def export_layer(layer: Sdf.Layer, path: str | os.PathLike) -> Path:
    """Stamp provenance on a layer and write it to ``path`` atomically (format by suffix)."""
    path = Path(path)
    data = dict(layer.customLayerData)
    data.update(provenance())
    layer.customLayerData = data
    with atomic_path(path) as tmp:
        if not layer.Export(str(tmp)):
            raise OSError(f"{path}: USD could not write the layer")
    return path


def _check_usd_suffix(path: str | os.PathLike) -> None:
    if Path(path).suffix.lower() not in USD_SUFFIXES:
        raise InputError(path, f"not a USD file name (expected one of {', '.join(USD_SUFFIXES)})")


def usd_error_message(exc: Exception) -> str:
    """The human part of a Tf error: USD prefixes it with the C++ function, file and line."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else "unknown USD error"
    if " : " in text:
        text = text.split(" : ", 1)[1]
    return text.strip().strip("'")[:200]


@dataclass(frozen=True)
class StageFrame:
    """Converts between a stage's own units and up axis and the internal metres, Z up."""

    meters_per_unit: float = 1.0
    up_axis: str = "Z"

    @classmethod
    def of(cls, stage: Usd.Stage) -> "StageFrame":
        mpu = UsdGeom.GetStageMetersPerUnit(stage) if stage.HasAuthoredMetadata("metersPerUnit") else 1.0
        up = str(UsdGeom.GetStageUpAxis(stage))
        return cls(meters_per_unit=float(mpu), up_axis=up)

    @property
    def rotation(self) -> np.ndarray:
        """3x3 matrix taking stage axes to internal (Z up) axes."""
        if self.up_axis == "Y":
            # +90 degrees about X: stage +Y (up) becomes +Z, stage +Z becomes -Y.
            return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        return np.eye(3)

    def to_internal(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return (p @ self.rotation.T) * self.meters_per_unit

    def from_internal(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return (p / self.meters_per_unit) @ self.rotation

    @property
    def matrix(self) -> np.ndarray:
        """4x4 row-vector matrix (USD convention) from stage space to internal space."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.T * self.meters_per_unit
        return m
