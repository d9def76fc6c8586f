"""The SMPL 22-joint body skeleton: topology, rest offsets, and the MuJoCo importer.

Internal convention: metres, Z up, right-handed, and the rest pose (a T-pose) faces +X
with the body's left along +Y -- so heading 0 (``Goal.heading_deg``) is the rest facing.
Every rest rotation is the identity: a joint's rest offset is simply its position relative
to its parent in world axes.

The committed constants live in ``smpl_neutral.py``; ``parse_mujoco_smpl`` re-derives them
from the MuJoCo humanoid XML they came from (a test checks both agree when the XML exists).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from scenic_usd.body import smpl_neutral
from scenic_usd.body.geoms import Box, Capsule, Geom, Sphere
from scenic_usd.body.rotations import matrix_to_quaternion, quaternion_to_matrix
from scenic_usd.errors import InputError

SMPL22_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)  # fmt: skip
SMPL22_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
# The foot joints, in the order of every four-value foot-contact array (features, clips, the
# stage's scenic:motion:footContacts): left heel, right heel, left toe, right toe. SMPL's
# "ankle" joint is the heel and its "foot" joint the ball of the foot (the toe).
FOOT_JOINT_NAMES = ("left_ankle", "right_ankle", "left_foot", "right_foot")
FOOT_JOINTS = tuple(SMPL22_NAMES.index(n) for n in FOOT_JOINT_NAMES)  # (7, 8, 10, 11)


def mirror_from_names(names: tuple[str, ...]) -> tuple[int, ...]:
    """Left/right counterpart of every joint, pairing "left_*" with "right_*" (else itself)."""
    index = {n: i for i, n in enumerate(names)}

    def swap(n: str) -> str:
        if n.startswith("left_"):
            return "right_" + n[5:]
        return "left_" + n[6:] if n.startswith("right_") else n

    return tuple(index[swap(n)] for n in names)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint tree with rest offsets. J joints, ordered parents-first (parents[j] < j).

    offsets: (J, 3) rest position of each joint relative to its parent, metres, Z up.
    offsets[0] is zero: the pelvis sits wherever the root translation puts it.
    mirror: mirror[j] is j's left/right counterpart (j itself on the midline); mirroring a
    pose swaps joints by this map and negates Y (the left axis).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    mirror: tuple[int, ...]

    def __post_init__(self):
        offsets = np.array(self.offsets, dtype=np.float64)  # our own read-only copy
        offsets.setflags(write=False)
        object.__setattr__(self, "offsets", offsets)
        j = len(self.names)
        if len(self.parents) != j or offsets.shape != (j, 3) or len(self.mirror) != j:
            raise ValueError("names, parents, offsets (J, 3) and mirror must all have J joints")
        # Parents-first lets forward kinematics run in one pass over the joints.
        if self.parents[0] != -1 or any(not 0 <= p < i for i, p in enumerate(self.parents) if i):
            raise ValueError(f"joints must be ordered parents-first with a single root, got {self.parents}")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions in the rest pose, pelvis at the origin."""
        pos = np.zeros_like(self.offsets)
        for i in range(1, self.num_joints):
            pos[i] = pos[self.parents[i]] + self.offsets[i]
        return pos

    def leg_length(self) -> float:
        """Hip-knee plus knee-ankle bone length, averaged over both legs (metres)."""
        bone = lambda name: np.linalg.norm(self.offsets[self.index(name)])  # noqa: E731
        return float(np.mean([bone(f"{s}_knee") + bone(f"{s}_ankle") for s in ("left", "right")]))

    def height(self) -> float:
        """Vertical extent of the rest joints, lowest joint to the head joint (metres).

        Joint centres only: the body is taller (skull above the head joint, sole below the
        foot joint); ``BodyProxy.height`` measures the surface.
        """
        z = self.rest_positions()[:, 2]
        return float(z.max() - z.min())


SMPL22 = Skeleton(SMPL22_NAMES, SMPL22_PARENTS, smpl_neutral.OFFSETS, mirror_from_names(SMPL22_NAMES))


# --------------------------------------------------------------------------- MuJoCo import

