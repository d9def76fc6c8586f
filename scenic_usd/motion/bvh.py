"""BVH (Biovision hierarchy) reader for any skeleton.

Files may be gzip-compressed (``.bvh.gz``, detected from the magic bytes); line ends may be
LF or CRLF (LAFAN1). What is supported: one ``ROOT`` with nested ``JOINT`` / ``End Site`` blocks (a joint may hold
both), ``OFFSET``, ``CHANNELS n ...`` with any mix and order of ``X/Y/Z position`` and
``X/Y/Z rotation`` per joint (0 channels = a fixed joint), ``MOTION``, ``Frames:`` and
``Frame Time:``. Rotation channels are intrinsic Euler angles in degrees in the listed order,
so ``Zrotation Xrotation Yrotation`` is ``R = Rz @ Rx @ Ry`` (``euler_to_matrix(.., "ZXY")``).
A joint with position channels takes them as its translation (the root: its world position);
its ``OFFSET`` is then ignored, as most readers do (Holden's ``BVH.py``, Blender).

A *pass-through root* is folded into its child (``fold_pass_through_root``): when the ROOT
has a single child joint, no End Site, and that child has position channels of its own, the
child carries the trajectory (Bandai Namco's ``joint_Root`` above ``Hips``, 6 channels on
every joint). The child becomes the root with the composed transform
``R = R_root R_child``, ``t = t_root + R_root t_child``, so nothing moves, and a skeleton map
names the same joints as for a file without the extra root.

Every malformed file raises ``InputError(path, problem)``: unbalanced braces, unknown
keywords, wrong channel counts per frame, non-numeric values, fewer frames than declared.

Units and axes. BVH has no unit field. ``UNIT_SCALES`` records, per folder of
``/work/shared/data`` (see its README), the factor that turns file units into metres:

======================================================  ==========  =================================
files                                                   scale (m)   why
======================================================  ==========  =================================
``pfnn/bvh/*``                                          0.056444    CMU unit, 1/0.45 inch (PFNN's
                                                                    ``to_meters = 5.6444`` gives cm)
``cmu/yuki-koyama_bvh11/131_*``                         0.056444    CMU units
``cmu/yuki-koyama_bvh11/scaled_*``                      1.0         already metres (README)
``cmu/chrystianosaraujo_motion-viewer/*``               0.056444    CMU units
``cmu/Przestr_motion-capture/13_*``                     0.01        Daz/Poser export, cm (thigh 45)
``cmu/Przestr_motion-capture/16_*``                     0.056444    raw amc2bvh, CMU units
``cmu_more/01_*``                                       0.056444    cgspeed MotionBuilder, CMU units
``cmu_more/13_*``, ``cmu_more/14_*``                    0.01        Daz/Poser export, cm
``bandai/**/dataset-N_*``                               0.01        cm (hips 90.8 above the floor)
``lafan1/*``                                            0.01        cm (thigh 43.5, hips 87-93)
``terrainrlsim/mocap_raw/run1/Male1_*``                 0.01        cm (thigh 44.7, root 72-100)
``terrainrlsim/mocap_raw/{walk,run0,run_circle}/*``     0.0254      inches: offsets 3.937 = 10 cm,
                                                                    2.95275 = 7.5 cm; thigh 15.7 in
======================================================  ==========  =================================

Any other file with ``scale="auto"`` gets the candidate unit (m, cm, inch, CMU unit, mm) that
makes the longest root-to-leaf rest chain closest to 0.9 m (a human's pelvis-to-toe or
pelvis-to-fingertip reach). The result records the choice in ``meta["scale_reason"]``.

Every BVH here is Y up. ``up="y"`` maps file axes to internal ones by the proper rotation
(x, y, z) -> (z, x, y): file +Y becomes up (+Z), and a CMU-style actor facing file +Z with
its left along file +X ends up facing +X with its left along +Y, the internal rest facing.
(Other facings stay rotated about the vertical; retargeting does not care.) ``up="z"`` keeps
the file axes.

Frame rate: ``fps = 1 / Frame Time`` unless given. The raw ``amc2bvh`` exports (CMU ASF joint
names such as ``lhipjoint``/``lfemur``, e.g. Przestr ``16_*``) write ``Frame Time .033333``
although CMU captured at 120 fps (cgspeed READMEFIRST.txt); those files are read at 120 fps
(``meta["fps_reason"]`` says so). Pass ``fps=`` to override either way.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numpy as np

from scenic_usd.body.rotations import euler_to_matrix
from scenic_usd.errors import InputError
from scenic_usd.io.compressed import read_text, strip_gz
from scenic_usd.motion.source import SourceMotion

__all__ = ["BVHFile", "parse_bvh", "load_bvh", "bvh_to_source", "write_bvh", "UNIT_SCALES", "CMU_UNIT",
           "Y_UP_TO_Z_UP", "unit_scale_for"]

CMU_UNIT = 0.056444  # metres per CMU length unit: (1 / 0.45) inch = 2.54 / 0.45 cm

# (path regex matched against the posix path, metres per unit); first match wins.
UNIT_SCALES: tuple[tuple[str, float], ...] = (
    (r"pfnn/bvh/[^/]*\.bvh$", CMU_UNIT),
    (r"cmu/yuki-koyama_bvh11/scaled_[^/]*\.bvh$", 1.0),
    (r"cmu/yuki-koyama_bvh11/[^/]*\.bvh$", CMU_UNIT),
    (r"cmu/chrystianosaraujo_motion-viewer/[^/]*\.bvh$", CMU_UNIT),
    (r"cmu/Przestr_motion-capture/13_[^/]*\.bvh$", 0.01),
    (r"cmu/Przestr_motion-capture/16_[^/]*\.bvh$", CMU_UNIT),
    (r"cmu_more/01_[^/]*\.bvh$", CMU_UNIT),
    (r"cmu_more/1[34]_[^/]*\.bvh$", 0.01),
    (r"terrainrlsim/mocap_raw/run1/Male1_[^/]*\.bvh$", 0.01),
    (r"terrainrlsim/mocap_raw/(walk|run0|run_circle)/[^/]*\.bvh$", 0.0254),
    (r"bandai/.*/dataset-\d_[^/]*\.bvh$", 0.01),
    (r"lafan1/[^/]*\.bvh$", 0.01),
)
_CANDIDATE_UNITS = {"m": 1.0, "cm": 0.01, "inch": 0.0254, "CMU unit": CMU_UNIT, "mm": 0.001}

# v_internal = Y_UP_TO_Z_UP @ v_file: (x, y, z) -> (z, x, y), a proper rotation.
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_ASF_NAMES = {"lhipjoint", "lfemur", "ltibia", "lhumerus", "lradius", "lowerback", "upperback", "thorax"}
_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass(eq=False)
class BVHFile:
    """A parsed BVH in file units and axes.

    names/parents: joints (ROOT + JOINT), parents-first. offsets: (J, 3). channels[j]: that
    joint's channel names. end_sites: (parent joint, (3,) offset) per End Site, file order.
    frame_time: seconds. motion: (T, C) raw values in channel order.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: list[tuple[int, np.ndarray]]
    frame_time: float
    motion: np.ndarray
    path: str = "<string>"
    warnings: list[str] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    def channel_slices(self) -> list[slice]:
        out, k = [], 0
        for ch in self.channels:
            out.append(slice(k, k + len(ch)))
            k += len(ch)
        return out

    def local_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame local rotations (T, J, 3, 3) and translations (T, J, 3), file axes and units.

        Vectorised over frames per joint: each joint's rotation channels go through one
        ``euler_to_matrix`` call with that joint's own order.
        """
        t, j = self.num_frames, len(self.names)
        rot = np.broadcast_to(np.eye(3), (t, j, 3, 3)).copy()
        trans = np.broadcast_to(self.offsets, (t, j, 3)).copy()
        for ji, (ch, sl) in enumerate(zip(self.channels, self.channel_slices())):
            vals = self.motion[:, sl]
            rot_idx = [k for k, c in enumerate(ch) if c.endswith("rotation")]
            pos_idx = [k for k, c in enumerate(ch) if c.endswith("position")]
            if rot_idx:
                order = "".join(ch[k][0] for k in rot_idx)
                angles = np.deg2rad(vals[:, rot_idx])
                if len(order) == 3:
                    rot[:, ji] = euler_to_matrix(np.ascontiguousarray(angles), order)
                else:  # 1 or 2 rotation channels: compose the elementary rotations
                    m = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
                    for a, axis in enumerate(order):
                        m = m @ _elementary(axis, angles[:, a])
                    rot[:, ji] = m
            if pos_idx:
                for k in pos_idx:
                    trans[:, ji, _AXES[ch[k][0]]] = vals[:, k]
        return rot, trans


def _elementary(axis: str, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    rows = {"X": (o, z, z, z, c, -s, z, s, c), "Y": (c, z, s, z, o, z, -s, z, c), "Z": (c, -s, z, s, c, z, z, z, o)}
    return np.stack(rows[axis], axis=-1).reshape(angle.shape + (3, 3))


_CHANNEL_RE = re.compile(r"^[XYZ](position|rotation)$")


def parse_bvh(path: str | os.PathLike | None = None, text: str | None = None) -> BVHFile:
    """Parse a BVH file (or ``text``, named ``path`` in errors) without converting anything."""
    where = os.fspath(path) if path is not None else "<string>"
    if text is None:
        text = read_text(where, "BVH")  # plain or gzip-compressed (.bvh.gz)
    lines = _Lines(where, text.splitlines())
    skel = _read_hierarchy(lines)
    frames, frame_time = _read_motion_header(lines)
    data_lines, warnings = _frame_lines(lines, frames)
    motion = _frame_values(where, data_lines, frames, sum(len(c) for c in skel.channels))
    return BVHFile(tuple(skel.names), tuple(skel.parents), np.stack(skel.offsets), tuple(skel.channels),
                   skel.end_sites, frame_time, motion, where, warnings)


class _Lines:
    """A cursor over a BVH file's lines; every error names the file (and the 1-based line)."""

    def __init__(self, where: str, lines: list[str]):
        self.where, self.lines, self.i = where, lines, 0

    def err(self, line_no: int, problem: str) -> NoReturn:
        raise InputError(self.where, f"line {line_no + 1}: {problem}")

    def next_tokens(self) -> tuple[int, list[str]]:
        """(line index, tokens) of the next non-blank line; only the hierarchy reads this way."""
        while self.i < len(self.lines):
            toks = self.lines[self.i].split()
            self.i += 1
            if toks:
                return self.i - 1, toks
        raise InputError(self.where, "unexpected end of file inside HIERARCHY (truncated?)")

    def floats(self, line_no: int, vals: list[str], k: int, what: str) -> np.ndarray:
        """Exactly ``k`` numbers from one line's tokens (``what`` names them in errors)."""
        if len(vals) != k:
            self.err(line_no, f"{what} needs {k} numbers, got {len(vals)}")
        try:
            return np.array([float(v) for v in vals])
        except ValueError:
            self.err(line_no, f"{what} has a non-numeric value in {' '.join(vals)!r}")


