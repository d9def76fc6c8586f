"""Writers of small scene fixtures in the exact layouts of the datasets' releases.

A plain module (``tests/`` has no ``__init__.py``; pytest's default "prepend" import mode puts
``tests/`` on ``sys.path``), imported by tests as ``from fixtures_scenes import write_replica``.
Every writer takes the folder to write into and returns a small dict of what it wrote;
``box`` and ``merge`` build closed triangle meshes in memory (surface and planner tests).
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

PLY_NP = {
    "char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
    "float": "f4", "double": "f8",
}


def write_ply(
    path: Path,
    vertices: dict[str, tuple[str, np.ndarray]],
    faces: Sequence[Sequence[int]] | np.ndarray | None = None,
    face_props: dict[str, tuple[str, np.ndarray]] | None = None,
    fmt: str = "binary_little_endian",
    count_type: str = "uchar",
    index_type: str = "int",
    index_name: str = "vertex_indices",
    face_props_first: bool = False,
    comments: Iterable[str] = (),
    extra_elements: str = "",
) -> Path:
    """Write a PLY by hand (not through plyfile, so the bytes are exactly the layout given).

    ``vertices``: ordered ``{name: (ply type, values)}``; ``faces``: index lists (any sizes);
    ``face_props``: per-face scalars written after (or, ``face_props_first``, before) the list.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    face_props = face_props or {}
    nv = len(next(iter(vertices.values()))[1])
    lines = ["ply", f"format {fmt} 1.0", *[f"comment {c}" for c in comments], f"element vertex {nv}"]
    lines += [f"property {t} {n}" for n, (t, _) in vertices.items()]
    if faces is not None:
        lines.append(f"element face {len(faces)}")
        fp = [f"property {t} {n}" for n, (t, _) in face_props.items()]
        lst = f"property list {count_type} {index_type} {index_name}"
        lines += (fp + [lst]) if face_props_first else ([lst] + fp)
    if extra_elements:
        lines.append(extra_elements.rstrip("\n"))
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")
    with open(path, "wb") as f:
        f.write(head)
        if fmt == "ascii":
            cols = [v for _, v in vertices.values()]
            for i in range(nv):
                f.write((" ".join(_fmt(c[i]) for c in cols) + "\n").encode())
            if faces is not None:
                pcols = [v for _, v in face_props.values()]
                for i, face in enumerate(faces):
                    lst = [str(len(face))] + [str(int(x)) for x in face]
                    props = [_fmt(c[i]) for c in pcols]
                    parts = (props + lst) if face_props_first else (lst + props)
                    f.write((" ".join(parts) + "\n").encode())
            return path
        bo = "<" if fmt == "binary_little_endian" else ">"
        vdt = np.dtype([(n, bo + PLY_NP[t]) for n, (t, _) in vertices.items()])
        rec = np.empty(nv, vdt)
        for n, (_, v) in vertices.items():
            rec[n] = v
        f.write(rec.tobytes())
        if faces is not None:
            cdt = np.dtype(bo + PLY_NP[count_type])
            idt = np.dtype(bo + PLY_NP[index_type])
            pdts = {n: np.dtype(bo + PLY_NP[t]) for n, (t, _) in face_props.items()}
            out = bytearray()
            for i, face in enumerate(faces):
                props = b"".join(np.asarray(v[i], dtype=pdts[n]).tobytes() for n, (_, v) in face_props.items())
                lst = np.asarray(len(face), cdt).tobytes() + np.asarray(face, idt).tobytes()
                out += (props + lst) if face_props_first else (lst + props)
            f.write(bytes(out))
    return path


def _fmt(x) -> str:
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    return str(int(x))


