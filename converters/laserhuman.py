"""LaserHuman (Cong et al. 2024, 4DVLab/LaserHuman): text-annotated human motion in LiDAR scans.

Release layout (the root, or its ``data/`` folder)::

    process/<scene>.ply            dense scene point clouds (also accepted next to the pickle)
    pub_data.pkl                   (or pub_datas.pkl) a list with one dict per motion sequence:
        name          sequence name
        description   list of free-form texts describing the motion
        smpl_op       (M, 75): global orientation (3, axis-angle), translation (3), body pose (69)
        dense         {"R": 3x3 (or 9), "T": (3,), "dense_name": "<scene>.ply"}
        pc_data       names of the M per-frame LiDAR files; index: the sequence folder number
        other_1..4    (optional) further people in the sequence, laid out like smpl_op
    pc_img_folder/<index>/pc/<frame>.bin   per-frame LiDAR, float32 reshaped (-1, 5):
                                           x, y, z, intensity, one more channel

Frames: the motions (``smpl_op``) and the LiDAR frames are in the sequence's sparse LiDAR frame;
the dense cloud is in its own frame. ``dense.R``, ``dense.T`` are the pose of the LiDAR frame in
the dense scene::

    x_dense = R @ x_lidar + T            (the release's render code does the inverse,
                                          x_lidar = R.T @ (x_dense - T), on the dense cloud)

so placing a motion in the scene means rotating its global orientation by ``R`` and mapping the
body's root (pelvis) position through ``R, T``: with the SMPL pelvis offset ``j0`` (from betas),
``transl_dense = R @ (transl + j0) + T - j0`` and ``global_orient_dense = R * global_orient``.
That needs the body model, so motions stay raw here and carry ``dense_R`` (3, 3) and
``dense_T`` (3,) in their arrays; LiDAR frames (``lidar_frames`` > 0) are mapped into the dense
frame with the formula above, as points need no body model.

Output: ``PointCloud`` of the dense scene (only one scene per conversion: choose with ``scene``
when the pickle covers several), one ``ReferenceMotion`` per sequence (and per extra person) with
arrays ``global_orient`` (M, 3), ``transl`` (M, 3), ``body_pose`` (M, 69), ``dense_R``,
``dense_T``, and one ``TextAnnotation`` per description tied to the motion's name.

Frame rate: 10 fps by default, inferred from the LiDAR (262,144 points a frame = 128 x 2048, the
Ouster resolution that runs at 10 Hz); override with ``fps``. Metres, Z up (LiDAR frames are
gravity aligned; the render code crops the scene around the person along z).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from scenic_usd.converters._ply import read_ply_mesh
from scenic_usd.converters.base import point_cloud, safe_name
from scenic_usd.converters.base import Converter, ConverterConfig, PointCloud, ReferenceMotion, SceneData, TextAnnotation
from scenic_usd.converters.mesh import axis_vector
from scenic_usd.errors import InputError
from scenic_usd.io.safe_pickle import load_pickle

__all__ = ["LaserHumanConfig", "LaserHumanConverter", "read_lidar_frame", "lidar_to_dense"]

PICKLE_NAMES = ("pub_data.pkl", "pub_datas.pkl")
OTHER_PEOPLE = ("other_1", "other_2", "other_3", "other_4")


@dataclass
class LaserHumanConfig(ConverterConfig):
    scene: str = ""  # dense scene (ply name without .ply) when the data covers several
    fps: float = 10.0
    up_axis: str = "Z"
    trust_pickle: bool = False  # load pub_data.pkl with the unrestricted unpickler
    lidar_frames: int = 0  # per sequence, this many LiDAR frames become point clouds (dense frame)
    max_points: int = 0  # keep at most this many dense-scene points (even stride); 0 keeps all


def _find_pickle(source: Path) -> Path | None:
    for d in (source, source / "data"):
        for name in PICKLE_NAMES:
            if (d / name).is_file():
                return d / name
    return None


def read_lidar_frame(path: Path) -> np.ndarray:
    """A LaserHuman LiDAR ``.bin``: float32 records of 5 values -> (N, 5) array."""
    try:
        raw = np.fromfile(path, dtype="<f4")
    except FileNotFoundError:
        raise InputError(path, "missing LiDAR frame") from None
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror or e})") from None
    if raw.size % 5:
        raise InputError(path, f"size is not a whole number of 5-float records ({raw.size} floats)")
    return raw.reshape(-1, 5)


def lidar_to_dense(points: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``x_dense = R @ x_lidar + T`` for (N, 3) points."""
    return points @ R.T + T


