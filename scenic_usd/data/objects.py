"""Boxes that a motion implies: seats, backrests, lying surfaces, obstacles and stair steps.

The counterpart of terrain fitting for things the body touches other than the floor. A
``Box`` is an upright box (rotated only about the vertical), in the clip's world frame
(metres, Z up): ``centre`` (3,), ``half`` (3,) half-extents along its own x, y, z, ``yaw``
(radians, about +Z) and a ``kind``:

* interaction objects (SAMP): ``seat``, ``backrest``, ``lie`` (the surface a body lies on);
* terrain (LAFAN1 obstacles, warped stairs): ``obstacle``, ``step``. Terrain boxes are
  rasterised into the window's height patch (``rasterize``); interaction objects are stored
  beside it, so the heightmap stays the floor a person walks on.

An ``ObjectTrack`` is a box with the frame range ``[start, end)`` of the clip during which the
motion uses it; a window carries the tracks that overlap it.

In shards a window's boxes are rows of ``boxes`` (W, MAX_BOXES, 8) float32:
``cx, cy, cz, hx, hy, hz, yaw, kind_id`` with ``kind_id`` an index into ``BOX_KINDS``; unused
rows are all zero (``kind_id`` 0 = ``none``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenic_usd.motion._rot import wrap_angle, yaw_matrix

__all__ = ["Box", "ObjectTrack", "BOX_KINDS", "TERRAIN_KINDS", "INTERACTION_KINDS", "MAX_BOXES", "pack_boxes",
           "unpack_boxes", "transform_boxes", "mirror_boxes", "rasterize", "box_top", "points_in_box",
           "box_triangles", "interaction_frame"]

BOX_KINDS = ("none", "seat", "backrest", "lie", "obstacle", "step")
TERRAIN_KINDS = frozenset({"obstacle", "step"})
INTERACTION_KINDS = frozenset({"seat", "backrest", "lie"})
MAX_BOXES = 16  # per window: a flight of stairs in a 5.4 m patch has up to ~16 steps


@dataclass(frozen=True)
class Box:
    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0
    kind: str = "obstacle"

    def __post_init__(self):
        if self.kind not in BOX_KINDS[1:]:
            raise ValueError(f"unknown box kind {self.kind!r}; kinds: {', '.join(BOX_KINDS[1:])}")
        if min(self.half) <= 0:
            raise ValueError(f"box half-extents must be positive, got {self.half}")

    def row(self) -> np.ndarray:
        return np.array([*self.centre, *self.half, self.yaw, BOX_KINDS.index(self.kind)], dtype=np.float32)

    @classmethod
    def from_row(cls, row) -> Box:
        r = [float(v) for v in row]
        return cls(tuple(r[0:3]), tuple(r[3:6]), r[6], BOX_KINDS[int(round(r[7]))])

    def to_dict(self) -> dict:
        return {"centre": list(self.centre), "half": list(self.half), "yaw": self.yaw, "kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict) -> Box:
        return cls(tuple(d["centre"]), tuple(d["half"]), float(d.get("yaw", 0.0)), d["kind"])

    @property
    def top(self) -> float:
        return self.centre[2] + self.half[2]


@dataclass(frozen=True)
class ObjectTrack:
    box: Box
    start: int
    end: int  # exclusive

    def to_dict(self) -> dict:
        return {"box": self.box.to_dict(), "start": self.start, "end": self.end}

    @classmethod
    def from_dict(cls, d: dict) -> ObjectTrack:
        return cls(Box.from_dict(d["box"]), int(d["start"]), int(d["end"]))


def pack_boxes(boxes: list[Box], max_boxes: int = MAX_BOXES) -> np.ndarray:
    """(max_boxes, 8) float32 rows; the first ``max_boxes`` boxes, zero rows after them."""
    out = np.zeros((max_boxes, 8), dtype=np.float32)
    for k, b in enumerate(boxes[:max_boxes]):
        out[k] = b.row()
    return out


def unpack_boxes(rows: np.ndarray) -> list[Box]:
    return [Box.from_row(r) for r in np.asarray(rows) if int(round(float(r[7]))) != 0]


def transform_boxes(boxes: list[Box], centre, yaw: float, z0: float = 0.0) -> list[Box]:
    """Boxes in the frame of ``fitting.to_frame``: p' = Rz(-yaw) (p - (cx, cy, z0)), yaw' = yaw_b - yaw."""
    r = yaw_matrix(-yaw)
    off = np.array([centre[0], centre[1], z0])
    return [Box(tuple(float(v) for v in r @ (np.asarray(b.centre) - off)), b.half, wrap_angle(b.yaw - yaw), b.kind)
            for b in boxes]


def mirror_boxes(boxes: list[Box]) -> list[Box]:
    """y -> -y (``MotionClip.mirror``): centre y negated, yaw negated."""
    return [Box((b.centre[0], -b.centre[1], b.centre[2]), b.half, wrap_angle(-b.yaw), b.kind) for b in boxes]


def points_in_box(points: np.ndarray, box: Box, margin: float = 0.0) -> np.ndarray:
    """(N,) bool: points (N, 3) inside the box grown by ``margin`` on every side."""
    p = (np.asarray(points, dtype=np.float64) - np.asarray(box.centre)) @ yaw_matrix(box.yaw)  # into box axes
    return np.all(np.abs(p) <= np.asarray(box.half) + margin, axis=-1)


def box_top(box: Box, xy: np.ndarray) -> np.ndarray:
    """(N,) the box's top height over points xy (N, 2), -inf outside its footprint."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    p = np.concatenate([xy, np.full((len(xy), 1), box.centre[2])], axis=1)
    inside = points_in_box(p, box)
    return np.where(inside, box.top, -np.inf)


