"""HPS (Human POSEitioning System, Guzov et al. 2021): scanned scenes plus SMPL motion.

The release ships each scene scan as an archive ``<Scene>-pc.zip`` (the cloudrender demo calls it
``MPI_Etage6.zip``) whose ``<folder>/pointcloud.ply`` is a large point cloud (x, y, z, usually
colours); motions as pickles ``<SUB>_<Scene>_<take>.pkl`` = ``{"poses": (N, 72) SMPL axis-angle,
"transes": (N, 3)}`` and subject shapes as ``<SUB>.json`` = ``{"betas": [...]}``.

Source: the scene zip itself (motion pickles next to it whose name contains the scene name are
read too), or a folder holding one scene zip with motion pickles and subject jsons beside it (or
one folder level down, e.g. ``hps_smpl/``, ``hps_betas/``; all pickles found are read). The point
cloud is read straight from the zip, never extracted, and a zip with entries that would escape
an extraction folder (absolute paths, ``..``, links) is rejected. Pickles go through the
restricted unpickler (numpy and builtin types only) unless ``trust_pickle`` is set.

Output: one ``PointCloud`` (the scene) and one ``ReferenceMotion`` per pickle with arrays
``poses`` (N, 72), ``trans`` (N, 3) (the pickle's ``transes``) and, when the subject json is
found, ``betas``; frame rate 30 (the HPS head camera rate; cloudrender plays them at 1/30 s).

Units and axes: HPS scans are metric and gravity aligned with Z up (the release's renderer
places its camera at z = 2 m and lights the scene along -Z), so ``up_axis`` defaults to ``Z``.
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from scenic_usd.converters._ply import read_ply_mesh
from scenic_usd.converters.base import Converter, ConverterConfig, ReferenceMotion, SceneData, point_cloud, safe_name
from scenic_usd.converters.mesh import axis_vector
from scenic_usd.errors import InputError
from scenic_usd.io.archive import find_member, find_members, member_where, open_member, open_zip
from scenic_usd.io.safe_pickle import load_pickle

__all__ = ["HPSConfig", "HPSConverter", "read_hps_motion", "scene_name_of"]

POINTCLOUD = "pointcloud.ply"


@dataclass
class HPSConfig(ConverterConfig):
    up_axis: str = "Z"  # HPS scans are Z-up
    fps: float = 30.0
    trust_pickle: bool = False  # load motion pickles with the unrestricted unpickler
    scene: str = ""  # which scene zip to read when a folder holds several
    motions: bool = True  # read the motion pickles found beside the scene


def scene_name_of(zip_path: Path) -> str:
    stem = zip_path.stem
    return stem[:-3] if stem.lower().endswith("-pc") else stem


def _zip_has_pointcloud(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as zf:
            return bool(find_members(zf, basename=POINTCLOUD))
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        return False


def _scene_zips(folder: Path) -> list[Path]:
    return [z for z in sorted(folder.glob("*.zip")) if z.is_file() and _zip_has_pointcloud(z)]


class HPSConverter(Converter):
    name: ClassVar[str] = "hps"
    description: ClassVar[str] = "HPS scene archive <Scene>-pc.zip (pointcloud.ply) with SMPL motion pickles"
    priority: ClassVar[int] = 10
    Config: ClassVar[type[ConverterConfig]] = HPSConfig

    @classmethod
    def recognises(cls, source: Path) -> bool:
        source = Path(source)
        if source.is_file():
            return source.suffix.lower() == ".zip" and _zip_has_pointcloud(source)
        if source.is_dir():
            return bool(_scene_zips(source))
        return False

    def input_files(self, source: Path) -> list[Path]:
        """The scene zip and, with ``motions``, the motion pickles beside it and the subject
        ``<SUB>.json`` each of them takes its betas from."""
        cfg: HPSConfig = self.config  # type: ignore[assignment]
        try:
            zip_path, folder, strict = _locate(Path(source), cfg.scene)
        except InputError:
            return []  # load reports it
        files = [zip_path]
        if cfg.motions:
            search = _search_dirs(folder, strict)
            for pkl in _motion_pickles(folder, scene_name_of(zip_path), strict):
                betas = _betas_file(pkl, [pkl.parent, *search])
                files += [pkl] + ([betas] if betas is not None else [])
        return files

    def load(self, source: Path) -> SceneData:
        source = Path(source)
        cfg: HPSConfig = self.config  # type: ignore[assignment]
        up = axis_vector(cfg.up_axis)
        if not math.isfinite(float(cfg.fps)) or cfg.fps <= 0:
            raise InputError("fps", f"must be a positive frame rate, got {cfg.fps!r}")
        zip_path, folder, strict = _locate(source, cfg.scene)
        scene = scene_name_of(zip_path)

        with open_zip(zip_path) as zf:
            member = find_member(zf, zip_path, POINTCLOUD)
            ply = read_ply_mesh(member, opener=lambda: open_member(zf, zip_path, member),
                                where=member_where(zip_path, member), faces="ignore")
        data = SceneData(dataset="hps", format="pointcloud-zip", source_file=str(source),
                         meters_per_unit=1.0, up=up, clouds=[point_cloud(ply, safe_name(scene, "scene"))])
        if cfg.motions:
            search = _search_dirs(folder, strict)
            for pkl in _motion_pickles(folder, scene, strict):
                data.motions.append(read_hps_motion(pkl, cfg.fps, cfg.trust_pickle, [pkl.parent, *search]))
        return data


def _locate(source: Path, scene: str) -> tuple[Path, Path, bool]:
    """(scene zip, folder of its motions, strict) for a zip or a folder source: strict (a zip
    source) reads only the pickles beside it named after its scene."""
    if source.is_dir():
        zips = _scene_zips(source)
        if scene:
            zips = [z for z in zips if scene_name_of(z) == scene or z.stem == scene]
        if not zips:
            raise InputError(source, "no HPS scene archive here (a <Scene>-pc.zip holding pointcloud.ply)"
                             + (f" named {scene}" if scene else ""))
        if len(zips) > 1:
            names = ", ".join(scene_name_of(z) for z in zips)
            raise InputError(source, f"holds {len(zips)} HPS scenes ({names}); choose one with the 'scene' option")
        return zips[0], source, False
    if source.is_file():
        return source, source.parent, True
    raise InputError(source, "not found")


def _search_dirs(folder: Path, strict: bool) -> list[Path]:
    """Where subject jsons are looked for (after the pickle's own folder)."""
    return [folder] if strict else [folder, *_subdirs(folder)]


def _subdirs(folder: Path) -> list[Path]:
    return [d for d in sorted(folder.iterdir()) if d.is_dir()] if folder.is_dir() else []


def _motion_pickles(folder: Path, scene: str, strict: bool) -> list[Path]:
    """Folder source: every pickle in it and one level down. Zip source (``strict``): the
    pickles next to the zip whose name contains the scene name."""
    if strict:
        found = [p for p in sorted(folder.glob("*.pkl")) if scene.lower() in p.stem.lower()]
    else:
        found = sorted(folder.glob("*.pkl")) + [p for d in _subdirs(folder) for p in sorted(d.glob("*.pkl"))]
    return [p for p in found if p.is_file()]


def _array(obj: Any, key: str, where: Path, cols: int) -> np.ndarray:
    if key not in obj:
        raise InputError(where, f"motion pickle has no '{key}' entry (expected 'poses' (N, 72) and 'transes' (N, 3))")
    try:
        arr = np.asarray(obj[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(where, f"'{key}' is not a numeric array") from None
    if arr.ndim != 2 or arr.shape[1] != cols or arr.shape[0] == 0:
        raise InputError(where, f"'{key}' has shape {arr.shape}, expected (N, {cols}) with N > 0")
    if not np.isfinite(arr).all():
        raise InputError(where, f"'{key}' has NaN or infinite values")
    return arr


def read_hps_motion(path: Path, fps: float = 30.0, trust: bool = False, search: list[Path] | None = None) -> ReferenceMotion:
    """One HPS motion pickle, with the subject's betas from ``<SUB>.json`` when found in ``search``."""
    obj = load_pickle(path, trust=trust)
    if not isinstance(obj, dict):
        raise InputError(path, f"motion pickle holds a {type(obj).__name__}, expected a dict with 'poses' and 'transes'")
    poses = _array(obj, "poses", path, 72)
    trans = _array(obj, "transes", path, 3)
    if len(poses) != len(trans):
        raise InputError(path, f"'poses' has {len(poses)} frames but 'transes' has {len(trans)}")
    arrays = {"poses": poses, "trans": trans}
    subject = path.stem.split("_")[0]
    betas_file = _betas_file(path, search)
    if betas_file is None:
        warnings.warn(f"{path}: no {subject}.json with the subject's betas found; the motion has no body shape", stacklevel=2)
    else:
        arrays["betas"] = _read_betas(betas_file)
    return ReferenceMotion(name=safe_name(path.stem, "motion"), fps=float(fps), arrays=arrays)


def _betas_file(pickle_path: Path, search: list[Path] | None = None) -> Path | None:
    """The first ``<SUB>.json`` (SUB: the pickle name's first ``_`` field) in ``search``."""
    subject = pickle_path.stem.split("_")[0]
    return next((d / f"{subject}.json" for d in (search or [pickle_path.parent]) if (d / f"{subject}.json").is_file()),
                None)


def _read_betas(path: Path) -> np.ndarray:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read ({e})") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(data, dict) or "betas" not in data:
        raise InputError(path, "expected a JSON object with 'betas'")
    try:
        betas = np.asarray(data["betas"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, "'betas' must be a list of numbers") from None
    if len(betas) == 0 or not np.isfinite(betas).all():
        raise InputError(path, "'betas' must be a non-empty list of finite numbers")
    return betas
