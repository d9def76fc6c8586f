"""Which joint of a user's rig plays which SMPL22 joint.

Three sources, strongest first:

1. **A user map** (``--map FILE``): a JSON object from SMPL22 joint names to rig joint names
   (``{"left_knee": "Knee_L", ...}``), or the other way round (``{"Knee_L": "left_knee"}``); a
   ``null`` value unmaps a joint. Joints it does not name are still filled from 2 and 3.
2. **Names.** The families in ``motion.retarget.JOINT_MAPS`` (the tables the importers use to
   read BVH and glTF motion onto SMPL22, one owner for both directions): Mixamo
   (``mixamorig:Hips``), Unreal's UE4 mannequin and UE5 Manny (``pelvis``, ``spine_01``,
   ``thigh_l``), Blender Rigify deform bones (``DEF-hips``), Bandai Namco, the CMU BVH families
   (MotionBuilder, 3ds Max, ASF), LAFAN1, Daz, TerrainRLSim and DeepMimic. Names compare
   without case, without a namespace (``mixamorig:``, ``mixamorig1:``, a flattened
   ``mixamorig_``) and with every run of other characters read as ``_`` (USD prim names turn
   ``DEF-thigh.L`` into ``DEF_thigh_L``). The family matching the most SMPL22 joints wins, then
   the one using the most rig joints (a CMU skeleton's zero-length ``Neck`` and ``Neck1``), then
   ``FAMILY_ORDER``; entries whose rig joint is missing are left out.
3. **Structure**, for what names did not find: the pelvis is the joint where the two lowest
   leg chains meet; along each leg the hip is where the long drop starts, the ankle the first
   joint near the floor whose child runs forward (the toe), the knee the chain joint nearest
   half-way down; left is up x forward (the toes' direction). The spine runs from the pelvis to
   the highest joint, the chest is where the two arm chains (to the most lateral joints)
   branch off, then neck and head; along an arm the wrist is the first joint with several
   children (fingers), the collar and shoulder the first two joints, the elbow the one nearest
   half-way.

Required: the pelvis, a spine joint and both legs down to the ankles (``REQUIRED``); a rig
without them is refused with one line naming what is missing. Every other SMPL22 joint is
optional: unmapped rig joints keep their rest pose.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenic_usd.body.skeleton import SMPL22_NAMES
from scenic_usd.errors import InputError
from scenic_usd.motion.retarget import JOINT_MAPS

__all__ = ["RigJointMap", "FAMILY_ORDER", "REQUIRED", "normalize_name", "build_joint_map", "read_map_file",
           "structural_map"]

# Tie-break between families mapping as many joints (a UE5 rig also has every UE4 name).
FAMILY_ORDER = ("mixamo", "ue5_manny", "ue4_mannequin", "rigify", "bandai", "lafan1", "cmu_mb", "cmu_max",
                "cmu_asf", "daz", "terrainrlsim", "deepmimic20", "deepmimic")
LEGS = tuple(f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee", "ankle"))
REQUIRED = ("pelvis",) + LEGS  # plus one of SPINE
SPINE = ("spine1", "spine2", "spine3")
_IDX = {n: i for i, n in enumerate(SMPL22_NAMES)}


def normalize_name(name: str) -> str:
    """A joint name as the tables compare it: no namespace, lower case, ``_`` for other runs."""
    n = str(name).split("|")[-1].rsplit(":", 1)[-1]
    n = re.sub(r"^mixamorig\d*_", "", n, flags=re.IGNORECASE)
    return re.sub(r"[^0-9a-z]+", "_", n.lower()).strip("_")


@dataclass
class RigJointMap:
    """SMPL22 joint index -> rig joint index: ``pos`` gives the joint's position, ``rot`` the
    rig joint its rotation drives (they differ only for zero-length CMU joints); ``how`` says
    where each came from ("name", "structure" or "map file"); ``family`` the name table used."""

    family: str
    pos: dict[int, int] = field(default_factory=dict)
    rot: dict[int, int] = field(default_factory=dict)
    how: dict[int, str] = field(default_factory=dict)

    def names(self, rig_names: list[str]) -> dict[str, str]:
        """{SMPL22 name: rig joint name} of the rotated joints, in SMPL22 order."""
        return {SMPL22_NAMES[j]: rig_names[self.rot[j]] for j in sorted(self.rot)}

    def summary(self, rig_names: list[str]) -> str:
        by_structure = [SMPL22_NAMES[j] for j, h in sorted(self.how.items()) if h == "structure"]
        text = f"{self.family}: {len(self.rot)} of 22 SMPL joints mapped"
        if by_structure:
            text += f" ({', '.join(by_structure)} by structure)"
        return text


def _entries(table: dict) -> dict[str, tuple[str, str]]:
    return {k: (v, v) if isinstance(v, str) else (v[0], v[1]) for k, v in table.items()}


def _match_family(table: dict, lookup: dict[str, int]) -> dict[int, tuple[int, int]]:
    out = {}
    for smpl, (pos_name, rot_name) in _entries(table).items():
        p, r = lookup.get(normalize_name(pos_name)), lookup.get(normalize_name(rot_name))
        if p is not None and r is not None:
            out[_IDX[smpl]] = (p, r)
    return out


def _lookup(rig_names: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for i, n in enumerate(rig_names):
        out.setdefault(normalize_name(n), i)
    return out


def best_family(rig_names: list[str]) -> tuple[str, dict[int, tuple[int, int]]]:
    """The name table matching the most SMPL22 joints of the rig (module doc for ties)."""
    lookup = _lookup(rig_names)
    order = list(FAMILY_ORDER) + [k for k in JOINT_MAPS if k not in FAMILY_ORDER]
    best, best_hits, best_score = "", {}, (0, 0)
    for key in order:
        hits = _match_family(JOINT_MAPS[key], lookup)
        score = (len(hits), len({r for pr in hits.values() for r in pr}))  # then the most rig joints used
        if score > best_score:
            best, best_hits, best_score = key, hits, score
    return best, best_hits


# --------------------------------------------------------------------------- structure


def _children(parents) -> list[list[int]]:
    ch: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            ch[p].append(j)
    return ch


def _chain(parents, a: int, b: int) -> list[int]:
    """Joints from a (exclusive) down to its descendant b (inclusive)."""
    out = []
    while b != a and b >= 0:
        out.append(b)
        b = parents[b]
    return out[::-1] if b == a else []


def _ancestors(parents, j: int) -> list[int]:
    out = []
    while parents[j] >= 0:
        j = parents[j]
        out.append(j)
    return out


def _lca(parents, a: int, b: int) -> int:
    up = set([a] + _ancestors(parents, a))
    for x in [b] + _ancestors(parents, b):
        if x in up:
            return x
    return -1


def structural_map(parents, rest: np.ndarray, floor_z: float) -> dict[int, int]:
    """SMPL22 joint -> rig joint from the rest pose alone (module doc, step 3); rest: (K, 3)
    positions, metres, Z up. Joints it cannot place are left out."""
    parents = list(parents)
    k = len(parents)
    ch = _children(parents)
    z = rest[:, 2] - floor_z
    leaves = [j for j in range(k) if not ch[j]]
    out: dict[int, int] = {}
    if len(leaves) < 2:
        return out
    # the feet: the lowest leaf, then the lowest leaf on another branch beside it
    by_z = sorted(leaves, key=lambda j: z[j])
    f1 = by_z[0]
    f2 = next((j for j in by_z[1:] if np.linalg.norm(rest[j, :2] - rest[f1, :2]) > 0.05
               and _lca(parents, j, f1) not in (j, f1)), None)
    if f2 is None:
        return out
    pelvis = _lca(parents, f1, f2)
    if pelvis < 0:
        return out
    height = max(float(z.max()), 1e-6)
    legs = []
    for foot in (f1, f2):
        chain = _chain(parents, pelvis, foot)
        leg = _leg(chain, rest, z, height)
        if leg is None:
            return out
        legs.append(leg)
    fwd = np.zeros(2)
    for hip, knee, ankle, toe in legs:
        if toe is not None:
            fwd += rest[toe, :2] - rest[ankle, :2]
    if np.linalg.norm(fwd) < 1e-6:
        return out
    fwd /= np.linalg.norm(fwd)
    left_dir = np.array([-fwd[1], fwd[0]])  # up x forward
    side_of = lambda j: float((rest[j, :2] - rest[pelvis, :2]) @ left_dir)  # noqa: E731
    legs.sort(key=lambda leg: -side_of(leg[2]))  # left first
    if side_of(legs[0][2]) <= side_of(legs[1][2]):
        return out
    out[_IDX["pelvis"]] = pelvis
    for side, (hip, knee, ankle, toe) in zip(("left", "right"), legs):
        out[_IDX[f"{side}_hip"]] = hip
        out[_IDX[f"{side}_knee"]] = knee
        out[_IDX[f"{side}_ankle"]] = ankle
        if toe is not None:
            out[_IDX[f"{side}_foot"]] = toe
    _upper_body(out, parents, ch, rest, z, pelvis, left_dir, {j for leg in legs for j in leg if j is not None})
    return out


def _leg(chain: list[int], rest, z, height) -> tuple[int, int, int, int | None] | None:
    """(hip, knee, ankle, toe or None) along a pelvis -> foot chain."""
    if len(chain) < 3:
        return None
    hip = next((a for a, b in zip(chain, chain[1:]) if z[a] - z[b] > 0.15 * height), None)
    if hip is None:
        return None
    below = chain[chain.index(hip) + 1:]
    ankle = None
    for i, j in enumerate(below):
        if z[j] > 0.2 * (z[hip]):
            continue
        nxt = below[i + 1] if i + 1 < len(below) else None
        if nxt is None:
            ankle = j
            break
        d = rest[nxt] - rest[j]
        if np.linalg.norm(d[:2]) > abs(d[2]):
            ankle = j
            break
    if ankle is None:
        return None
    mid = below[:below.index(ankle)]
    if not mid:
        return None
    half = 0.5 * (z[hip] + z[ankle])
    knee = min(mid, key=lambda j: abs(z[j] - half))
    after = below[below.index(ankle) + 1:]
    toe = next((j for j in after if np.linalg.norm(rest[j] - rest[ankle]) > 0.03), None)
    return hip, knee, ankle, toe


def _upper_body(out, parents, ch, rest, z, pelvis, left_dir, used) -> None:
    def subtree(j):
        stack, seen = [j], []
        while stack:
            x = stack.pop()
            seen.append(x)
            stack.extend(ch[x])
        return seen

    up_kids = [c for c in ch[pelvis] if c not in used and not (set(subtree(c)) & used)]
    if not up_kids:
        return
    top = max((j for c in up_kids for j in subtree(c)), key=lambda j: z[j])
    spine = _chain(parents, pelvis, top)
    if not spine:
        return
    lateral = lambda j: float((rest[j, :2] - rest[pelvis, :2]) @ left_dir)  # noqa: E731
    body = [j for c in up_kids for j in subtree(c)]
    hand_l, hand_r = max(body, key=lateral), min(body, key=lateral)
    chest = _lca(parents, hand_l, hand_r)
    if chest in spine and lateral(hand_l) > 0.2 and lateral(hand_r) < -0.2:
        ci = spine.index(chest)
        below = spine[:ci]
        out[_IDX["spine3"]] = chest
        if below:
            out[_IDX["spine1"]] = below[0]
            if len(below) >= 2:
                out[_IDX["spine2"]] = below[len(below) // 2] if len(below) > 2 else below[1]
        head_chain = spine[ci + 1:]  # neck, head (and maybe an end joint above it)
        if len(head_chain) >= 2:
            out[_IDX["neck"]], out[_IDX["head"]] = head_chain[0], head_chain[1]
        elif head_chain:
            out[_IDX["head"]] = head_chain[0]
        for side, hand in (("left", hand_l), ("right", hand_r)):
            _arm(out, side, _chain(parents, chest, hand), ch, rest)
    else:  # no arms found: the spine joints only
        out[_IDX["spine1"]] = spine[0]


def _arm(out, side: str, chain: list[int], ch, rest) -> None:
    wrist = next((j for j in chain if len(ch[j]) >= 2), None)
    if wrist is None:
        wrist = chain[-2] if len(chain) >= 4 else chain[-1] if chain else None
    if wrist is None:
        return
    upto = chain[:chain.index(wrist)]
    if len(upto) < 2:
        return
    if len(upto) >= 3:
        out[_IDX[f"{side}_collar"]] = upto[0]
        upto = upto[1:]
    shoulder = upto[0]
    mid = upto[1:]
    if not mid:
        return
    half = 0.5 * (rest[shoulder] + rest[wrist])
    elbow = min(mid, key=lambda j: float(np.linalg.norm(rest[j] - half)))
    out[_IDX[f"{side}_shoulder"]] = shoulder
    out[_IDX[f"{side}_elbow"]] = elbow
    out[_IDX[f"{side}_wrist"]] = wrist


# --------------------------------------------------------------------------- user map


def read_map_file(path: str | os.PathLike, rig_names: list[str]) -> dict[int, int | None]:
    """A user joint map (module doc, source 1) -> {SMPL22 index: rig index or None}."""
    where = os.fspath(path)
    try:
        data = json.loads(Path(where).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(where, f"cannot read the joint map ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise InputError(where, f"not a JSON joint map ({exc})") from None
    if not isinstance(data, dict) or not data:
        raise InputError(where, "a joint map is a JSON object of SMPL joint names to rig joint names")
    smpl = set(SMPL22_NAMES)
    if all(k in smpl for k in data):
        pairs = list(data.items())
    elif all(v in smpl for v in data.values()):
        pairs = [(v, k) for k, v in data.items()]
    else:
        bad = next(k for k in data if k not in smpl)
        raise InputError(where, f"{bad!r} is not an SMPL22 joint name (known: {', '.join(SMPL22_NAMES)})")
    exact = {n: i for i, n in enumerate(rig_names)}
    lookup = _lookup(rig_names)
    out: dict[int, int | None] = {}
    for smpl_name, rig_name in pairs:
        if rig_name is None:
            out[_IDX[smpl_name]] = None
            continue
        if not isinstance(rig_name, str):
            raise InputError(where, f"{smpl_name}: expected a rig joint name, got {rig_name!r}")
        j = exact.get(rig_name, lookup.get(normalize_name(rig_name)))
        if j is None:
            raise InputError(where, f"names rig joint {rig_name!r} (for {smpl_name}), which the rig lacks")
        out[_IDX[smpl_name]] = j
    used = [j for j in out.values() if j is not None]
    if len(used) != len(set(used)):
        dup = next(rig_names[j] for j in used if used.count(j) > 1)
        raise InputError(where, f"rig joint {dup!r} is given to two SMPL joints")
    return out


# --------------------------------------------------------------------------- build


def build_joint_map(rig_names: list[str], parents, rest: np.ndarray, floor_z: float, where: str,
                    user: dict[int, int | None] | None = None) -> RigJointMap:
    """The rig's joint map (module doc), checked: InputError naming what is missing."""
    family, hits = best_family(rig_names)
    m = RigJointMap(family or "structure")
    if user:
        m.family = f"custom+{family}" if family else "custom"
    used: set[int] = set()
    for j, r in (user or {}).items():
        if r is not None:
            m.pos[j] = m.rot[j] = r
            m.how[j] = "map file"
            used.add(r)
    blocked = {j for j, r in (user or {}).items() if r is None}
    for j, (p, r) in sorted(hits.items()):
        if j in m.rot or j in blocked or p in used or r in used:
            continue
        m.pos[j], m.rot[j] = p, r
        m.how[j] = "name"
        used.update((p, r))
    if any(_IDX[n] not in m.rot for n in REQUIRED + ("spine3",)):
        for j, r in structural_map(parents, rest, floor_z).items():
            if j in m.rot or j in blocked or r in used:
                continue
            m.pos[j] = m.rot[j] = r
            m.how[j] = "structure"
            used.add(r)
        if not hits and not user:
            m.family = "structure"
    _check(m, rig_names, parents, where, family, len(hits))
    return m