class LaserHumanConverter(Converter):
    name: ClassVar[str] = "laserhuman"
    description: ClassVar[str] = "LaserHuman data folder (pub_data.pkl + process/<scene>.ply)"
    priority: ClassVar[int] = 10
    Config: ClassVar[type[ConverterConfig]] = LaserHumanConfig

    @classmethod
    def recognises(cls, source: Path) -> bool:
        source = Path(source)
        return source.is_dir() and _find_pickle(source) is not None

    def input_files(self, source: Path) -> list[Path]:
        """Every file of the folder but the per-frame LiDAR under pc_img_folder/, which is read
        only with ``lidar_frames`` > 0 (thousands of files a sequence)."""
        files = super().input_files(source)
        if self.config.lidar_frames and self.config.lidar_frames > 0:  # type: ignore[attr-defined]
            return files
        return [f for f in files if "pc_img_folder" not in Path(f).parts]

    def load(self, source: Path) -> SceneData:
        source = Path(source)
        cfg: LaserHumanConfig = self.config  # type: ignore[assignment]
        up = axis_vector(cfg.up_axis)
        if not math.isfinite(float(cfg.fps)) or cfg.fps <= 0:
            raise InputError("fps", f"must be a positive frame rate, got {cfg.fps!r}")
        if source.is_file() and source.name in PICKLE_NAMES:
            pkl = source
        else:
            if not source.is_dir():
                raise InputError(source, "not found" if not source.exists() else "not a LaserHuman folder")
            pkl = _find_pickle(source)
            if pkl is None:
                raise InputError(source / "pub_data.pkl", "missing: a LaserHuman folder holds pub_data.pkl (in it or in data/)")
        data_dir = pkl.parent
        records = _records(load_pickle(pkl, trust=cfg.trust_pickle), pkl)

        scenes: dict[str, list[dict]] = {}
        for rec in records:
            scenes.setdefault(rec["scene"], []).append(rec)
        if cfg.scene:
            want = cfg.scene[:-4] if cfg.scene.lower().endswith(".ply") else cfg.scene
            if want not in scenes:
                raise InputError(pkl, f"no sequence in scene '{cfg.scene}' (scenes: {', '.join(sorted(scenes))})")
            scene = want
        elif len(scenes) > 1:
            raise InputError(pkl, f"covers {len(scenes)} scenes ({', '.join(sorted(scenes))}); choose one with the 'scene' option")
        else:
            scene = next(iter(scenes))
        chosen = scenes[scene]

        dense_path = _dense_path(data_dir, chosen[0]["dense_name"])
        if dense_path is None:
            expect = data_dir / "process" / _with_ply(chosen[0]["dense_name"])
            raise InputError(expect, f"missing: dense scene cloud of sequence '{chosen[0]['name']}' (dense_name in {pkl.name})")
        ply = read_ply_mesh(dense_path, faces="ignore")
        cloud = point_cloud(ply, safe_name(scene, "scene"))
        if cfg.max_points and cfg.max_points > 0 and len(cloud.points) > cfg.max_points:
            stride = -(-len(cloud.points) // int(cfg.max_points))
            cloud.points = np.ascontiguousarray(cloud.points[::stride])
            if cloud.colors is not None:
                cloud.colors = np.ascontiguousarray(cloud.colors[::stride])
        out = SceneData(dataset="laserhuman", format="pkl+ply", source_file=str(source),
                        meters_per_unit=1.0, up=up, clouds=[cloud])

        used: set[str] = set()
        for rec in chosen:
            base = safe_name(rec["name"], "motion")  # a repeated name prefers its sequence index
            name = safe_name(base if base not in used else f"{base}_{rec['index']}", "motion", used=used)
            people = [(name, rec["smpl_op"])] + [(f"{name}_{key}", arr) for key, arr in rec["others"]]
            for mname, op in people:
                out.motions.append(ReferenceMotion(
                    name=mname,
                    fps=float(cfg.fps),
                    arrays={
                        "global_orient": np.ascontiguousarray(op[:, 0:3]),
                        "transl": np.ascontiguousarray(op[:, 3:6]),
                        "body_pose": np.ascontiguousarray(op[:, 6:75]),
                        "dense_R": rec["R"].copy(),
                        "dense_T": rec["T"].copy(),
                    },
                    texts=list(rec["texts"]) if mname == name else [],
                ))
            for text in rec["texts"]:
                out.texts.append(TextAnnotation(text=text, motion=name, start_frame=0, end_frame=-1))
            if cfg.lidar_frames and cfg.lidar_frames > 0:
                out.clouds += _lidar_clouds(data_dir, rec, name, int(cfg.lidar_frames), pkl)
        return out


def _with_ply(name: str) -> str:
    return name if name.lower().endswith(".ply") else name + ".ply"


def _dense_path(data_dir: Path, dense_name: str) -> Path | None:
    fname = _with_ply(dense_name)
    for d in (data_dir / "process", data_dir, data_dir.parent / "process"):
        if (d / fname).is_file():
            return d / fname
    return None


def _records(obj: Any, pkl: Path) -> list[dict]:
    if isinstance(obj, np.ndarray) and obj.dtype == object:
        obj = list(obj.reshape(-1))
    if not isinstance(obj, (list, tuple)) or not obj:
        raise InputError(pkl, f"expected a non-empty list of sequence dicts, found {type(obj).__name__}")
    out = []
    for i, rec in enumerate(obj):
        where = f"record {i}"
        if not isinstance(rec, dict):
            raise InputError(pkl, f"{where} is a {type(rec).__name__}, expected a dict")
        for key in ("name", "smpl_op", "dense"):
            if key not in rec:
                raise InputError(pkl, f"{where} has no '{key}'")
        name = str(rec["name"])
        where = f"record {i} ('{name}')"
        op = _smpl_op(rec["smpl_op"], pkl, f"{where} smpl_op")
        dense = rec["dense"]
        if not isinstance(dense, dict) or not all(k in dense for k in ("R", "T", "dense_name")):
            raise InputError(pkl, f"{where}: 'dense' must be a dict with R, T and dense_name")
        try:
            R = np.asarray(dense["R"], dtype=np.float64).reshape(3, 3)
            T = np.asarray(dense["T"], dtype=np.float64).reshape(-1)[:3]
        except (TypeError, ValueError):
            raise InputError(pkl, f"{where}: dense R must have 9 numbers and T 3") from None
        if T.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(T).all()):
            raise InputError(pkl, f"{where}: dense R must have 9 finite numbers and T 3")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-2) or np.linalg.det(R) < 0:
            warnings.warn(f"{pkl}: {where}: dense R is not a rotation matrix", stacklevel=3)
        dense_name = str(dense["dense_name"])
        texts = rec.get("description", [])
        if isinstance(texts, str):
            texts = [texts]
        if isinstance(texts, np.ndarray):
            texts = list(texts.reshape(-1))
        if not isinstance(texts, (list, tuple)):
            raise InputError(pkl, f"{where}: 'description' must be a list of texts")
        others = []
        for key in OTHER_PEOPLE:
            if key in rec and rec[key] is not None:
                others.append((key, _smpl_op(rec[key], pkl, f"{where} {key}")))
        scene = Path(dense_name).stem if dense_name.lower().endswith(".ply") else dense_name
        out.append({
            "name": name, "index": rec.get("index", i), "smpl_op": op, "R": R, "T": T,
            "dense_name": dense_name, "scene": scene, "texts": [_text(t) for t in texts if _text(t).strip()],
            "pc_data": rec.get("pc_data", []), "others": others,
        })
    return out