@dataclass
class _Skeleton:
    """The hierarchy as read so far. ``stack``: the open blocks, innermost last; a joint's
    index, or ``-2 - parent`` for an End Site (so a negative entry means "not a joint")."""

    names: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    offsets: list[np.ndarray] = field(default_factory=list)
    channels: list[tuple[str, ...]] = field(default_factory=list)
    end_sites: list[tuple[int, np.ndarray]] = field(default_factory=list)
    stack: list[int] = field(default_factory=list)

    def in_joint(self) -> bool:
        return bool(self.stack) and self.stack[-1] >= 0


def _read_hierarchy(lines: _Lines) -> _Skeleton:
    """``HIERARCHY`` up to the ``}`` that closes the ROOT, one keyword per line."""
    ln, toks = lines.next_tokens()
    if toks[0].upper() != "HIERARCHY":
        lines.err(ln, f"expected HIERARCHY, found {toks[0]!r}: not a BVH file")
    skel = _Skeleton()
    while True:
        ln, toks = lines.next_tokens()
        key = toks[0].upper()
        step = _HIERARCHY_KEYWORDS.get(key)
        if step is not None:
            step(lines, skel, ln, toks)
            if key == "}" and not skel.stack:
                break
        elif key == "MOTION":
            lines.err(ln, "MOTION before the hierarchy was closed (missing '}')")
        else:
            lines.err(ln, f"unknown keyword {toks[0]!r} in HIERARCHY")
    if not skel.names:
        raise InputError(lines.where, "no ROOT joint")
    return skel