# MuJoCo humanoid body -> SMPL joint, in SMPL22 order. L_Toe is SMPL's "foot" (the ball of
# the foot); Torso, Spine, Chest are spine1..3; L_Thorax is the collar bone.
MUJOCO_TO_SMPL = {
    "Pelvis": "pelvis", "L_Hip": "left_hip", "R_Hip": "right_hip", "Torso": "spine1",
    "L_Knee": "left_knee", "R_Knee": "right_knee", "Spine": "spine2", "L_Ankle": "left_ankle",
    "R_Ankle": "right_ankle", "Chest": "spine3", "L_Toe": "left_foot", "R_Toe": "right_foot",
    "Neck": "neck", "L_Thorax": "left_collar", "R_Thorax": "right_collar", "Head": "head",
    "L_Shoulder": "left_shoulder", "R_Shoulder": "right_shoulder", "L_Elbow": "left_elbow",
    "R_Elbow": "right_elbow", "L_Wrist": "left_wrist", "R_Wrist": "right_wrist",
}  # fmt: skip
# Bodies dropped as joints: the hands are SMPL joints 22/23, outside the 22-joint set.
# Their geoms are kept, moved onto the wrist, so the proxy still has hands.
MUJOCO_FOLDED = {"L_Hand": "L_Wrist", "R_Hand": "R_Wrist"}


class ParsedSMPL(NamedTuple):
    offsets: np.ndarray  # (22, 3) SMPL22 rest offsets, internal Z-up metres, offsets[0] = 0
    geoms: tuple[Geom, ...]  # in joint-local frames, internal axes, file order
    file_to_internal: np.ndarray  # (3, 3) signed permutation: v_internal = M @ v_file
    dropped: tuple[str, ...]  # MuJoCo bodies that are not SMPL22 joints (geoms folded)


def _vec(text: str | None, n: int, default: float = 0.0) -> np.ndarray:
    return np.array([float(v) for v in text.split()] if text else [default] * n, dtype=np.float64)


def _signed_axis(v: np.ndarray, what: str, where: str) -> np.ndarray:
    """The coordinate axis (+-e_i) that ``v`` points along; the file must be axis-aligned."""
    i = int(np.argmax(np.abs(v)))
    if abs(v[i]) < 0.8 * np.linalg.norm(v):
        raise InputError(where, f"{what} direction {v.round(3)} is not along a coordinate axis")
    e = np.zeros(3)
    e[i] = np.sign(v[i])
    return e


def _clean(v: np.ndarray) -> tuple[float, ...]:
    # Round away float noise from the axis change and hand shifts (0.084 + 0.0493); the XML
    # has 4 decimals, so 1e-6 m loses nothing. "+ 0.0" turns -0.0 into 0.0.
    return tuple(float(x) + 0.0 for x in np.round(v, 6))


