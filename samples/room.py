"""A small living room written in the Replica layout, so the room sample goes through the real
Replica converter: ``mesh.ply``, ``habitat/mesh_semantic.ply`` (per-face ``object_id``) and
``habitat/info_semantic.json``. Geometry: a 6 x 5 m floor, four walls, a sofa, a coffee
table and a dining table (tops on legs), a chair and a cabinet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

ROOM = (6.0, 5.0)  # floor size in metres, centred on the origin; walls 2.5 m high outside it


def _table(cx: float, cy: float, sx: float, sy: float, height: float, leg: float = 0.06):
    """A top 4 cm thick on four legs: the floor under it is free, the top is not walkable."""
    top = ((cx, cy, height - 0.02), (sx, sy, 0.04))
    legs = [((cx + dx * (sx / 2 - leg / 2), cy + dy * (sy / 2 - leg / 2), (height - 0.04) / 2),
             (leg, leg, height - 0.04)) for dx in (-1, 1) for dy in (-1, 1)]
    return [top] + legs


_FURNITURE = [  # (class, parts (centre (x, y, z), size (x, y, z))), in object id order from 6
    ("sofa", [((1.4, 1.9, 0.22), (2.0, 0.7, 0.44)),  # seat
              ((1.4, 2.35, 0.425), (2.0, 0.2, 0.85))]),  # back rest, same object
    ("table", _table(1.4, 0.65, 1.0, 0.55, 0.42)),  # the coffee table
    ("table", _table(-1.2, 0.0, 1.6, 0.9, 0.75)),  # the dining table
    ("chair", [((-1.2, -0.75, 0.225), (0.45, 0.45, 0.45)),  # seat, at the dining table's south side
               ((-1.2, -0.95, 0.675), (0.45, 0.05, 0.45))]),  # back rest
    ("cabinet", [((1.6, -2.25, 0.45), (1.2, 0.45, 0.9))]),
]
def room_objects(room: tuple[float, float], furniture) -> list:
    """(id, class, centre (x, y, z), size (x, y, z)) boxes: a floor of ``room`` (x, y) metres
    centred on the origin, four walls 2.5 m high outside it (ids 1-5), then ``furniture``
    ((class, parts) with parts (centre, size)) from id 6, one id per piece of furniture."""
    w, d = room[0] / 2, room[1] / 2
    return [
        (1, "floor", (0.0, 0.0, -0.05), (room[0], room[1], 0.1)),
        (2, "wall", (0.0, d + 0.05, 1.25), (room[0] + 0.2, 0.1, 2.5)),
        (3, "wall", (0.0, -d - 0.05, 1.25), (room[0] + 0.2, 0.1, 2.5)),
        (4, "wall", (w + 0.05, 0.0, 1.25), (0.1, room[1], 2.5)),
        (5, "wall", (-w - 0.05, 0.0, 1.25), (0.1, room[1], 2.5)),
    ] + [(6 + k, cls, c, size) for k, (cls, parts) in enumerate(furniture) for c, size in parts]


OBJECTS = room_objects(ROOM, _FURNITURE)  # one object may have several parts
SOFA = 6  # object ids
CLASSES = {"floor": 1, "wall": 2, "sofa": 3, "table": 4, "chair": 5, "cabinet": 6}
PALETTE = {"floor": (170, 150, 120), "wall": (220, 220, 210), "sofa": (60, 90, 160), "table": (120, 80, 50),
           "chair": (110, 75, 45), "cabinet": (150, 120, 90)}

# The shot the sample is made for (make_samples.py): from the south-west corner to the far side
# of the dining table, which lies on the straight line; on to the open floor south of the
# coffee table; then to the sofa, with the coffee table on the straight line. The planner walks
# around both tables.
START = (-2.3, -1.9, 0.0, 60.0)  # x, y, z, heading (degrees)
GOALS = [  # (x, y, heading, text)
    (-1.2, 1.2, 0.0, "a person walks forward"),
    (1.4, -0.4, 90.0, "a person walks forward"),
]
SIT = (1.4, 1.24, 90.0, "walk to the sofa")  # between the coffee table and the sofa: sit on it


def object_path(oid: int) -> str:
    """The prim path the Replica converter gives object ``oid``."""
    cls = next(o[1] for o in OBJECTS if o[0] == oid)
    return f"/World/Scene/Geometry/room_0/object_{oid}_{cls}"


def _ply_bytes(points, colors, faces, object_ids=None) -> bytes:
    header = [
        "ply", "format binary_little_endian 1.0", f"element vertex {len(points)}",
        "property float x", "property float y", "property float z",
        "property float nx", "property float ny", "property float nz",
        "property uchar red", "property uchar green", "property uchar blue",
        f"element face {len(faces)}", "property list uchar int vertex_indices",
    ]
    if object_ids is not None:
        header.append("property int object_id")
    header.append("end_header")
    normals = np.zeros_like(points)
    vdtype = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    v = np.empty(len(points), vdtype)
    v["p"], v["n"], v["c"] = points, normals, colors
    fields = [("k", "u1"), ("i", "<i4", 3)] + ([("o", "<i4")] if object_ids is not None else [])
    f = np.empty(len(faces), np.dtype(fields))
    f["k"], f["i"] = 3, faces
    if object_ids is not None:
        f["o"] = object_ids
    return ("\n".join(header) + "\n").encode() + v.tobytes() + f.tobytes()


def write_room_replica(folder: Path, objects=None, classes=None, palette=None) -> Path:
    """Write ``objects`` (``(id, class, centre, size)`` boxes; default this room's ``OBJECTS``,
    with ``CLASSES`` and ``PALETTE``) as a Replica scene folder. ``sit_room.py`` passes its own."""
    folder = Path(folder)
    objects = OBJECTS if objects is None else objects
    classes = CLASSES if classes is None else classes
    palette = PALETTE if palette is None else palette
    (folder / "habitat").mkdir(parents=True, exist_ok=True)
    points, colors, faces, ids = [], [], [], []
    offset = 0
    for oid, cls, centre, size in objects:
        box = trimesh.creation.box(extents=size)
        box.apply_translation(centre)
        points.append(box.vertices)
        colors.append(np.tile(palette[cls], (len(box.vertices), 1)))
        faces.append(box.faces + offset)
        ids.append(np.full(len(box.faces), oid))
        offset += len(box.vertices)
    points, colors = np.concatenate(points), np.concatenate(colors)
    faces, ids = np.concatenate(faces), np.concatenate(ids)
    (folder / "mesh.ply").write_bytes(_ply_bytes(points, colors, faces))
    (folder / "habitat" / "mesh_semantic.ply").write_bytes(_ply_bytes(points, colors, faces, ids))
    entries = []
    object_ids = sorted(set(o[0] for o in objects))
    for oid in object_ids:
        parts = [o for o in objects if o[0] == oid]
        lo = np.min([np.subtract(c, np.divide(z, 2)) for _, _, c, z in parts], axis=0)
        hi = np.max([np.add(c, np.divide(z, 2)) for _, _, c, z in parts], axis=0)
        entries.append({"id": oid, "class_id": classes[parts[0][1]], "class_name": parts[0][1],
                        "oriented_bbox": {"abb": {"center": ((lo + hi) / 2).tolist(), "sizes": (hi - lo).tolist()},
                                          "orientation": {"rotation": [0, 0, 0, 1], "translation": [0, 0, 0]}}})
    info = {"classes": [{"id": i, "name": n} for n, i in classes.items()], "objects": entries,
            "id_to_label": [0] + [classes[next(o[1] for o in objects if o[0] == oid)] for oid in object_ids],
            "gravity_dir": [0.0, 0.0, -1.0]}
    (folder / "habitat" / "info_semantic.json").write_text(json.dumps(info, indent=1))
    return folder