def _text(t: Any) -> str:
    if isinstance(t, (bytes, bytearray)):
        return bytes(t).decode("utf-8", errors="replace")
    return str(t)


def _smpl_op(value: Any, pkl: Path, what: str) -> np.ndarray:
    try:
        op = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(pkl, f"{what} is not a numeric array") from None
    if op.ndim != 2 or op.shape[1] != 75 or op.shape[0] == 0:
        raise InputError(pkl, f"{what} has shape {op.shape}, expected (M, 75): orientation 3, translation 3, body pose 69")
    if not np.isfinite(op).all():
        raise InputError(pkl, f"{what} has NaN or infinite values")
    return op


def _lidar_clouds(data_dir: Path, rec: dict, motion: str, n: int, pkl: Path) -> list[PointCloud]:
    frames = list(rec["pc_data"])[:n] if rec["pc_data"] is not None else []
    clouds = []
    for k, fname in enumerate(frames):
        fname = str(fname)
        idx = str(rec["index"])
        cands = [data_dir / "pc_img_folder" / idx / "pc" / fname, data_dir / "pc_img_folder" / idx / fname,
                 data_dir / "pc_img_data" / idx / fname, data_dir / "pc_img_data" / idx / "pc" / fname]
        path = next((c for c in cands if c.is_file()), cands[0])
        frame = read_lidar_frame(path)
        xyz = frame[:, :3].astype(np.float64)
        keep = np.isfinite(xyz).all(axis=1)
        xyz = xyz[keep]
        if len(xyz) == 0:
            continue
        clouds.append(PointCloud(
            name=safe_name(f"{motion}_lidar_{k:04d}", "lidar"),
            points=lidar_to_dense(xyz, rec["R"], rec["T"]),
            labels={"lidar_frame": [str(k)], "motion": [motion]},
        ))
    return clouds