def _open_joint(lines: _Lines, skel: _Skeleton, ln: int, toks: list[str]) -> None:
    """``ROOT name`` / ``JOINT name`` and its ``{``: a new joint under the innermost open one."""
    key = toks[0].upper()
    if key == "ROOT" and (skel.names or skel.stack):
        lines.err(ln, "a second ROOT: only one skeleton per file is supported")
    if key == "JOINT" and not skel.in_joint():
        lines.err(ln, "JOINT outside a joint block")
    if len(toks) < 2:
        lines.err(ln, f"{toks[0]} without a name")
    jname = " ".join(toks[1:])
    if jname in skel.names:
        lines.err(ln, f"duplicate joint name {jname!r}")
    ln2, t2 = lines.next_tokens()
    if t2 != ["{"]:
        lines.err(ln2, f"expected '{{' after {toks[0]} {jname}")
    skel.parents.append(skel.stack[-1] if skel.stack else -1)
    skel.names.append(jname)
    skel.offsets.append(np.zeros(3))
    skel.channels.append(())
    skel.stack.append(len(skel.names) - 1)


def _open_end_site(lines: _Lines, skel: _Skeleton, ln: int, toks: list[str]) -> None:
    """``End Site`` and its ``{``: a leaf point of the innermost joint."""
    if len(toks) < 2 or toks[1].upper() != "SITE":
        lines.err(ln, f"expected 'End Site', found {' '.join(toks)!r}")
    if not skel.in_joint():
        lines.err(ln, "End Site outside a joint block")
    ln2, t2 = lines.next_tokens()
    if t2 != ["{"]:
        lines.err(ln2, "expected '{' after End Site")
    skel.end_sites.append((skel.stack[-1], np.zeros(3)))
    skel.stack.append(-2 - skel.stack[-1])