def grid(nx: int, ny: int, z: float = 0.0, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat (nx x ny)-quad grid in the XY plane: points ((nx+1)(ny+1), 3), quads (nx*ny, 4)."""
    xs, ys = np.meshgrid(np.arange(nx + 1) * size, np.arange(ny + 1) * size, indexing="xy")
    pts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1).astype(np.float32)
    quads = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            quads.append([a, a + 1, a + nx + 2, a + nx + 1])
    return pts, np.array(quads, dtype=np.int64)


def _vertex_dict(pts: np.ndarray, normals: bool = True, colors: bool = True, alpha: bool = False):
    v = {"x": ("float", pts[:, 0]), "y": ("float", pts[:, 1]), "z": ("float", pts[:, 2])}
    if normals:
        v |= {"nx": ("float", np.zeros(len(pts))), "ny": ("float", np.zeros(len(pts))), "nz": ("float", np.ones(len(pts)))}
    if colors:
        c = (np.arange(len(pts)) * 37) % 256
        v |= {"red": ("uchar", c), "green": ("uchar", 255 - c), "blue": ("uchar", np.full(len(pts), 128))}
    if alpha:
        v["alpha"] = ("uchar", np.full(len(pts), 255))
    return v


# ----------------------------------------------------------------------------- Replica


REPLICA_CLASSES = [{"id": 1, "name": "floor"}, {"id": 2, "name": "rug"}, {"id": 3, "name": "wall"}]


def write_replica(root: Path, *, semantic: bool = True, info: bool = True, same_faces: bool = False,
                  gravity: Sequence[float] | None = (0.0, 0.0, -1.0), alpha: bool = True) -> dict:
    """A Replica scene: mesh.ply (4x3 quads), habitat/mesh_semantic.ply, habitat/info_semantic.json.

    The semantic mesh has the same vertices but (unless ``same_faces``) its own polygons: two
    quads split into triangles, so 14 faces against mesh.ply's 12, with object ids 1 (floor,
    10 faces), 2 (rug, 4 faces).
    """
    root = Path(root)
    pts, quads = grid(4, 3)
    write_ply(root / "mesh.ply", _vertex_dict(pts, alpha=alpha), faces=quads)
    (root / "textures").mkdir(parents=True, exist_ok=True)
    out = {"vertices": len(pts), "mesh_faces": len(quads)}
    if not semantic:
        return out
    if same_faces:
        sfaces = [list(q) for q in quads]
        ids = np.array([1] * 8 + [2] * 4)
    else:
        sfaces = [list(q) for q in quads[:10]]
        for q in quads[10:]:  # the last two quads as two triangles each
            sfaces += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
        ids = np.array([1] * 10 + [2] * 4)
    write_ply(root / "habitat" / "mesh_semantic.ply", _vertex_dict(pts), faces=sfaces,
              face_props={"object_id": ("int", ids)})
    if info:
        doc = {
            "classes": REPLICA_CLASSES,
            "objects": [
                {"id": 1, "class_id": 1, "class_name": "floor",
                 "oriented_bbox": {"abb": {"center": [2, 1.5, 0], "sizes": [4, 3, 0.01]},
                                   "orientation": {"rotation": [0, 0, 0, 1], "translation": [0, 0, 0]}}},
                {"id": 2, "class_id": 2, "class_name": "rug",
                 "oriented_bbox": {"abb": {"center": [3, 2.5, 0], "sizes": [2, 1, 0.01]},
                                   "orientation": {"rotation": [0, 0, 0, 1], "translation": [0, 0, 0]}}},
            ],
            "id_to_label": [0, 1, 2],
        }
        if gravity is not None:
            doc["gravity_dir"] = list(gravity)
        (root / "habitat" / "info_semantic.json").write_text(json.dumps(doc))
    out |= {"semantic_faces": len(sfaces), "object_faces": {1: int((ids == 1).sum()), 2: int((ids == 2).sum())}}
    return out


# ----------------------------------------------------------------------------- Matterport3D


HOUSE_ID = "17DRP5sb8fy"


def house_text(house: str = HOUSE_ID, extra_lines: Sequence[str] = ()) -> str:
    lines = [
        "ASCII 1.1",
        f"H {house} house  1 1 3 1 4 3 3 2 0 1  0 0 0 0 0  0 0 0 4 3 3  0 0 0 0 0",
        "L 0 2 -  2 1.5 1.5  0 0 0 4 3 3  0 0 0 0 0",
        "R 0 0 0 0 l  1 1.5 1.5  0 0 0 2 3 3  2.5  0 0 0 0",
        "R 1 0 0 0 k  3 1.5 1.5  2 0 0 4 3 3  2.5  0 0 0 0",
        "P 0 0 1 door  2 0 0 2 1 2  0 0 0 0",
        "S 0 0 0 floor 1 1.5 0  0 0 1  0 0 0 2 3 0  0 0 0 0 0",
        "V 0 0 floor  0 0 0  0 0 1  0 0 0",
        "P pano0  0 0 0  1 1 1.5  0 0 0 0 0",
        "I 0 0 img0 0 0 " + " ".join(["1"] * 16) + "  " + " ".join(["1"] * 9) + "  1280 1024  1 1 1.5  0 0 0 0 0",
        "C 0 2 floor 2 floor 0 0 0 0 0",
        "C 1 12 kitchen#counter 26 counter 0 0 0 0 0",
        "C 2 7 wall 1 wall 0 0 0 0 0",
        "O 0 0 0  1 1.5 0  1 0 0  0 1 0  1 1.5 0.01 0 0 0 0 0 0 0 0",
        "O 1 1 1  3 1.5 0.5  1 0 0  0 1 0  1 1.5 0.5 0 0 0 0 0 0 0 0",
        "O 2 1 2  4 1.5 1.5  0 1 0  0 0 1  1.5 1.5 0.01 0 0 0 0 0 0 0 0",
        "E 0 0 0 3.0  1 1.5 0  0 0 0 2 3 0  0 0 0 0 0",
        "E 1 1 1 1.0  3 1.5 0.5  2 0 0 4 3 1  0 0 0 0 0",
        *extra_lines,
    ]
    return "\n".join(lines) + "\n"


def write_matterport(root: Path, house: str = HOUSE_ID, *, house_file: bool = True, house_ply: bool = True,
                     regions: bool = False, category_ids: Sequence[int] | None = None) -> dict:
    """``<root>/house_segmentations/<house>.{house,ply}`` (+ ``region_segmentations/region0..1``).

    The house mesh: a 4x3 grid of quads split into 24 triangles. Face category_id (the C
    record's label_id): 12 floor (2), 6 kitchen counter (12), 4 wall (7), 2 unlabelled (-1).
    """
    root = Path(root)
    hs = root / "house_segmentations"
    hs.mkdir(parents=True, exist_ok=True)
    pts, quads = grid(4, 3)
    tris = []
    for q in quads:
        tris += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
    n = len(tris)
    cats = np.array(category_ids if category_ids is not None else [2] * 12 + [12] * 6 + [7] * 4 + [-1] * 2)
    seg = np.array([0] * 12 + [1] * 6 + [2] * 4 + [-1] * 2)
    vd = _vertex_dict(pts)
    vd = {k: vd[k] for k in ("x", "y", "z", "nx", "ny", "nz")} | {"tx": ("float", np.zeros(len(pts))), "ty": ("float", np.zeros(len(pts)))} | {k: vd[k] for k in ("red", "green", "blue")}
    props = {"material_id": ("int", np.arange(n) % 3), "segment_id": ("int", seg), "category_id": ("int", cats)}
    if house_file:
        (hs / f"{house}.house").write_text(house_text(house))
    if house_ply:
        write_ply(hs / f"{house}.ply", vd, faces=tris, face_props=props)
    out = {"vertices": len(pts), "faces": n, "categories": {2: 12, 12: 6, 7: 4}}
    if regions:
        rs = root / "region_segmentations"
        rs.mkdir(parents=True, exist_ok=True)
        for r, sl in ((0, slice(0, 12)), (1, slice(12, 24))):
            rt = [list(t) for t in np.array(tris)[sl]]
            rprops = {k: (t, v[sl]) for k, (t, v) in props.items()}
            write_ply(rs / f"region{r}.ply", vd, faces=rt, face_props=rprops)
            segs = [int(s) * 10 + (i % 2) for i, s in enumerate(seg[sl])]
            (rs / f"region{r}.fsegs.json").write_text(json.dumps({"sceneId": f"mp3d.{house}_region{r}", "segIndices": segs}))
            groups = sorted(set(segs))
            sem = {"sceneId": f"mp3d.{house}_region{r}", "segGroups": [
                {"id": gi, "objectId": gi, "label": {0: "floor", 1: "counter", 2: "wall"}.get(g // 10, "misc"),
                 "segments": [g]} for gi, g in enumerate(groups) if g >= 0]}
            (rs / f"region{r}.semseg.json").write_text(json.dumps(sem))
    return out


# ----------------------------------------------------------------------------- HPS


def hps_motion(n: int = 8, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {"poses": rng.normal(0, 0.1, (n, 72)), "transes": np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)}


def write_hps(root: Path, scene: str = "MPI_Etage6", *, motions: bool = True, betas: bool = True,
              extra_entries: dict[str, bytes] | None = None, npoints: int = 500, ply_bytes: bytes | None = None,
              motion: dict | None = None, protocol: int = 2) -> dict:
    """``<root>/<scene>-pc.zip`` holding ``<scene>/pointcloud.ply``, plus
    ``SUB4_<scene>_working_standing.pkl`` and ``SUB4.json`` next to it."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    pts = (rng.random((npoints, 3)) * [10, 8, 3]).astype(np.float32)
    ply_path = root / "_pointcloud.ply"
    write_ply(ply_path, _vertex_dict(pts, normals=False))
    data = ply_bytes if ply_bytes is not None else ply_path.read_bytes()
    ply_path.unlink()
    zpath = root / f"{scene}-pc.zip"
    with zipfile.ZipFile(zpath, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(f"{scene}/pointcloud.ply", data)
        zf.writestr(f"{scene}/readme.txt", "HPS scan")
        for name, payload in (extra_entries or {}).items():
            zf.writestr(zipfile.ZipInfo(name), payload)
    out = {"zip": zpath, "points": npoints}
    if motions:
        m = motion if motion is not None else hps_motion()
        pkl = root / f"SUB4_{scene}_working_standing.pkl"
        with open(pkl, "wb") as f:
            pickle.dump(m, f, protocol=protocol)
        out["pickle"] = pkl
        out["frames"] = len(m["poses"]) if isinstance(m, dict) and "poses" in m else None
    if betas:
        (root / "SUB4.json").write_text(json.dumps({"betas": list(np.linspace(-1, 1, 10))}))
    return out


# ----------------------------------------------------------------------------- LaserHuman


def laserhuman_records(scenes: Sequence[str] = ("spst",), frames: int = 6) -> list[dict]:
    rng = np.random.default_rng(2)
    recs = []
    for i, scene in enumerate(scenes):
        c, s = np.cos(0.3 * (i + 1)), np.sin(0.3 * (i + 1))
        recs.append({
            "name": f"seq_{i:03d}",
            "pc_data": [f"{k:06d}.bin" for k in range(frames)],
            "description": [f"A person walks to the pillar in {scene}.", "Someone walks forward and stops."],
            "smpl": None,
            "dense": {"R": [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0], "T": np.array([1.0, 2.0, 0.5]), "dense_name": f"{scene}.ply"},
            "smpl_op": rng.normal(0, 0.1, (frames, 75)).astype(np.float32),
            "index": i + 1,
        })
    return recs


def write_laserhuman(root: Path, scenes: Sequence[str] = ("spst",), *, frames: int = 6, lidar: bool = True,
                     records: list | None = None, dense: bool = True, npoints: int = 400) -> dict:
    """``<root>/data/{pub_data.pkl, process/<scene>.ply, pc_img_folder/<index>/pc/<frame>.bin}``."""
    root = Path(root)
    data = root / "data"
    (data / "process").mkdir(parents=True, exist_ok=True)
    recs = records if records is not None else laserhuman_records(scenes, frames)
    with open(data / "pub_data.pkl", "wb") as f:
        pickle.dump(recs, f, protocol=4)
    rng = np.random.default_rng(3)
    if dense:
        for scene in scenes:
            pts = (rng.random((npoints, 3)) * [20, 20, 4]).astype(np.float32)
            write_ply(data / "process" / f"{scene}.ply", _vertex_dict(pts, normals=False))
    if lidar and records is None:
        for rec in recs:
            d = data / "pc_img_folder" / str(rec["index"]) / "pc"
            d.mkdir(parents=True, exist_ok=True)
            for name in rec["pc_data"]:
                (rng.random((50, 5)).astype("<f4") * 5).tofile(d / name)
    return {"root": root, "data": data, "records": recs, "points": npoints}


# ----------------------------------------------------------------------------- hostile inputs


class _Evil:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def write_evil_pickle(path: Path, marker: Path, wrap: bool = True) -> Path:
    """A pickle that runs ``touch <marker>`` when loaded with the stock unpickler."""
    obj = {"poses": _Evil(str(marker)), "transes": [[0, 0, 0]]} if wrap else _Evil(str(marker))
    Path(path).write_bytes(pickle.dumps(obj, protocol=2))
    return Path(path)


def box(lo, hi):
    """Closed, outward-wound axis-aligned box."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = np.array(
        [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
         [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
        dtype=np.float64,
    )
    f = np.array(
        [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
         [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    )
    return v, f


def merge(*parts):
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def set_goals(stage_path, goals) -> Path:
    """Replace a converted stage's goals with ``goals`` (in order) and save it."""
    from scenic_usd.stage.contract import open_stage, save_stage
    from scenic_usd.stage.goals import add_goal, clear_goals

    stage = open_stage(stage_path)
    clear_goals(stage)
    for g in goals:
        add_goal(stage, g)
    save_stage(stage)
    return Path(stage_path)
