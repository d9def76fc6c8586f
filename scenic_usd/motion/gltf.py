"""glTF 2.0 skeletal-animation reader (``.glb``, ``.gltf``, gzip of either), retargeted to SMPL22.

What is read: one skin (``skin=0``) and every animation. The skeleton is the skin's joints in
parents-first order; nodes between two joints that the skin does not list, and, when the skin
has several top joints, the nodes up to their nearest common ancestor, are added so that the
tree stays one tree. The world transform of everything above the skeleton's root (for a
Blender export the scene root and the armature: Rigify's ``root`` joint carries the armature's
-90 deg about X) is applied, animated or not. Channels: ``translation``, ``rotation``,
``scale`` (and ``weights``, ignored), interpolation ``LINEAR`` (slerp for rotations),
``STEP`` and ``CUBICSPLINE`` (the key values; the tangents are ignored, which is exact at the
keys and linear between them). A channel an animation lacks keeps the node's rest TRS. Scales
enter the world matrices (an armature scaled 0.01 gives metres), but a joint's own scale is
not part of ``SourceMotion``: a non-unit or animated joint scale is noted in
``meta["warnings"]``.

Accessors are decoded with numpy: any component type (float32, normalized or plain
(u)int8/16, uint32), ``byteStride``, sparse accessors, buffers in the GLB ``BIN`` chunk,
``data:`` URIs or files next to a ``.gltf``. Every malformed file raises
``InputError(path, problem)``: not a glTF, truncated gzip or GLB, no skin, no animations, an
accessor or buffer view out of range, a channel on a missing node.

Parsing. ``pygltflib`` (``GLTF2.load_from_bytes`` for the GLB container) reads the file, but
its JSON-to-dataclass step (``dataclasses_json``) takes ~25 s on the 16,000 accessors of a 50-clip
library, so ``_FastGLTF2`` overrides only ``from_json``: ``json.loads`` and then the same
pygltflib dataclasses built straight from the dicts (type hints read once per class).

Rest-pose convention. ``SourceMotion`` wants zero local rotations to be the rest pose with
offsets in world axes, while glTF joints carry non-identity rest rotations. With ``G_j`` the
world rotation of joint j (scale removed) and ``P_j`` its world position, at rest and per
frame, the reader stores ``offsets_j = P_j,rest - P_parent,rest`` (world axes) and global
rotations ``G_j(t) G_j,rest^T``, i.e. local rotations ``G_p,rest L_j(t) G_j,rest^T``. Zero
rotations then give the glTF rest pose (a T-pose for Quaternius/Rigify) and forward
kinematics reproduces every joint position, as long as non-root joints keep their rest
translation. They do not in Rigify rigs: the ground-level ``root`` joint stays put and
``DEF-hips`` carries the body's translation. When exactly one joint has an animated
translation (away from its rest value) and it hangs on a single-child chain below the root,
``root_pos`` is chosen so that this joint is exact (``meta["root_pos_from"]``): every joint at
or below it is then exact and only the joints above it (``root``, unmapped by retargeting)
follow the body. Other animated translations are dropped with a warning.

Units and axes. glTF is metres, Y up. A Quaternius/Rigify character faces +Z with its left
along +X; the proper rotation ``bvh.Y_UP_TO_Z_UP``, (x, y, z) -> (z, x, y), turns that into
the internal facing +X, left +Y, up +Z.

Frame rate: the most common key step over all samplers with three or more keys (24 fps for
Blender exports), rounded to an integer rate when within 0.1 %; animations are sampled on
that grid from their first to their last key time. ``meta``: ``fps``, ``time_range``,
``loop`` (name ends with ``_Loop`` or the first and last poses agree within 1 cm), ``static``
(every frame the same pose: a single held pose), ``rest_pose_only`` (static and equal to the
rest pose, a placeholder), ``warnings``, ``rest_root_pos`` (the root joint's world rest
position; ``rest_positions()`` puts the root at the origin), ``max_fk_error_m`` (forward
kinematics of the result against the glTF node transforms, over the exact joints).

In-place loops and clips. Game libraries author locomotion "in place" (the supporting foot
slides back under a fixed pelvis); ``in_place_root_motion`` gives such a clip the root motion
its support foot implies (Quaternius walk 1.09 m/s, jog 5.9, sprint 7.2, crouch walk 0.69, push
0.37). ``source_to_clip`` retargets one animation (``JOINT_MAPS["rigify"]`` by default), tiling
a loop to ``min_seconds`` at the source rate before resampling; ``gltf_clips`` does every
non-static animation of a file; ``pick_animation`` serves ``io.load_motion``.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import math
import os
import typing
import warnings as _warnings
from pathlib import Path

import numpy as np
import pygltflib

from scenic_usd.body.rotations import nearest_rotation, quaternion_slerp
from scenic_usd.errors import InputError
from scenic_usd.io.compressed import read_bytes, strip_gz
from scenic_usd.motion.bvh import Y_UP_TO_Z_UP
from scenic_usd.motion.retarget import JOINT_MAPS
from scenic_usd.motion.source import SourceMotion

__all__ = ["GLTFFile", "read_gltf", "load_gltf_animations", "gltf_clips", "source_to_clip", "in_place_root_motion",
           "support_motion", "pick_animation", "RIGIFY_MAP", "GLTF_SUFFIXES", "is_gltf_path"]

GLTF_SUFFIXES = (".glb", ".gltf", ".glb.gz", ".gltf.gz")

# SMPL22 -> Rigify deform bones: the map retargeting owns (``retarget.JOINT_MAPS["rigify"]``).
RIGIFY_MAP = JOINT_MAPS["rigify"]

_COMPONENTS = {5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"), 5123: np.dtype("<u2"),
               5125: np.dtype("<u4"), 5126: np.dtype("<f4")}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_GLB_MAGIC = b"glTF"
LOOP_TOL_M = 0.01  # first/last pose: max joint distance (root-relative) for a loop guess
STATIC_TOL_M = 1e-4  # max joint movement over the clip for "static"
TRANSLATION_TOL_M = 5e-4  # animated translation this far from rest counts as moving
KEY_EPS_S = 1e-5  # a sample time this close to a (float32) key time is on it


def is_gltf_path(path: str | os.PathLike) -> bool:
    return os.fspath(path).lower().endswith(GLTF_SUFFIXES)


# --------------------------------------------------------------------------- fast JSON -> pygltflib

_PLANS: dict[type, dict[str, typing.Any]] = {}


def _decoder(tp):
    """A function turning the JSON value of a field typed ``tp`` into pygltflib objects (None: as is)."""
    origin = typing.get_origin(tp)
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        for a in args:
            if dataclasses.is_dataclass(a):
                return _decoder(a)
        for a in args:
            if typing.get_origin(a) is list:
                return _decoder(a)
        return None
    if origin is list:
        (arg,) = typing.get_args(tp) or (typing.Any,)
        if isinstance(arg, type) and dataclasses.is_dataclass(arg):
            return lambda v: [_build(arg, x) if isinstance(x, dict) else x for x in v] if isinstance(v, list) else v
        return None
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return lambda v: _build(tp, v) if isinstance(v, dict) else v
    return None


def _plan(cls: type) -> dict[str, typing.Any]:
    plan = _PLANS.get(cls)
    if plan is None:
        names = {f.name for f in dataclasses.fields(cls)}
        plan = {k: _decoder(v) for k, v in typing.get_type_hints(cls).items() if k in names}
        _PLANS[cls] = plan
    return plan


def _build(cls, d: dict):
    """``cls(**d)`` with nested dicts built into their field types; keys ``cls`` lacks are dropped."""
    plan = _plan(cls)
    kw = {}
    for k, v in d.items():
        if k in plan:
            dec = plan[k]
            kw[k] = v if dec is None or v is None else dec(v)
    return cls(**kw)


class _FastGLTF2(pygltflib.GLTF2):
    """pygltflib's GLTF2 with a direct dict -> dataclass ``from_json`` (same classes, same fields)."""

    @classmethod
    def from_json(cls, s, *, infer_missing=False, **kw):  # noqa: ARG003 (pygltflib's signature)
        data = json.loads(s)
        if not isinstance(data, dict):
            raise ValueError("the glTF JSON is not an object")
        obj = _build(cls, data)
        for mesh in obj.meshes:
            for prim in mesh.primitives:
                if isinstance(prim.attributes, dict):
                    prim.attributes = pygltflib.Attributes(**prim.attributes)
        return obj