def _set_offset(lines: _Lines, skel: _Skeleton, ln: int, toks: list[str]) -> None:
    """``OFFSET x y z`` of the innermost joint or End Site."""
    if not skel.stack:
        lines.err(ln, "OFFSET outside a block")
    vec = lines.floats(ln, toks[1:], 3, "OFFSET")
    if skel.stack[-1] >= 0:
        skel.offsets[skel.stack[-1]] = vec
    else:
        skel.end_sites[-1] = (skel.end_sites[-1][0], vec)


def _set_channels(lines: _Lines, skel: _Skeleton, ln: int, toks: list[str]) -> None:
    """``CHANNELS n ...`` of the innermost joint: n known channel names, each rotation axis at
    most once (``local_transforms`` turns the listed order into the Euler order)."""
    if not skel.in_joint():
        lines.err(ln, "CHANNELS outside a joint block")
    try:
        k = int(toks[1])
    except (IndexError, ValueError):
        lines.err(ln, "CHANNELS needs a count")
    chans = tuple(toks[2:])
    if len(chans) != k:
        lines.err(ln, f"CHANNELS declares {k} channels but lists {len(chans)}")
    for c in chans:
        if not _CHANNEL_RE.match(c):
            lines.err(ln, f"unknown channel {c!r}")
    rot_axes = [c[0] for c in chans if c.endswith("rotation")]
    if len(set(rot_axes)) != len(rot_axes) or len(rot_axes) > 3:
        lines.err(ln, f"repeated rotation axis in {' '.join(chans)}")
    skel.channels[skel.stack[-1]] = chans


def _close_block(lines: _Lines, skel: _Skeleton, ln: int, toks: list[str]) -> None:
    """``}``: closes the innermost block (the hierarchy ends when the ROOT's closes)."""
    if not skel.stack:
        lines.err(ln, "unbalanced '}'")
    skel.stack.pop()


_HIERARCHY_KEYWORDS = {"ROOT": _open_joint, "JOINT": _open_joint, "END": _open_end_site, "OFFSET": _set_offset,
                       "CHANNELS": _set_channels, "}": _close_block}