def parse_mujoco_smpl(path: str | Path) -> ParsedSMPL:
    """Read SMPL22 rest offsets and collision geoms from a MuJoCo SMPL humanoid XML.

    The file's axis convention is *detected from the data*, not trusted from its name: up
    is pelvis -> head, left is right wrist -> left wrist, forward = left x up (so a mirrored
    file, whose toes would then point backwards, is rejected). The root body's own ``pos``
    (its placement in the MuJoCo world) is ignored.
    Supported: local coordinates, bodies without rotation, capsules given by ``fromto``,
    spheres, and boxes (optionally with ``quat``).
    """
    where = str(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise InputError(where, f"cannot read MuJoCo XML: {e}") from None
    compiler = root.find("compiler")
    if compiler is not None and compiler.get("coordinate", "local") != "local":
        raise InputError(where, "only <compiler coordinate=\"local\"/> files are supported")
    default_geom = root.find("default/geom")
    default_type = default_geom.get("type", "sphere") if default_geom is not None else "sphere"

    bodies: dict[str, tuple[str | None, np.ndarray, list[ET.Element]]] = {}

    def walk(el: ET.Element, parent: str | None) -> None:
        name = el.get("name", "")
        if any(el.get(k) for k in ("quat", "euler", "axisangle", "xyaxes", "zaxis")):
            raise InputError(where, f"body {name!r} has a rest rotation; only unrotated bodies are supported")
        bodies[name] = (parent, _vec(el.get("pos"), 3), el.findall("geom"))
        for child in el.findall("body"):
            walk(child, name)

    world = root.find("worldbody")
    for top in world.findall("body") if world is not None else []:
        walk(top, None)

    unknown = set(bodies) - set(MUJOCO_TO_SMPL) - set(MUJOCO_FOLDED)
    missing = set(MUJOCO_TO_SMPL) - set(bodies)
    if unknown or missing:
        problem = f"not the SMPL humanoid: unknown bodies {sorted(unknown)}, missing {sorted(missing)}"
        raise InputError(where, problem)
    order = list(MUJOCO_TO_SMPL)  # in SMPL22 order
    for b in order:  # the MuJoCo tree must be the SMPL tree
        parent = bodies[b][0]
        want = SMPL22_PARENTS[SMPL22_NAMES.index(MUJOCO_TO_SMPL[b])]
        got = SMPL22_NAMES.index(MUJOCO_TO_SMPL[parent]) if parent in MUJOCO_TO_SMPL else -1
        if got != want:
            raise InputError(where, f"body {b!r} hangs under {parent!r}, which is not its SMPL parent")
    for b, target in MUJOCO_FOLDED.items():
        if b in bodies and bodies[b][0] != target:
            raise InputError(where, f"body {b!r} must hang under {target!r}")

    offsets_file = np.stack([bodies[b][1] for b in order])
    offsets_file[0] = 0.0
    rest = np.zeros_like(offsets_file)
    for i in range(1, len(order)):
        rest[i] = rest[SMPL22_PARENTS[i]] + offsets_file[i]
    at = lambda name: rest[SMPL22_NAMES.index(name)]  # noqa: E731
    up = _signed_axis(at("head") - at("pelvis"), "up (pelvis to head)", where)
    left = _signed_axis(at("left_wrist") - at("right_wrist"), "left (right to left wrist)", where)
    forward = np.cross(left, up)
    if not np.any(forward) or np.dot(at("left_foot") - at("left_ankle"), forward) <= 0:
        raise InputError(where, "toes do not point forward (left x up): mirrored or inconsistent axes")
    m = np.stack([forward, left, up])  # rows: internal X, Y, Z in file coordinates; det = +1

    geoms: list[Geom] = []
    for b, (_, pos, elements) in bodies.items():
        owner = MUJOCO_FOLDED.get(b, b)
        joint = SMPL22_NAMES.index(MUJOCO_TO_SMPL[owner])
        shift = pos if b in MUJOCO_FOLDED else np.zeros(3)  # folded body's geoms into the wrist frame
        for g in elements:
            kind = g.get("type", default_type)
            size = _vec(g.get("size"), 3)
            center = m @ (_vec(g.get("pos"), 3) + shift)
            if kind == "capsule" and g.get("fromto"):
                ft = _vec(g.get("fromto"), 6) + np.tile(shift, 2)
                geoms.append(Capsule(joint, _clean(m @ ft[:3]), _clean(m @ ft[3:]), float(size[0])))
            elif kind == "sphere":
                geoms.append(Sphere(joint, _clean(center), float(size[0])))
            elif kind == "box":
                # Box axes rotate with the frame: R' = M R M^T, half sizes permute with M.
                quat = _vec(g.get("quat"), 4) if g.get("quat") else np.array([1.0, 0, 0, 0])
                quat = matrix_to_quaternion(m @ quaternion_to_matrix(quat) @ m.T)
                geoms.append(Box(joint, _clean(center), _clean(np.abs(m) @ size), _clean(quat)))
            else:
                raise InputError(where, f"body {b!r}: unsupported geom {kind!r} (capsules need fromto)")

    offsets = np.array([_clean(m @ o) for o in offsets_file])
    dropped = tuple(b for b in bodies if b in MUJOCO_FOLDED)
    return ParsedSMPL(offsets, tuple(geoms), m, dropped)


def _format_constants(parsed: ParsedSMPL) -> str:
    """The OFFSETS / GEOMS literals of smpl_neutral.py, for regenerating it."""
    lines = ["OFFSETS = ("]
    lines += [f"    {tuple(o)},  # {n}" for o, n in zip(parsed.offsets.tolist(), SMPL22_NAMES)]
    lines += [")", "", "GEOMS = ("]
    lines += [f"    {g!r},  # {SMPL22_NAMES[g.joint]}" for g in parsed.geoms]
    lines += [")"]
    return "\n".join(lines)


if __name__ == "__main__":  # python -m scenic_usd.body.skeleton smpl_humanoid_neutral_yup.xml
    import sys

    print(_format_constants(parse_mujoco_smpl(sys.argv[1])))