# --------------------------------------------------------------------------- file


@dataclasses.dataclass(eq=False)
class GLTFFile:
    """A parsed glTF: the pygltflib document and its buffers as bytes, named ``path`` in errors."""

    gltf: pygltflib.GLTF2
    buffers: list[bytes]
    path: str
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    def err(self, problem: str) -> InputError:
        return InputError(self.path, problem)

    # ------------------------------------------------------------------ accessors
    def accessor(self, index: int) -> np.ndarray:
        """(count, components) float64 values of accessor ``index`` (normalized ints mapped to [-1, 1]/[0, 1]).

        Decoded once per file; do not modify the returned array.
        """
        hit = self._cache.get(index)
        if hit is not None:
            return hit
        out = self._decode_accessor(index)
        out.setflags(write=False)
        self._cache[index] = out
        return out

    def _decode_accessor(self, index: int) -> np.ndarray:
        g = self.gltf
        if index is None or not 0 <= int(index) < len(g.accessors):
            raise self.err(f"accessor {index} does not exist ({len(g.accessors)} accessors)")
        acc = g.accessors[int(index)]
        ct = acc.componentType
        if ct not in _COMPONENTS:
            raise self.err(f"accessor {index}: unknown componentType {ct}")
        if acc.type not in _NCOMP:
            raise self.err(f"accessor {index}: unknown type {acc.type!r}")
        ncomp, dt = _NCOMP[acc.type], _COMPONENTS[ct]
        count = int(acc.count or 0)
        if acc.bufferView is None:
            out = np.zeros((count, ncomp), dtype=np.float64)
        else:
            raw = self._view_array(f"accessor {index}", acc.bufferView, acc.byteOffset or 0, count, ncomp, dt,
                                   acc.type)
            out = self._to_float(raw, ct, bool(acc.normalized))
        sp = acc.sparse
        if sp is not None and sp.count:
            idx_ct = sp.indices.componentType
            if idx_ct not in (5121, 5123, 5125):
                raise self.err(f"accessor {index}: bad sparse index componentType {idx_ct}")
            idx = self._view_array(f"accessor {index} sparse indices", sp.indices.bufferView,
                                   sp.indices.byteOffset or 0, sp.count, 1, _COMPONENTS[idx_ct], "SCALAR",
                                   packed=True)[:, 0].astype(np.int64)
            vals = self._view_array(f"accessor {index} sparse values", sp.values.bufferView,
                                    sp.values.byteOffset or 0, sp.count, ncomp, dt, acc.type, packed=True)
            if idx.size and (idx.min() < 0 or idx.max() >= count):
                raise self.err(f"accessor {index}: sparse index out of range")
            out[idx] = self._to_float(vals, ct, bool(acc.normalized))
        if not np.all(np.isfinite(out)):
            raise self.err(f"accessor {index}: non-finite values")
        return out

    @staticmethod
    def _to_float(raw: np.ndarray, ct: int, normalized: bool) -> np.ndarray:
        out = raw.astype(np.float64)
        if normalized and ct in _NORM:
            out = out / _NORM[ct]
            if ct in (5120, 5122):
                out = np.maximum(out, -1.0)
        return out

    def _view_array(self, what: str, view: int, offset: int, count: int, ncomp: int, dt: np.dtype, kind: str,
                    packed: bool = False) -> np.ndarray:
        g = self.gltf
        if not 0 <= int(view) < len(g.bufferViews):
            raise self.err(f"{what}: bufferView {view} does not exist ({len(g.bufferViews)} views)")
        bv = g.bufferViews[int(view)]
        if bv.buffer is None or not 0 <= bv.buffer < len(self.buffers):
            raise self.err(f"{what}: bufferView {view} names buffer {bv.buffer}, which does not exist")
        buf = self.buffers[bv.buffer]
        start, length = int(bv.byteOffset or 0), int(bv.byteLength or 0)
        if start < 0 or length < 0 or start + length > len(buf):
            raise self.err(f"bufferView {view} (bytes {start}..{start + length}) is out of range of buffer "
                           f"{bv.buffer} ({len(buf)} bytes; truncated?)")
        # matrix columns start on 4-byte boundaries (MAT2/MAT3 of 1- and 2-byte components)
        cols, rows = {"MAT2": (2, 2), "MAT3": (3, 3)}.get(kind, (1, ncomp))
        col_bytes = rows * dt.itemsize
        col_stride = col_bytes if kind not in ("MAT2", "MAT3") else -(-col_bytes // 4) * 4
        elem = cols * col_stride
        stride = elem if packed or not bv.byteStride else int(bv.byteStride)
        if stride < elem:
            raise self.err(f"{what}: byteStride {stride} is smaller than the element ({elem} bytes)")
        if count == 0:
            return np.zeros((0, ncomp), dtype=dt)
        end = offset + stride * (count - 1) + elem
        if offset < 0 or end > length:
            raise self.err(f"{what} is out of range of bufferView {view} (needs {end} bytes, has {length})")
        base = np.frombuffer(buf, dtype=np.uint8, count=length, offset=start)
        arr = np.ndarray(shape=(count, cols, rows), dtype=dt, buffer=base, offset=offset,
                         strides=(stride, col_stride, dt.itemsize))
        return arr.reshape(count, ncomp).copy()

    # ------------------------------------------------------------------ nodes
    def node_parents(self) -> list[int]:
        g = self.gltf
        parents = [-1] * len(g.nodes)
        for i, n in enumerate(g.nodes):
            for c in n.children or []:
                if not 0 <= c < len(g.nodes):
                    raise self.err(f"node {i} ({n.name}) has child {c}, which does not exist")
                if parents[c] != -1:
                    raise self.err(f"node {c} has two parents ({parents[c]} and {i}): not a tree")
                parents[c] = i
        # cycles
        for i in range(len(g.nodes)):
            seen, p = 0, parents[i]
            while p >= 0:
                seen += 1
                if seen > len(g.nodes):
                    raise self.err(f"node {i} is in a cycle of the node hierarchy")
                p = parents[p]
        return parents

    def rest_trs(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node i's rest translation (3,), rotation quaternion (x, y, z, w) (4,) and scale (3,)."""
        n = self.gltf.nodes[i]
        if n.matrix is not None and len(n.matrix) == 16 and not np.allclose(n.matrix, np.eye(4).reshape(-1)):
            m = np.asarray(n.matrix, dtype=np.float64).reshape(4, 4).T  # column-major in the file
            t = m[:3, 3].copy()
            a = m[:3, :3]
            s = np.linalg.norm(a, axis=0)
            if np.linalg.det(a) < 0:
                s[0] = -s[0]
            r = a / np.where(np.abs(s) > 1e-12, s, 1.0)
            return t, _matrix_to_quat_xyzw(nearest_rotation(r)), s
        t = np.asarray(n.translation if n.translation is not None else (0, 0, 0), dtype=np.float64)
        q = np.asarray(n.rotation if n.rotation is not None else (0, 0, 0, 1), dtype=np.float64)
        s = np.asarray(n.scale if n.scale is not None else (1, 1, 1), dtype=np.float64)
        if t.shape != (3,) or q.shape != (4,) or s.shape != (3,):
            raise self.err(f"node {i} ({n.name}) has a malformed translation/rotation/scale")
        nq = np.linalg.norm(q)
        q = q / nq if nq > 1e-12 else np.array([0.0, 0, 0, 1])
        return t, q, s


def _quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) glTF quaternions (x, y, z, w), any norm -> (..., 3, 3)."""
    from scenic_usd.body.rotations import quaternion_to_matrix

    q = np.asarray(q, dtype=np.float64)
    wxyz = np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)
    bad = (wxyz * wxyz).sum(-1) < 1e-24
    if np.any(bad):
        wxyz = wxyz.copy()
        wxyz[bad] = (1.0, 0.0, 0.0, 0.0)
    return quaternion_to_matrix(np.ascontiguousarray(wxyz))


def _matrix_to_quat_xyzw(m: np.ndarray) -> np.ndarray:
    from scenic_usd.body.rotations import matrix_to_quaternion

    wxyz = matrix_to_quaternion(np.ascontiguousarray(m, dtype=np.float64))
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def read_gltf(path: str | os.PathLike) -> GLTFFile:
    """Parse a ``.glb`` / ``.gltf`` (gzip-compressed or not, detected by the magic bytes)."""
    where = os.fspath(path)
    data = read_bytes(where, "glTF file")
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")  # pygltflib warns on unknown chunks / versions: checked below
        if data[:4] == _GLB_MAGIC:
            if len(data) < 20:
                raise InputError(where, "truncated GLB (no chunk after the 12-byte header)")
            declared = int.from_bytes(data[8:12], "little")
            if declared > len(data):
                raise InputError(where, f"truncated GLB: header says {declared} bytes, file has {len(data)}")
            jlen = int.from_bytes(data[12:16], "little")
            if data[16:20] != b"JSON" or 20 + jlen > len(data):
                raise InputError(where, "malformed GLB: the first chunk is not a complete JSON chunk")
            try:
                g = _FastGLTF2.load_from_bytes(data)
            except (ValueError, TypeError, UnicodeDecodeError, KeyError, AttributeError) as e:
                raise InputError(where, f"unreadable GLB JSON chunk ({type(e).__name__}: {e})") from None
            if g is None:
                raise InputError(where, "GLB without a JSON chunk")
            blob = g.binary_blob()
        else:
            head = data.lstrip()[:1]
            if head != b"{":
                raise InputError(where, "not a glTF file (neither the GLB magic 'glTF' nor a JSON object)")
            try:
                g = _FastGLTF2.from_json(data.decode("utf-8"))
            except (ValueError, TypeError, UnicodeDecodeError, KeyError, AttributeError) as e:
                raise InputError(where, f"unreadable glTF JSON ({type(e).__name__}: {e})") from None
            blob = None
    ver = str(getattr(g.asset, "version", "") or "")
    if not ver.startswith("2."):
        raise InputError(where, f"glTF version {ver or '(missing)'} is not supported (2.x only)")
    buffers: list[bytes] = []
    base_dir = Path(where).parent
    for k, b in enumerate(g.buffers):
        uri = b.uri
        if uri is None:
            if blob is None:
                raise InputError(where, f"buffer {k} has no uri and there is no GLB BIN chunk")
            raw = bytes(blob)
        elif uri.startswith("data:"):
            head, _, payload = uri.partition(",")
            if not head.endswith(";base64"):
                raise InputError(where, f"buffer {k}: only base64 data URIs are supported ({head[:40]!r})")
            try:
                raw = base64.b64decode(payload, validate=False)
            except (ValueError, binascii.Error) as e:
                raise InputError(where, f"buffer {k}: bad base64 data URI ({e})") from None
        else:
            from urllib.parse import unquote

            f = base_dir / unquote(uri)
            try:
                raw = f.read_bytes()
            except OSError as e:
                raise InputError(where, f"buffer {k}: cannot read {uri!r} ({e.strerror or e})") from None
        if b.byteLength is not None and len(raw) < int(b.byteLength):
            raise InputError(where, f"buffer {k} has {len(raw)} bytes, byteLength says {b.byteLength} (truncated?)")
        buffers.append(raw)
    return GLTFFile(g, buffers, where)


# --------------------------------------------------------------------------- skeleton


def _skeleton_nodes(f: GLTFFile, skin: int, parents: list[int]) -> list[int]:
    """The skin's joints plus the nodes that keep them one tree, parents-first (depth first, file order)."""
    g = f.gltf
    if not g.skins:
        raise f.err("no skin: the file has no skeleton to animate")
    if not 0 <= skin < len(g.skins):
        raise f.err(f"skin {skin} does not exist ({len(g.skins)} skins)")
    joints = list(g.skins[skin].joints or [])
    if not joints:
        raise f.err(f"skin {skin} has no joints")
    for j in joints:
        if not 0 <= j < len(g.nodes):
            raise f.err(f"skin {skin} names joint node {j}, which does not exist")
    keep = set(joints)

    def chain(n: int) -> list[int]:
        out = [n]
        while parents[out[-1]] >= 0:
            out.append(parents[out[-1]])
        return out

    # nodes between a joint and its nearest joint ancestor
    for j in joints:
        c = chain(j)[1:]
        for k, a in enumerate(c):
            if a in keep:
                keep.update(c[:k])
                break
    tops = [n for n in keep if not any(a in keep for a in chain(n)[1:])]
    if len(tops) > 1:  # nearest common ancestor of the top joints, and the nodes down to them
        common = set(chain(tops[0]))
        for t in tops[1:]:
            common &= set(chain(t))
        if not common:
            raise f.err(f"skin {skin}'s joints are in {len(tops)} separate node trees")
        lca = min(common, key=lambda a: -len(chain(a)))
        for t in tops:
            for a in chain(t):
                keep.add(a)
                if a == lca:
                    break
    roots = [n for n in keep if parents[n] < 0 or parents[n] not in keep]
    order: list[int] = []
    stack = list(reversed(roots))
    while stack:
        n = stack.pop()
        order.append(n)
        kids = [c for c in (g.nodes[n].children or []) if c in keep]
        stack.extend(reversed(kids))
    return order


def _detect_fps(f: GLTFFile, default: float = 30.0) -> tuple[float, str]:
    steps: list[np.ndarray] = []
    for a in f.gltf.animations:
        for s in a.samplers:
            acc = f.gltf.accessors[s.input] if s.input is not None and 0 <= s.input < len(f.gltf.accessors) else None
            if acc is None or (acc.count or 0) < 3:
                continue
            t = f.accessor(s.input)[:, 0]
            d = np.diff(t)
            steps.append(d[d > 1e-6])
    if not steps:
        return default, f"no sampler with 3+ keys: default {default:g} fps"
    d = np.concatenate(steps)
    if d.size == 0:
        return default, f"no increasing key times: default {default:g} fps"
    vals, counts = np.unique(np.round(d, 5), return_counts=True)
    step = float(np.median(d[np.abs(d - vals[np.argmax(counts)]) < 1e-4]))
    fps = 1.0 / step
    if abs(fps - round(fps)) < 1e-3 * fps:
        fps = float(round(fps))
    return fps, f"most common key step {step:.6g} s"


def _sample(f: GLTFFile, sampler, path: str, times: np.ndarray, what: str) -> np.ndarray:
    """Values of one animation sampler at ``times``: (T, 3) or (T, 4) (x, y, z, w)."""
    tin = f.accessor(sampler.input)[:, 0]
    out = f.accessor(sampler.output)
    interp = (sampler.interpolation or "LINEAR").upper()
    k = tin.size
    if k == 0:
        raise f.err(f"{what}: sampler with no keys")
    if np.any(np.diff(tin) < 0):
        raise f.err(f"{what}: key times are not increasing")
    if interp == "CUBICSPLINE":
        if out.shape[0] != 3 * k:
            raise f.err(f"{what}: CUBICSPLINE needs 3 x {k} output values, has {out.shape[0]}")
        out = out[1::3]
    elif interp in ("LINEAR", "STEP"):
        if out.shape[0] != k:
            raise f.err(f"{what}: {k} key times but {out.shape[0]} output values")
    else:
        raise f.err(f"{what}: unknown interpolation {sampler.interpolation!r}")
    width = 4 if path == "rotation" else 3
    if out.shape[1] != width:
        raise f.err(f"{what}: {path} values have {out.shape[1]} components, need {width}")
    if k == 1 or not (out != out[0]).any():  # one key or a constant channel (Blender writes 2-key ones)
        return np.broadcast_to(out[0], (len(times), width))
    tc = np.minimum(np.maximum(times, tin[0]), tin[-1])
    # key times are float32: a grid time within KEY_EPS_S of a key is on that key (matters for STEP)
    i0 = np.clip(np.searchsorted(tin, tc + KEY_EPS_S, side="right") - 1, 0, k - 2)
    if interp == "STEP":
        i = np.where(tc >= tin[-1] - KEY_EPS_S, k - 1, i0)
        return out[i].copy()
    span = tin[i0 + 1] - tin[i0]
    w = np.where(span > 0, (tc - tin[i0]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.minimum(np.maximum(w, 0.0), 1.0)
    if path == "rotation":
        q = out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
        return quaternion_slerp(q[i0], q[i0 + 1], w)  # component order does not matter to slerp
    return out[i0] * (1 - w)[:, None] + out[i0 + 1] * w[:, None]


def _trs_matrices(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(..., 4, 4) = T @ R @ S."""
    m = np.zeros(t.shape[:-1] + (4, 4))
    r = _quat_xyzw_to_matrix(q)
    m[..., :3, :3] = r * s[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def load_gltf_animations(path: str | os.PathLike, skin: int = 0, fps: float | None = None,
                         file: GLTFFile | None = None) -> list[SourceMotion]:
    """One ``SourceMotion`` per animation of ``path`` on skin ``skin``'s joints (see the module doc).

    fps: the sampling rate (None: detected from the key times). file: an already parsed file.
    """
    f = file if file is not None else read_gltf(path)
    where = f.path
    g = f.gltf
    if not g.animations:
        raise f.err("no animations in the file")
    parents_all = f.node_parents()
    nodes = _skeleton_nodes(f, skin, parents_all)
    index = {n: k for k, n in enumerate(nodes)}
    names_raw = [g.nodes[n].name or f"node{n}" for n in nodes]
    names: list[str] = []
    for nm in names_raw:  # unique names
        base, k = nm, 1
        while nm in names:
            k += 1
            nm = f"{base}.{k}"
        names.append(nm)
    parents = tuple(index.get(parents_all[n], -1) for n in nodes)
    index_of = {nm: k for k, nm in enumerate(names)}
    root_node = nodes[0]
    above: list[int] = []  # ancestors of the skeleton root, nearest first
    p = parents_all[root_node]
    while p >= 0:
        above.append(p)
        p = parents_all[p]
    if fps is None:
        fps_val, fps_reason = _detect_fps(f)
    else:
        fps_val, fps_reason = float(fps), "given"
    rest = [f.rest_trs(n) for n in nodes]
    rest_above = [f.rest_trs(n) for n in above]
    c = Y_UP_TO_Z_UP
    c4 = np.eye(4)
    c4[:3, :3] = c
    eval_nodes = nodes + above
    eval_index = {n: k for k, n in enumerate(eval_nodes)}

    def world(tr: np.ndarray, qr: np.ndarray, sc: np.ndarray) -> np.ndarray:
        """(T, E, 4, 4) local TRS of eval_nodes -> (T, J, 4, 4) world matrices of the skeleton, internal axes."""
        loc = _trs_matrices(tr, qr, sc)
        t_ = loc.shape[0]
        base = np.broadcast_to(c4, (t_, 4, 4)).copy()
        for a in reversed(above):
            base = base @ loc[:, eval_index[a]]
        out = np.empty((t_, len(nodes), 4, 4))
        for k, n in enumerate(nodes):
            pk = parents[k]
            out[:, k] = (base if pk < 0 else out[:, pk]) @ loc[:, k]
        return out

    rest_t = np.array([r[0] for r in rest + rest_above])
    rest_q = np.array([r[1] for r in rest + rest_above])
    rest_s = np.array([r[2] for r in rest + rest_above])
    w_rest = world(rest_t[None], rest_q[None], rest_s[None])[0]
    p_rest = w_rest[:, :3, 3]
    g_rest = nearest_rotation(w_rest[:, :3, :3])
    offsets = np.zeros((len(nodes), 3))
    for k in range(1, len(nodes)):
        offsets[k] = p_rest[k] - p_rest[parents[k]]
    rest_rel = p_rest - p_rest[0]

    motions: list[SourceMotion] = []
    for ai, anim in enumerate(g.animations):
        aname = anim.name or f"animation{ai}"
        what = f"animation {ai} ({aname})"
        warn: list[str] = []
        chans: list[tuple[int, str, object]] = []
        t_lo, t_hi = math.inf, -math.inf
        for ci, ch in enumerate(anim.channels or []):
            tgt = ch.target
            if tgt is None or tgt.path not in ("translation", "rotation", "scale", "weights"):
                raise f.err(f"{what} channel {ci}: unknown target path {getattr(tgt, 'path', None)!r}")
            if tgt.node is None or not 0 <= tgt.node < len(g.nodes):
                raise f.err(f"{what} channel {ci}: target node {tgt.node} does not exist")
            if ch.sampler is None or not 0 <= ch.sampler < len(anim.samplers):
                raise f.err(f"{what} channel {ci}: sampler {ch.sampler} does not exist")
            if tgt.path == "weights" or tgt.node not in eval_index:
                continue
            s = anim.samplers[ch.sampler]
            tin = f.accessor(s.input)[:, 0]
            if tin.size:
                t_lo, t_hi = min(t_lo, float(tin[0])), max(t_hi, float(tin[-1]))
            chans.append((eval_index[tgt.node], tgt.path, s))
        if not math.isfinite(t_lo):
            t_lo = t_hi = 0.0
        n_frames = int(math.floor((t_hi - t_lo) * fps_val + 1e-6)) + 1
        times = t_lo + np.arange(n_frames) / fps_val
        tr = np.broadcast_to(rest_t, (n_frames,) + rest_t.shape).copy()
        qr = np.broadcast_to(rest_q, (n_frames,) + rest_q.shape).copy()
        sc = np.broadcast_to(rest_s, (n_frames,) + rest_s.shape).copy()
        translated: list[int] = []
        for k, pth, s in chans:
            vals = _sample(f, s, pth, times, f"{what} {pth} of {g.nodes[eval_nodes[k]].name}")
            if pth == "translation":
                tr[:, k] = vals
                if k < len(nodes) and k != 0 and np.abs(vals - rest_t[k]).max() > TRANSLATION_TOL_M:
                    translated.append(k)
            elif pth == "rotation":
                qr[:, k] = vals
            else:
                sc[:, k] = vals
        bad_scale = [eval_nodes[k] for k in range(len(nodes)) if np.abs(sc[:, k] - 1).max() > 1e-4]
        if bad_scale:
            warn.append(f"non-unit joint scale ignored on {len(bad_scale)} joints "
                        f"({', '.join(g.nodes[n].name or str(n) for n in bad_scale[:4])})")
        w = world(tr, qr, sc)
        pos = w[..., :3, 3]
        grot = nearest_rotation(w[..., :3, :3]) @ np.swapaxes(g_rest, -1, -2)  # G(t) G_rest^T
        local = grot.copy()
        for k in range(1, len(nodes)):
            local[:, k] = np.swapaxes(grot[:, parents[k]], -1, -2) @ grot[:, k]
        root_pos = pos[:, 0].copy()
        meta: dict = {"format": "gltf", "animation_index": ai, "fps": fps_val, "fps_reason": fps_reason,
                      "time_range": [float(t_lo), float(t_hi)], "skin": skin, "warnings": warn,
                      "rest_root_pos": [float(v) for v in p_rest[0]]}
        if translated:
            k = translated[0]
            on_chain = len(translated) == 1 and all(
                sum(1 for pp in parents if pp == a) == 1 for a in _ancestors(parents, k))
            if on_chain:
                # place the root so that joint k is exact (every joint at or below it is then exact)
                chain = [k] + _ancestors(parents, k)[:-1]  # k up to the root's child
                fk = np.zeros((n_frames, 3))
                for j in chain:
                    fk += grot[:, parents[j]] @ offsets[j]
                root_pos = pos[:, k] - fk
                meta["root_pos_from"] = names[k]
            else:
                warn.append(f"animated translation of non-root joints dropped: "
                            f"{', '.join(names[j] for j in translated[:6])}")
        src = SourceMotion(names=tuple(names), parents=parents, offsets=offsets, root_pos=root_pos,
                           local_rot=local, fps=fps_val, name=aname, source=f"{where}#{aname}", meta=meta)
        fk_pos = src.positions()
        move = fk_pos - fk_pos[:1]
        static = bool(np.abs(move).max() < STATIC_TOL_M)
        rel = fk_pos - fk_pos[:, :1]
        meta["static"] = static
        meta["rest_pose_only"] = bool(static and np.abs(rel[0] - rest_rel).max() < STATIC_TOL_M)
        end_gap = float(np.linalg.norm(rel[-1] - rel[0], axis=-1).max())
        meta["loop_gap_m"] = end_gap
        meta["loop"] = bool(not static and n_frames > 2 and (aname.lower().endswith("_loop") or end_gap < LOOP_TOL_M))
        exact = _at_or_below(parents, index_of.get(meta.get("root_pos_from"), 0))
        meta["max_fk_error_m"] = float(np.linalg.norm(fk_pos - pos, axis=-1)[:, exact].max())
        motions.append(src)
    return motions


def _ancestors(parents, k: int) -> list[int]:
    out, p = [], parents[k]
    while p >= 0:
        out.append(p)
        p = parents[p]
    return out


def _at_or_below(parents, k: int) -> list[int]:
    return [j for j in range(len(parents)) if j == k or k in _ancestors(parents, j)]


# --------------------------------------------------------------------------- in-place loops

RIGIFY_FEET = ("DEF-foot.L", "DEF-foot.R", "DEF-toe.L", "DEF-toe.R")
CONTACT_M = 0.03  # a foot point within this of its rest height above the floor supports the body


def support_motion(src: SourceMotion, feet: tuple[str, ...] = RIGIFY_FEET) -> dict | None:
    """How an in-place clip's supporting foot slides: per-interval body displacement and summary.

    A foot point (ankle or toe joint) supports the body while it is within ``CONTACT_M`` of
    its rest-pose height (the rest pose stands on the floor, z = 0 in world axes: ``meta
    ["rest_root_pos"]``); in an in-place clip the support slides backwards at the walking
    speed, so the body's displacement over an interval is minus the lowest supporting point's.
    Returns None when a foot joint is missing; else ``step`` (T-1, 2) displacements (NaN where
    no point supports the body for the whole interval), ``support`` (fraction of intervals
    with support), ``speed`` (mean |step| * fps over supported intervals, m/s) and
    ``consistency`` (|mean step| / mean |step|: 1 for a straight walk, ~0 for idling).
    """
    if any(n not in src.names for n in feet) or src.num_frames < 2:
        return None
    idx = [src.index(n) for n in feet]
    pos = src.positions()[:, idx]
    rest_world = src.rest_positions()[idx] + np.asarray(src.meta.get("rest_root_pos", (0.0, 0.0, 0.0)))
    rel = pos[:, :, 2] - rest_world[:, 2]
    con = rel < CONTACT_M
    both = con[1:] & con[:-1]
    score = np.where(both, rel[1:] + rel[:-1], np.inf)
    k = score.argmin(1)
    has = both.any(1)
    d = -(pos[1:] - pos[:-1])[np.arange(len(k)), k, :2]
    step = np.where(has[:, None], d, np.nan)
    if not has.any():
        return {"step": step, "support": 0.0, "speed": 0.0, "consistency": 0.0}
    dd = d[has]
    speed = float(np.linalg.norm(dd, axis=1).mean() * src.fps)
    mean = dd.mean(0) * src.fps
    return {"step": step, "support": float(has.mean()), "speed": speed,
            "consistency": float(np.linalg.norm(mean) / speed) if speed > 0 else 0.0}


def in_place_root_motion(src: SourceMotion, mode: str | bool = "auto", feet: tuple[str, ...] = RIGIFY_FEET,
                         min_speed: float = 0.2, min_consistency: float = 0.97, min_support: float = 0.2
                         ) -> SourceMotion:
    """Give an in-place locomotion clip the root motion its feet imply (stance feet then stay put).

    Game libraries author walk/run loops "in place": the pelvis stays over the origin and the
    supporting foot slides backwards. This adds, interval by interval, minus the supporting
    foot's horizontal displacement to ``root_pos`` (intervals without support, a run's flight
    phase, take the displacement interpolated from their neighbours, wrapping around for a
    loop). ``mode="auto"`` does it only for a clip whose root stays within 5 cm horizontally
    and whose support slides one way (``support_motion``: speed >= ``min_speed`` m/s,
    consistency >= ``min_consistency``, support on >= ``min_support`` of the intervals);
    ``True`` always (when feet are found), ``False`` never. The result's
    ``meta["root_motion"]`` says what was done.
    """
    if mode is False or mode == "off":
        return src
    info = support_motion(src, feet)
    if info is None:
        return src
    disp = float(np.linalg.norm(src.root_pos[-1, :2] - src.root_pos[0, :2]))
    summary = {k: round(v, 4) for k, v in info.items() if k != "step"}
    if mode == "auto":
        ok = (disp < 0.05 and info["speed"] >= min_speed and info["consistency"] >= min_consistency
              and info["support"] >= min_support)
        if not ok:
            return src
    step = info["step"]
    have = ~np.isnan(step[:, 0])
    if not have.any():
        return src
    t = np.arange(len(step), dtype=np.float64)
    period = float(len(step)) if src.meta.get("loop") else None
    filled = np.stack([np.interp(t, t[have], step[have, c], period=period) for c in range(2)], axis=1)
    out_root = src.root_pos.copy()
    out_root[1:, :2] += np.cumsum(filled, axis=0)
    meta = dict(src.meta, root_motion=dict(summary, added_m=float(np.linalg.norm(filled.sum(0)))))
    return dataclasses.replace(src, root_pos=out_root, meta=meta)


# --------------------------------------------------------------------------- clips


def source_to_clip(src: SourceMotion, fps: float = 30.0, min_seconds: float = 4.0, root_motion: str | bool = "auto",
                   joint_map: str | dict | None = None, compute_contacts: bool = True):
    """One glTF ``SourceMotion`` -> (SMPL22 ``MotionClip`` at ``fps``, ``RetargetReport``).

    ``in_place_root_motion`` first (``root_motion``); a looping clip is then retargeted at its
    own rate, tiled (``data.sources.tile_loop``, whole cycles at the source rate) to at least
    ``min_seconds`` and resampled; any other clip is retargeted straight to ``fps``. The report
    (as a dict) goes to ``clip.meta["report"]``.
    """
    from scenic_usd.data.sources import tile_loop
    from scenic_usd.motion.retarget import retarget

    src = in_place_root_motion(src, root_motion)
    loop = bool(src.meta.get("loop"))
    clip, report = retarget(src, joint_map=joint_map or "rigify", fps=None if loop else fps,
                            compute_contacts=compute_contacts)
    if loop:
        tiled = tile_loop(clip, int(math.ceil(min_seconds * src.fps - 1e-9)) + 1)
        clip = tiled if fps is None else tiled.resample(fps)
        if compute_contacts:  # on the tiled, resampled feet
            clip.compute_contacts()
    clip.name = src.name
    clip.meta["report"] = dataclasses.asdict(report)
    clip.meta["loop"] = loop
    return clip, report


def pick_animation(path: str | os.PathLike, animation: str | int | None = None, skin: int = 0) -> SourceMotion:
    """One animation of ``path``: by name, by index, or (None) the first non-static one in file order."""
    anims = load_gltf_animations(path, skin=skin)
    if animation is None:
        for a in anims:
            if not a.meta["static"]:
                return a
        raise InputError(path, f"all {len(anims)} animations hold a single pose (static); pass animation=")
    if isinstance(animation, (int, np.integer)) and not isinstance(animation, bool):
        if not -len(anims) <= int(animation) < len(anims):
            raise InputError(path, f"animation index {animation} out of range ({len(anims)} animations)")
        return anims[int(animation)]
    for a in anims:
        if a.name == animation:
            return a
    raise InputError(path, f"no animation named {animation!r} (have: {', '.join(a.name for a in anims[:12])}"
                           f"{', ...' if len(anims) > 12 else ''})")


def gltf_clips(path: str | os.PathLike, fps: float = 30.0, min_seconds: float = 4.0, skin: int = 0,
               root_motion: str | bool = "auto", with_reports: bool = False):
    """Every non-static animation of ``path`` retargeted to SMPL22 at ``fps`` (``source_to_clip``), sorted by name.

    ``clip.name`` is the animation's name, ``clip.source`` ``"<file name>#<animation>"``;
    ``with_reports`` also returns ``{name: RetargetReport}``.
    """
    where = os.fspath(path)
    stem = strip_gz(Path(where).name)
    clips, reports = [], {}
    for src in load_gltf_animations(where, skin=skin):
        if src.meta["static"]:
            continue
        clip, report = source_to_clip(src, fps=fps, min_seconds=min_seconds, root_motion=root_motion)
        clip.source = f"{stem}#{src.name}"
        clips.append(clip)
        reports[src.name] = report
    clips.sort(key=lambda c: c.name)
    return (clips, reports) if with_reports else clips
