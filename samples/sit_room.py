"""A 7 x 6 m room to sit and lie in, written in the Replica layout like ``room.py`` (whose
writer it uses), so the sample goes through the real Replica converter. Furniture, boxes only:

* a chair, seat 0.45 x 0.45 with its top at 0.45 m, a back rest 8 cm thick (more than a 5 cm
  surface-field cell) up to 0.9 m behind its -x side: it faces +x;
* a sofa, seat 2.0 x 0.8 with its top at 0.42 m, a back rest up to 0.85 m along its +y long
  side (against the north wall) and an arm 0.6 m high at each end: it faces -y;
* a bed, 2.0 x 1.4 with its top at 0.5 m, long side along x against the south wall, a
  headboard 1.0 m high at its east (+x) end: it is open along its north (+y) long side;
* a small side table (top on legs) beside the sofa's west arm.

Each open side has at least 1 m of free floor in front of it, and the start (near the west
wall) reaches all of them over open floor. The open sides face three different ways, so a test
can tell that a sit or lie goal's front was found from the geometry, not assumed.
"""

from __future__ import annotations

from pathlib import Path

from room import _table, room_objects, write_room_replica

ROOM = (7.0, 6.0)  # floor size in metres, centred on the origin; walls 2.5 m high outside it
NAME = "sit_room"  # the Replica folder, hence the mesh prim and the stage's recorded source


CHAIR_SEAT = ((-2.0, 1.8, 0.225), (0.45, 0.45, 0.45))  # (centre, size): top at 0.45 m
SOFA_SEAT = ((1.0, 2.35, 0.21), (2.0, 0.8, 0.42))  # top at 0.42 m
BED_TOP = ((2.35, -2.25, 0.25), (2.0, 1.4, 0.5))  # top at 0.5 m

_FURNITURE = [  # (class, parts (centre (x, y, z), size (x, y, z))), in object id order from 6
    ("chair", [CHAIR_SEAT,
               ((-2.265, 1.8, 0.45), (0.08, 0.45, 0.9))]),  # back rest behind the seat (-x), to 0.9 m
    ("sofa", [SOFA_SEAT,
              ((1.0, 2.85, 0.425), (2.0, 0.2, 0.85)),  # back rest behind the seat (+y), to 0.85 m
              ((-0.075, 2.45, 0.3), (0.15, 1.0, 0.6)),  # west arm
              ((2.075, 2.45, 0.3), (0.15, 1.0, 0.6))]),  # east arm
    ("bed", [BED_TOP,
             ((3.4, -2.25, 0.5), (0.1, 1.4, 1.0))]),  # headboard at the east end
    ("table", _table(-0.6, 2.6, 0.5, 0.5, 0.55)),  # side table by the sofa's west arm
]
OBJECTS = room_objects(ROOM, _FURNITURE)  # (id, class, centre, size); one object may have several parts
CHAIR, SOFA, BED, TABLE = 6, 7, 8, 9  # object ids
CLASSES = {"floor": 1, "wall": 2, "chair": 3, "sofa": 4, "bed": 5, "table": 6}
PALETTE = {"floor": (170, 150, 120), "wall": (220, 220, 210), "chair": (110, 75, 45), "sofa": (60, 90, 160),
           "bed": (200, 190, 170), "table": (120, 80, 50)}
FRONT = {CHAIR: (1.0, 0.0), SOFA: (0.0, -1.0), BED: (0.0, 1.0)}  # the open side's outward direction

# The shot (make_samples.py): from the west wall into the room; sit on the chair (at the seat's
# centre, seat height, facing the chair's front); stand up and walk to open floor; lie down on
# the sofa (at the seat's centre, facing the sofa's front).
START = (-3.0, -1.0, 0.0, 0.0)  # x, y, z, heading (degrees)


def _top(part):
    (x, y, z), (_, _, h) = part
    return (x, y, round(z + h / 2, 6))


GOALS = [  # (x, y, z, heading, text, action, target object id or None)
    (-1.5, -0.5, 0.0, 60.0, "a person walks forward", "", None),
    (*_top(CHAIR_SEAT), 0.0, "a person sits down on the chair", "sit", CHAIR),
    (0.0, 0.3, 0.0, 45.0, "a person stands up and walks", "", None),
    (*_top(SOFA_SEAT), -90.0, "a person lies down on the sofa", "lie", SOFA),
]


def object_path(oid: int) -> str:
    """The prim path the Replica converter gives object ``oid``."""
    cls = next(o[1] for o in OBJECTS if o[0] == oid)
    return f"/World/Scene/Geometry/{NAME}/object_{oid}_{cls}"


def write_sit_room_replica(folder: Path) -> Path:
    return write_room_replica(folder, OBJECTS, CLASSES, PALETTE)
