"""Prim names and checked geometry prims: the one owner of each rule every writer shares.

In the style of NVIDIA's usd-exchange (``usdex.core.getValidChildName``, ``definePolyMesh``,
``definePointCloud``):

* ``child_name`` turns any string into a valid prim name and, given the names already used
  among the siblings, makes it unique there. Converters name their parts with it and the
  scene writer names prims with it, so a part keeps its name from the source to the stage.
* ``define_mesh`` and ``define_points`` check every input first (shapes, index ranges, finite
  values, a valid prim location) and raise ``InputError`` naming the prim before anything is
  authored, so a bad input never leaves a half-written prim on the stage. Only then do they
  author the geometry attributes; callers add what is theirs (labels, subsets, skinning).
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from scenic_usd.errors import InputError

__all__ = ["child_name", "define_mesh", "define_points"]


def _identifier(text: str) -> str:
    return "".join(c if (c.isascii() and (c.isalnum() or c == "_")) else "_" for c in text).strip("_")


def child_name(name: object, fallback: str = "part", *, used: set[str] | None = None) -> str:
    """A valid prim name (an identifier: [A-Za-z0-9_], not starting with a digit) from any string.

    Every other character becomes ``_`` (``mixamorig:Hips`` -> ``mixamorig_Hips``), leading and
    trailing underscores are dropped, a leading digit gets a ``_`` in front (``3rd`` -> ``_3rd``),
    and a name with nothing left is ``fallback``. With ``used`` (the names already taken among
    the siblings) a taken name gets the first free suffix ``_1``, ``_2``, ... and the result is
    added to ``used``.
    """
    out = _identifier(str(name)) or _identifier(str(fallback)) or "part"
    if out[0].isdigit():
        out = "_" + out
    if used is not None:
        base, i = out, 1
        while out in used:
            out, i = f"{base}_{i}", i + 1
        used.add(out)
    return out


# --------------------------------------------------------------------------- checks


def _prim_location(stage: Usd.Stage, path: str | Sdf.Path) -> Sdf.Path:
    """``path`` as an absolute prim path where a new prim may be defined, else InputError."""
    if not isinstance(stage, Usd.Stage):
        raise InputError(str(path), f"cannot define a prim: {stage!r} is not a USD stage")
    if not isinstance(path, Sdf.Path):
        text = str(path)
        if not text or not Sdf.Path.IsValidPathString(text):
            raise InputError(text or "<empty path>", "not a valid prim path")
        path = Sdf.Path(text)
    if not (path.IsAbsolutePath() and path.IsPrimPath()) or path == Sdf.Path.absoluteRootPath:
        raise InputError(str(path), "not an absolute prim path")
    if not Sdf.Path.IsValidIdentifier(path.name):
        raise InputError(str(path), f"'{path.name}' is not a valid prim name (see child_name)")
    at = path
    while at != Sdf.Path.absoluteRootPath:  # the nearest prim that exists, itself included
        prim = stage.GetPrimAtPath(at)
        if prim:
            if prim.IsInstanceProxy() or (at != path and prim.IsInstance()):
                raise InputError(str(path), f"is inside the instance {at}, which cannot be edited")
            break
        at = at.GetParentPath()
    return path


def _retype_check(stage: Usd.Stage, path: Sdf.Path, type_name: str) -> None:
    prim = stage.GetPrimAtPath(path)
    if prim and prim.GetTypeName() not in ("", type_name):
        raise InputError(str(path), f"is already a {prim.GetTypeName()}; will not redefine it as a {type_name}")


def _vectors(where: Sdf.Path, what: str, values, n: int | None = None) -> np.ndarray:
    """(N, 3) finite float32 (N = ``n`` when given), contiguous; ``what`` is plural ("points")."""
    a = np.asarray(values)
    if a.dtype.kind not in "fiu" or a.ndim != 2 or a.shape[1] != 3 or (n is not None and len(a) != n):
        want = f"({n}, 3)" if n is not None else "(N, 3)"
        raise InputError(str(where), f"{what} must be a {want} array of numbers, got shape {a.shape} ({a.dtype})")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if not np.isfinite(a).all():
        bad = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise InputError(str(where), f"{what[:-1]} {bad} is not finite ({a[bad].tolist()})")
    return a


def _color(where: Sdf.Path, color, n: int) -> tuple[np.ndarray, str]:
    """displayColor: one colour (3,) -> constant, or one per point (n, 3) -> vertex."""
    c = np.asarray(color)
    if c.shape == (3,):
        return _vectors(where, "display colours", c.reshape(1, 3)), UsdGeom.Tokens.constant
    return _vectors(where, "display colours", c, n), UsdGeom.Tokens.vertex


def _indices(where: Sdf.Path, what: str, values) -> np.ndarray:
    a = np.asarray(values)
    if a.ndim != 1 or (a.dtype.kind not in "iu" and len(a)):
        raise InputError(str(where), f"{what} must be a 1-D array of integers, got shape {a.shape} ({a.dtype})")
    if len(a) and (a.min() < np.iinfo(np.int32).min or a.max() > np.iinfo(np.int32).max):
        raise InputError(str(where), f"{what} do not fit USD's 32-bit integers")
    return np.ascontiguousarray(a, dtype=np.int32)


def _extent(pts: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray([Gf.Vec3f(*pts.min(0).tolist()), Gf.Vec3f(*pts.max(0).tolist())])


# --------------------------------------------------------------------------- define


def define_mesh(
    stage: Usd.Stage,
    path: str | Sdf.Path,
    points,
    face_counts,
    face_indices,
    *,
    normals=None,
    display_color=None,
    animated_extent: bool = False,
) -> UsdGeom.Mesh:
    """A polygon mesh at ``path``, every input checked before anything is authored.

    points (V, 3), V >= 1, finite; face_counts (F,), F >= 1, each at least 3; face_indices
    (sum of face_counts,) integers in [0, V). normals: None or (V, 3) finite, authored with
    vertex interpolation. display_color: None, one colour (3,) (constant) or one per vertex
    (V, 3) (vertex). The mesh is single-sided, right-handed, with no subdivision. Its extent is
    the points' bounds, or with ``animated_extent`` an attribute with no value for the caller
    to time-sample (a skinned body's extent follows its pose).

    Returns the mesh; its point and index attributes hold USD's copies of the arrays.
    Raises InputError (naming the prim) on bad input, leaving the stage untouched.
    """
    path = _prim_location(stage, path)
    pts = _vectors(path, "points", points)
    if len(pts) == 0:
        raise InputError(str(path), "a mesh needs at least one point")
    counts = _indices(path, "face vertex counts", face_counts)
    flat = _indices(path, "face vertex indices", face_indices)
    if len(counts) == 0:
        raise InputError(str(path), "a mesh needs at least one face")
    if (counts < 3).any():
        i = int(np.argmax(counts < 3))
        raise InputError(str(path), f"face {i} has {int(counts[i])} vertices (a face needs at least 3)")
    if int(counts.sum(dtype=np.int64)) != len(flat):
        raise InputError(str(path), f"face vertex counts add up to {int(counts.sum(dtype=np.int64))}, "
                                    f"but there are {len(flat)} face vertex indices")
    if flat.min() < 0 or flat.max() >= len(pts):
        bad = int(np.flatnonzero((flat < 0) | (flat >= len(pts)))[0])
        raise InputError(str(path), f"face vertex index {bad} is {int(flat[bad])}, out of range for {len(pts)} points")
    nrm = None if normals is None else _vectors(path, "normals", normals, len(pts))
    color = None if display_color is None else _color(path, display_color, len(pts))
    _retype_check(stage, path, "Mesh")

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(flat))
    mesh.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr().Set(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr().Set(False)
    extent = mesh.CreateExtentAttr()
    if not animated_extent:
        extent.Set(_extent(pts))
    if nrm is not None:
        mesh.CreateNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(nrm))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if color is not None:
        _author_color(mesh, *color)
    return mesh


def define_points(stage: Usd.Stage, path: str | Sdf.Path, points, *, width: float, display_color=None) -> UsdGeom.Points:
    """A point cloud at ``path``, every input checked before anything is authored.

    points (N, 3), N >= 1, finite; width: one finite diameter > 0 for every point (constant).
    display_color: None, one colour (3,) (constant) or one per point (N, 3) (vertex). The
    extent is the points' bounds. Raises InputError (naming the prim) on bad input, leaving
    the stage untouched.
    """
    path = _prim_location(stage, path)
    pts = _vectors(path, "points", points)
    if len(pts) == 0:
        raise InputError(str(path), "a point cloud needs at least one point")
    w = float(width)
    if not (np.isfinite(w) and w > 0):
        raise InputError(str(path), f"point width must be a finite number above 0, got {width}")
    color = None if display_color is None else _color(path, display_color, len(pts))
    _retype_check(stage, path, "Points")

    prim = UsdGeom.Points.Define(stage, path)
    prim.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts))
    prim.CreateWidthsAttr().Set(Vt.FloatArray([w]))
    prim.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    prim.CreateExtentAttr().Set(_extent(pts))
    if color is not None:
        _author_color(prim, *color)
    return prim


def _author_color(gprim: UsdGeom.Gprim, colors: np.ndarray, interpolation: str) -> None:
    primvar = gprim.CreateDisplayColorPrimvar()
    primvar.Set(Vt.Vec3fArray.FromNumpy(colors))
    primvar.SetInterpolation(interpolation)