def _read_motion_header(lines: _Lines) -> tuple[int, float]:
    """``MOTION``, ``Frames: n`` and ``Frame Time: s`` -> (frame count, frame time), checked."""
    header = _motion_header_fields(lines)
    where = lines.where
    try:
        frames = int(header["FRAMES"])
        if frames < 0:
            raise ValueError
    except ValueError:
        raise InputError(where, f"bad frame count {header['FRAMES']!r}") from None
    try:
        frame_time = float(header["FRAME TIME"])
    except ValueError:
        raise InputError(where, f"bad frame time {header['FRAME TIME']!r}") from None
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise InputError(where, f"frame time must be positive, got {frame_time}")
    return frames, frame_time


def _motion_header_fields(lines: _Lines) -> dict[str, str]:
    """The raw ``Frames`` and ``Frame Time`` values after ``MOTION`` (blank lines between them
    allowed); leaves the cursor on the line after ``Frame Time``, where the frames start."""
    text, n = lines.lines, len(lines.lines)
    while lines.i < n and not text[lines.i].split():
        lines.i += 1
    if lines.i >= n:
        raise InputError(lines.where, "no MOTION section (truncated?)")
    if text[lines.i].split()[0].upper() != "MOTION":
        lines.err(lines.i, f"expected MOTION, found {text[lines.i].split()[0]!r}")
    lines.i += 1
    header: dict[str, str] = {}
    for want in ("FRAMES", "FRAME TIME"):
        while lines.i < n and not text[lines.i].strip():
            lines.i += 1
        if lines.i >= n:
            raise InputError(lines.where, f"missing '{want.title()}:' line (truncated?)")
        key, _, val = text[lines.i].partition(":")
        if " ".join(key.split()).upper() != want:
            lines.err(lines.i, f"expected '{want.title()}:', found {text[lines.i].strip()!r}")
        header[want] = val.strip()
        lines.i += 1
    return header


def _frame_lines(lines: _Lines, frames: int) -> tuple[list[tuple[int, str]], list[str]]:
    """The declared number of non-blank (line index, line) pairs after the header, and warnings;
    fewer is an error (a truncated file), more are dropped with a warning."""
    data_lines = [(k, ln_) for k, ln_ in enumerate(lines.lines[lines.i:], start=lines.i) if ln_.strip()]
    warnings: list[str] = []
    if len(data_lines) < frames:
        raise InputError(lines.where, f"declares {frames} frames but has only {len(data_lines)} (truncated?)")
    if len(data_lines) > frames:
        warnings.append(f"{len(data_lines) - frames} data lines after the {frames} declared frames ignored")
        data_lines = data_lines[:frames]
    return data_lines, warnings


def _frame_values(where: str, data_lines: list[tuple[int, str]], frames: int, n_ch: int) -> np.ndarray:
    """(frames, n_ch) channel values. Parsed in one pass for speed; only on a failure are the
    lines searched again, to name the first bad line in the message."""
    counts = np.fromiter((len(ln_.split()) for _, ln_ in data_lines), dtype=np.int64, count=len(data_lines))
    bad = np.nonzero(counts != n_ch)[0]
    if bad.size:
        k = int(bad[0])
        raise InputError(
            where,
            f"line {data_lines[k][0] + 1}: frame {k} has {counts[k]} values, the hierarchy declares {n_ch} channels",
        )
    motion = _parse_numbers(" ".join(ln_ for _, ln_ in data_lines), frames * n_ch)
    if motion is None:  # locate the culprit for the message
        for k, ln_ in data_lines:
            for v in ln_.split():
                try:
                    float(v)
                except ValueError:
                    raise InputError(where, f"line {k + 1}: non-numeric value {v!r}") from None
        raise InputError(where, "unreadable frame values")  # pragma: no cover
    motion = motion.reshape(frames, n_ch)
    if not np.all(np.isfinite(motion)):
        k = int(np.nonzero(~np.isfinite(motion).all(1))[0][0])
        raise InputError(where, f"line {data_lines[k][0] + 1}: non-finite value")
    return motion