def rasterize(boxes: list[Box], size: int, cell: float, floor: float = 0.0) -> np.ndarray:
    """(size, size) float32 height patch: ``floor`` raised to the top of every terrain box.

    Pixel (i, j) has its centre at x = (j - (size-1)/2) cell, y = (i - (size-1)/2) cell (the
    shard contract's patch layout). Interaction objects (seat, backrest, lie) are left out.
    """
    half = (size - 1) / 2.0
    c = (np.arange(size) - half) * cell
    xx, yy = np.meshgrid(c, c)  # xx[i, j] = x of column j, yy[i, j] = y of row i
    xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
    h = np.full(len(xy), floor, dtype=np.float64)
    for b in boxes:
        if b.kind in TERRAIN_KINDS:
            h = np.maximum(h, box_top(b, xy))
    return h.reshape(size, size).astype(np.float32)


_UNIT_CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
_CUBE_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def box_triangles(boxes: list[Box]) -> np.ndarray:
    """(12 * len(boxes), 3, 3) the boxes' surfaces as triangles (the mesh the object features of a
    training window are computed from, as a stage object's are from its mesh)."""
    tris = [((_UNIT_CUBE * b.half) @ yaw_matrix(b.yaw).T + np.asarray(b.centre))[_CUBE_FACES] for b in boxes]
    return np.concatenate(tris) if tris else np.zeros((0, 3, 3))


def interaction_frame(boxes: list[Box], root_xy: np.ndarray) -> tuple[float, float, float] | None:
    """(x, y, yaw) of the object frame of a window's interaction object, or None without one.

    The frame of the interaction model (``scenic_usd.model.objects``): origin under the centre of
    the seat (or lying surface), +x the object's front. A ``seat``'s yaw is the seated hips'
    facing (``data.interaction``), which is its front. A ``lie`` box's yaw is the body's long axis,
    so its front is one of the two sides: the one the person is on (the approach or the get-up
    side) at the window's first frame, else its last; a window that lies throughout takes the
    left side (+90 deg).
    """
    seat = [b for b in boxes if b.kind == "seat"]
    if seat:
        b = seat[0]
        return b.centre[0], b.centre[1], b.yaw
    lie = [b for b in boxes if b.kind == "lie"]
    if not lie:
        return None
    b = lie[0]
    left = np.array([-np.sin(b.yaw), np.cos(b.yaw)])
    side = 1.0
    for xy in (root_xy[0], root_xy[-1]):
        off = float((np.asarray(xy, dtype=np.float64) - np.asarray(b.centre[:2])) @ left)
        if abs(off) > b.half[1]:
            side = np.sign(off)
            break
    return b.centre[0], b.centre[1], float(wrap_angle(b.yaw + side * np.pi / 2))