def _check(m: RigJointMap, rig_names, parents, where: str, family: str, named: int) -> None:
    missing = [n for n in REQUIRED if _IDX[n] not in m.rot]
    if not any(_IDX[s] in m.rot for s in SPINE):
        missing.insert(1, "a spine joint (spine1/spine2/spine3)")
    if missing:
        near = f"closest name table {family!r} matched {named} of 22 joints" if family else "no joint name matched"
        raise InputError(where, f"no usable joint map: the rig has no {', '.join(missing)} ({near}; "
                                f"give the joints with --map FILE)")
    # the legs and the spine must hang below the pelvis, each chain in order
    pelvis = m.pos[0]
    for side in ("left", "right"):
        chain = [m.pos[_IDX[f"{side}_{n}"]] for n in ("hip", "knee", "ankle")]
        up = pelvis
        for name, j in zip(("hip", "knee", "ankle"), chain):
            if up not in _ancestors(parents, j):
                raise InputError(where, f"rig joint {rig_names[j]!r} ({side}_{name}) does not hang below "
                                        f"{rig_names[up]!r}")
            up = j
    for j in _ancestors(parents, pelvis):
        if j in m.rot.values():
            s = next(SMPL22_NAMES[k] for k, v in m.rot.items() if v == j)
            raise InputError(where, f"rig joint {rig_names[j]!r} ({s}) is above the pelvis "
                                    f"{rig_names[pelvis]!r} in the hierarchy")