def _parse_numbers(text: str, count: int) -> np.ndarray | None:
    """Whitespace-separated floats, exactly ``count`` of them, or None if any token is not a number."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fromstring warns (and stops) at a bad token
        try:
            vals = np.fromstring(text, dtype=np.float64, sep=" ")
        except ValueError:
            return None
    if vals.size != count:
        return None
    return vals


def unit_scale_for(path: str | os.PathLike) -> float | None:
    """The documented metres-per-unit of a file from ``UNIT_SCALES``, or None (``.gz`` ignored)."""
    p = strip_gz(Path(path).as_posix())
    for pattern, scale in UNIT_SCALES:
        if re.search(pattern, p):
            return scale
    return None


def _auto_scale(bvh: BVHFile) -> tuple[float, str]:
    rest = np.zeros((len(bvh.names), 3))
    for j in range(1, len(bvh.names)):
        rest[j] = rest[bvh.parents[j]] + bvh.offsets[j]
    # longest root-to-leaf path length along the bones
    length = np.zeros(len(bvh.names))
    for j in range(1, len(bvh.names)):
        length[j] = length[bvh.parents[j]] + np.linalg.norm(bvh.offsets[j])
    reach = max([length.max()] + [length[p] + np.linalg.norm(o) for p, o in bvh.end_sites])
    if reach <= 0:
        raise InputError(bvh.path, "all offsets are zero: cannot infer the unit (pass scale=)")
    name, scale = min(_CANDIDATE_UNITS.items(), key=lambda kv: abs(np.log(reach * kv[1] / 0.9)))
    return scale, f"auto: longest rest chain {reach:.4g} units -> {reach * scale:.3f} m with unit {name}"


def _pass_through_root(bvh: BVHFile, has_pos: list[bool]) -> bool:
    """True when the ROOT only carries its single child, which has position channels itself."""
    kids = [j for j, p in enumerate(bvh.parents) if p == 0]
    return len(kids) == 1 and has_pos[kids[0]] and not any(p == 0 for p, _ in bvh.end_sites)


def _fold_root(rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local transforms (T, J, ...) without joint 0, whose only child (joint 1) takes R0 R1 and t0 + R0 t1."""
    r0, t0 = rot[:, 0], trans[:, 0]
    rot, trans = rot[:, 1:].copy(), trans[:, 1:].copy()
    trans[:, 0] = t0 + np.einsum("tij,tj->ti", r0, trans[:, 0])
    rot[:, 0] = r0 @ rot[:, 0]
    return rot, trans


def bvh_to_source(
    bvh: BVHFile,
    scale: float | str = "auto",
    up: str = "y",
    fps: float | None = None,
    fix_amc2bvh_fps: bool = True,
) -> SourceMotion:
    """Convert a parsed BVH into a ``SourceMotion`` in metres, Z up."""
    where = bvh.path
    meta: dict = {"format": "bvh", "warnings": list(bvh.warnings), "frame_time": bvh.frame_time}
    if scale == "auto":
        s = unit_scale_for(where)
        if s is not None:
            meta["scale_reason"] = "documented per folder (bvh.UNIT_SCALES)"
        else:
            s, meta["scale_reason"] = _auto_scale(bvh)
    elif isinstance(scale, str):
        raise InputError(where, f"scale must be a number or 'auto', got {scale!r}")
    else:
        s = float(scale)
        meta["scale_reason"] = "given"
    meta["scale"] = s
    if up == "y":
        c = Y_UP_TO_Z_UP
    elif up == "z":
        c = np.eye(3)
    else:
        raise InputError(where, f"up must be 'y' or 'z', got {up!r}")
    if fps is None:
        fps_val = 1.0 / bvh.frame_time
        if abs(fps_val - round(fps_val)) < 1e-3 * fps_val:  # "0.008333" means 120, not 120.005
            fps_val = float(round(fps_val))
        lowered = {n.lower() for n in bvh.names}
        if fix_amc2bvh_fps and abs(bvh.frame_time - 1 / 30) < 1e-4 and len(lowered & _ASF_NAMES) >= 4:
            fps_val = 120.0
            meta["fps_reason"] = "amc2bvh export (CMU ASF joint names) with the default 30 fps header: read at 120 fps"
        else:
            meta["fps_reason"] = "1 / Frame Time"
    else:
        fps_val = float(fps)
        meta["fps_reason"] = "given"
    rot, trans = bvh.local_transforms()
    names, parents, file_offsets, end_sites = bvh.names, bvh.parents, bvh.offsets, bvh.end_sites
    has_pos = [any(ch.endswith("position") for ch in chans) for chans in bvh.channels]
    if _pass_through_root(bvh, has_pos):
        meta["folded_root"] = names[0]
        rot, trans = _fold_root(rot, trans)
        names, file_offsets = names[1:], file_offsets[1:]
        parents = (-1,) + tuple(p - 1 for p in parents[2:])
        end_sites = [(p - 1, off) for p, off in end_sites]
        has_pos = has_pos[1:]
    # v_int = C v_file; R_int = C R C^T; lengths times s.
    rot = c @ rot @ c.T
    trans = np.einsum("ij,tkj->tki", c, trans) * s
    offsets = (file_offsets @ c.T) * s
    moving = [j for j in range(1, len(names)) if has_pos[j]
              and np.abs(trans[:, j] - offsets[j]).max() > 1e-3 * max(np.linalg.norm(offsets[j]), 1e-3)]
    if moving:
        meta["warnings"].append(f"{len(moving)} non-root joints with position channels that differ from their "
                                "OFFSET: their per-frame translation is not kept")
    root_pos = trans[:, 0] if has_pos[0] else np.broadcast_to(offsets[0], (bvh.num_frames, 3)).copy()
    sites: dict[str, tuple[int, np.ndarray]] = {}
    for p, off in end_sites:
        base = f"{names[p]}_end"
        key, k = base, 1
        while key in sites or key in names:
            k += 1
            key = f"{base}{k}"
        sites[key] = (p, c @ off * s)
    return SourceMotion(
        names=names,
        parents=parents,
        offsets=offsets,
        root_pos=root_pos,
        local_rot=rot,
        fps=fps_val,
        sites=sites,
        name=Path(strip_gz(where)).stem,
        source=where,
        meta=meta,
    )


def load_bvh(path: str | os.PathLike, scale: float | str = "auto", up: str = "y", fps: float | None = None,
             fix_amc2bvh_fps: bool = True) -> SourceMotion:
    """Read a BVH file into a ``SourceMotion`` (metres, Z up). See the module doc for units and fps."""
    return bvh_to_source(parse_bvh(path), scale=scale, up=up, fps=fps, fix_amc2bvh_fps=fix_amc2bvh_fps)


def write_bvh(
    names, parents, offsets, rotations_deg, root_pos, frame_time: float, order: str = "ZYX",
    end_sites: dict[int, tuple[float, float, float]] | None = None,
) -> str:
    """BVH text for a skeleton (file axes and units). rotations_deg: (T, J, 3) Euler angles in ``order``.

    Used by tests and examples to write fixtures; every joint gets 3 rotation channels, the
    root also 3 position channels.
    """
    end_sites = end_sites or {}
    children: dict[int, list[int]] = {j: [] for j in range(len(names))}
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    out: list[str] = ["HIERARCHY"]
    emitted: list[int] = []

    def emit(j: int, depth: int) -> None:
        emitted.append(j)
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(f'{v:.6f}' for v in offsets[j])}")
        rot_ch = " ".join(f"{a}rotation" for a in order)
        if parents[j] < 0:
            out.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}")
        else:
            out.append(f"{pad}\tCHANNELS 3 {rot_ch}")
        for c in children[j]:
            emit(c, depth + 1)
        if j in end_sites:
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET {' '.join(f'{v:.6f}' for v in end_sites[j])}")
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    emit(0, 0)
    rotations_deg = np.asarray(rotations_deg, dtype=float)
    root_pos = np.asarray(root_pos, dtype=float)
    out += ["MOTION", f"Frames: {rotations_deg.shape[0]}", f"Frame Time: {frame_time:.6f}"]
    for t in range(rotations_deg.shape[0]):
        vals = list(root_pos[t]) + list(rotations_deg[t][emitted].reshape(-1))
        out.append(" ".join(f"{v:.6f}" for v in vals))
    return "\n".join(out) + "\n"
