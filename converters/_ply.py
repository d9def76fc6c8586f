"""Validated, fast PLY reading shared by the Replica, Matterport3D, HPS, LaserHuman and mesh converters.

``read_ply_mesh(path)`` returns a :class:`PlyMesh` of numpy arrays (points, optional normals and
colours, faces as ``face_counts`` + flat ``face_indices``, other per-face and requested per-vertex
properties) and raises :class:`~scenic_usd.errors.InputError` naming the file for anything
unusable: not a PLY, a malformed header, a truncated body, coordinates that are not
``float``/``double`` scalars, a missing ``x``/``y``/``z`` or ``vertex_indices``, NaN or infinite
coordinates, an empty vertex set, faces with fewer than 3 corners or indices out of range.

How it reads (``binary_little_endian`` / ``binary_big_endian``):

* the header is parsed here (so errors name the exact line), then each element is read in
  chunks of a few MiB straight into numpy structured views (``readinto`` of a reusable buffer)
  and scattered into the preallocated output arrays, so peak memory is the output arrays plus
  one chunk, and a zip member stream works as well as a file;
* a face element whose lists all have the length of the first face (all triangles, all quads:
  the common case) is read with a fixed-size record dtype; the list lengths are still checked
  chunk by chunk;
* when the lengths vary (mixed polygons) the reader switches, at the first differing record, to
  a variable-length parser: the record offsets are found by a mostly vectorised scan
  (:func:`_record_offsets_blocked`; a plain Python scan for small elements or list lengths wider
  than a uchar) and numpy gathers counts, indices and the other properties at those offsets
  (~0.2 s per million mixed faces). Elements with several lists (faces with ``vertex_indices``
  and ``texcoord``) take the same two paths; the scan steps over each list in turn.

Measured on a 1M-triangle, 500k-vertex binary PLY (best of several runs, 2 shared, busy CPU
cores; absolute times swing 2x with the load): ~10-40 ms and ~25 MiB peak (tracemalloc; the
output arrays are 21 MiB) against ~15-65 ms / 58 MiB for ``trimesh.load(process=False)``,
~450-850 ms / 131 MiB for ``trimesh.load`` and 2.6-4.6 s for ``plyfile.PlyData.read``. A
million mixed triangles/quads take ~0.15-0.4 s and ~50 MiB; trimesh cannot read such files.

ASCII (``format ascii``): one record a line (blank lines skipped, CRLF accepted). The body's tokens
are parsed into one float64 array in C (``np.fromstring``; exact for every PLY integer type),
each record's first token is known from its line, and each property of an element is gathered
for all records at once, lists included; integer properties must hold integers in range, and
a line with too few or too many values is an error naming its record and line. ~4x faster than
``plyfile`` (56 MB, 200k mixed faces with texcoords: ~4 s against ~18 s on the busy 2 cores).

``plyfile`` (GPL-3.0) is not used: it is only the tests' oracle (the ``test`` extra).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
import zipfile
from array import array
from dataclasses import dataclass, field
from typing import IO, Callable

import numpy as np

from scenic_usd.errors import InputError


__all__ = [
    "PlyProperty",
    "PlyElementHeader",
    "PlyHeader",
    "PlyMesh",
    "read_ply_header",
    "read_ply_mesh",
    "COLOR_NAMES",
]

# PLY scalar type names (both the classic and the sized spellings) -> numpy type codes.
PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}
FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
COLOR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
NORMAL_NAMES = ("nx", "ny", "nz")
INDEX_NAMES = ("vertex_indices", "vertex_index")

_MAX_HEADER_BYTES = 1 << 20
_MAX_LINE = 1 << 16
_CHUNK_BYTES = 1 << 22  # bytes of raw records handled per step
_GATHER_RECORDS = 1 << 16  # records per step of the variable-length gather
_MAX_LIST = 1 << 20  # longest list accepted in the first record of an element


# ----------------------------------------------------------------------------- header


@dataclass(frozen=True)
class PlyProperty:
    name: str
    type_name: str  # as written in the header ("float", "uchar", ...)
    dtype: np.dtype  # the value type (the item type for a list), native byte order
    count_type_name: str | None = None  # list length type; None for a scalar property
    count_dtype: np.dtype | None = None

    @property
    def is_list(self) -> bool:
        return self.count_dtype is not None

    def describe(self) -> str:
        if self.is_list:
            return f"list {self.count_type_name} {self.type_name}"
        return self.type_name


@dataclass
class PlyElementHeader:
    name: str
    count: int
    properties: list[PlyProperty] = field(default_factory=list)

    def prop(self, name: str) -> PlyProperty | None:
        for p in self.properties:
            if p.name == name:
                return p
        return None

    @property
    def has_lists(self) -> bool:
        return any(p.is_list for p in self.properties)

    def min_record_bytes(self) -> int:
        return sum((p.count_dtype.itemsize if p.is_list else p.dtype.itemsize) for p in self.properties)


@dataclass
class PlyHeader:
    format: str
    version: str
    elements: list[PlyElementHeader]
    comments: list[str]
    obj_info: list[str]
    header_bytes: int  # length of the header, i.e. where the body starts

    def element(self, name: str) -> PlyElementHeader | None:
        for e in self.elements:
            if e.name == name:
                return e
        return None

    @property
    def byte_order(self) -> str:
        return ">" if self.format == "binary_big_endian" else "<"


def _parse_header(fh: IO[bytes], where: str) -> PlyHeader:
    def readline() -> bytes:
        line = fh.readline(_MAX_LINE)
        if line and not line.endswith(b"\n") and len(line) >= _MAX_LINE:
            raise InputError(where, "not a PLY file (header line too long)")
        return line

    first = readline()
    total = len(first)
    if first.rstrip(b"\r\n") != b"ply":
        raise InputError(where, "not a PLY file (it does not start with 'ply')")
    fmt = version = None
    elements: list[PlyElementHeader] = []
    comments: list[str] = []
    obj_info: list[str] = []
    lineno = 1
    while True:
        raw = readline()
        lineno += 1
        total += len(raw)
        if not raw:
            raise InputError(where, "truncated PLY header (no 'end_header' line)")
        if total > _MAX_HEADER_BYTES:
            raise InputError(where, "PLY header is larger than 1 MiB; not a PLY file?")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise InputError(where, f"PLY header line {lineno} is not ASCII text") from None
        if not line:
            continue
        words = line.split()
        key = words[0]
        if key == "end_header":
            break
        if key == "comment":
            comments.append(line[len("comment"):].strip())
        elif key == "obj_info":
            obj_info.append(line[len("obj_info"):].strip())
        elif key == "format":
            if len(words) != 3 or words[1] not in FORMATS:
                raise InputError(where, f"PLY header line {lineno}: unsupported format line {line!r}")
            fmt, version = words[1], words[2]
        elif key == "element":
            if len(words) != 3:
                raise InputError(where, f"PLY header line {lineno}: malformed element line {line!r}")
            try:
                count = int(words[2])
            except ValueError:
                count = -1
            if count < 0:
                raise InputError(where, f"PLY header line {lineno}: element count {words[2]!r} is not a non-negative integer")
            if any(e.name == words[1] for e in elements):
                raise InputError(where, f"PLY header line {lineno}: element '{words[1]}' is declared twice")
            elements.append(PlyElementHeader(words[1], count))
        elif key == "property":
            if not elements:
                raise InputError(where, f"PLY header line {lineno}: property before any element")
            el = elements[-1]
            if len(words) >= 2 and words[1] == "list":
                if len(words) != 5:
                    raise InputError(where, f"PLY header line {lineno}: malformed list property {line!r}")
                ctype, itype, name = words[2], words[3], words[4]
                if ctype not in PLY_TYPES or itype not in PLY_TYPES:
                    raise InputError(where, f"PLY header line {lineno}: unknown type in {line!r}")
                if PLY_TYPES[ctype][0] not in "iu":
                    raise InputError(where, f"PLY header line {lineno}: list length type {ctype} is not an integer type")
                prop = PlyProperty(name, itype, np.dtype(PLY_TYPES[itype]), ctype, np.dtype(PLY_TYPES[ctype]))
            else:
                if len(words) != 3:
                    raise InputError(where, f"PLY header line {lineno}: malformed property line {line!r}")
                ptype, name = words[1], words[2]
                if ptype not in PLY_TYPES:
                    raise InputError(where, f"PLY header line {lineno}: unknown property type {ptype!r}")
                prop = PlyProperty(name, ptype, np.dtype(PLY_TYPES[ptype]))
            if el.prop(prop.name) is not None:
                raise InputError(where, f"PLY header line {lineno}: property '{prop.name}' of element '{el.name}' is declared twice")
            el.properties.append(prop)
        else:
            raise InputError(where, f"PLY header line {lineno}: unknown keyword {key!r}")
    if fmt is None:
        raise InputError(where, "PLY header has no 'format' line")
    return PlyHeader(fmt, version or "", elements, comments, obj_info, total)


# ----------------------------------------------------------------------------- streams


class _Stream:
    """A binary stream with push-back."""

    def __init__(self, fh: IO[bytes]):
        self.fh = fh
        self.pending = memoryview(b"")

    def readinto_exact(self, mv: memoryview) -> int:
        n = 0
        total = len(mv)
        if len(self.pending):
            take = min(len(self.pending), total)
            mv[:take] = self.pending[:take]
            self.pending = self.pending[take:]
            n = take
        while n < total:
            got = self.fh.readinto(mv[n:])
            if not got:
                break
            n += got
        return n

    def read(self, size: int) -> bytes:
        buf = bytearray(size)
        got = self.readinto_exact(memoryview(buf))
        return bytes(buf[:got])

    def read_rest(self) -> bytes:
        head = bytes(self.pending)
        self.pending = memoryview(b"")
        return head + self.fh.read()

    def unread(self, data) -> None:
        data = memoryview(data)
        if len(self.pending):
            data = memoryview(bytes(data) + bytes(self.pending))
        self.pending = data

    def skip(self, n: int) -> int:
        done = min(n, len(self.pending))
        self.pending = self.pending[done:]
        while done < n:
            block = self.fh.read(min(n - done, 1 << 22))
            if not block:
                break
            done += len(block)
        return done


# ----------------------------------------------------------------------------- element reading


@dataclass
class _Group:
    """Stack of scalar properties read into one (N, k) array, optionally scaled."""

    key: str
    props: tuple[str, ...]
    dtype: np.dtype
    scales: tuple[float | None, ...]


@dataclass
class _Request:
    groups: list[_Group] = field(default_factory=list)
    columns: tuple[str, ...] = ()  # scalar properties kept as 1-D arrays
    lists: dict[str, np.dtype] = field(default_factory=dict)  # list props kept -> output dtype


@dataclass
class _ElementData:
    count: int
    groups: dict[str, np.ndarray] = field(default_factory=dict)
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    lists: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def _truncated(where: str, el: PlyElementHeader, done: int) -> InputError:
    return InputError(where, f"truncated: element '{el.name}' declares {el.count} records but the file ends after {done}")


class _Outputs:
    """Preallocated outputs of one element and how to fill them from structured records."""

    def __init__(self, el: PlyElementHeader, req: _Request):
        self.el = el
        self.req = req
        n = el.count
        self.groups = {g.key: np.empty((n, len(g.props)), g.dtype) for g in req.groups}
        self.columns = {c: np.empty(n, el.prop(c).dtype) for c in req.columns}
        self._plans: dict[np.dtype, dict[str, tuple[np.dtype, np.ndarray]]] = {}

    def _block_copies(self, rec_dtype: np.dtype) -> dict[str, tuple[np.dtype, np.ndarray]]:
        """Groups stored as adjacent same-typed native fields (x y z floats): copy as one block."""
        plan = self._plans.get(rec_dtype)
        if plan is None:
            plan = {}
            for g in self.req.groups:
                fields = [rec_dtype.fields.get(name) if rec_dtype.fields else None for name in g.props]
                if any(sc is not None for sc in g.scales) or any(f is None for f in fields):
                    continue
                offs = [f[1] for f in fields]
                same = all(f[0] == g.dtype and f[0].isnative for f in fields)
                adjacent = all(b - a == g.dtype.itemsize for a, b in zip(offs, offs[1:]))
                if same and adjacent:
                    width = len(g.props) * g.dtype.itemsize
                    vdt = np.dtype({"names": ["v"], "formats": [f"V{width}"], "offsets": [offs[0]],
                                    "itemsize": rec_dtype.itemsize})
                    plan[g.key] = (vdt, self.groups[g.key].reshape(-1).view(f"V{width}"))
            self._plans[rec_dtype] = plan
        return plan

    def fill_scalars(self, rec: np.ndarray, start: int) -> None:
        stop = start + len(rec)
        blocks = self._block_copies(rec.dtype)
        for g in self.req.groups:
            if g.key in blocks:
                vdt, dst = blocks[g.key]
                np.copyto(dst[start:stop], rec.view(vdt)["v"])
                continue
            out = self.groups[g.key]
            for j, (name, scale) in enumerate(zip(g.props, g.scales)):
                if scale is None:
                    out[start:stop, j] = rec[name]
                else:
                    np.multiply(rec[name], scale, out=out[start:stop, j], casting="unsafe")
        for c in self.req.columns:
            self.columns[c][start:stop] = rec[c]

    def fill_from_values(self, name: str, values: np.ndarray, start: int) -> None:
        """Scatter one scalar property (gathered by the variable-length path)."""
        stop = start + len(values)
        for g in self.req.groups:
            for j, (pname, scale) in enumerate(zip(g.props, g.scales)):
                if pname == name:
                    out = self.groups[g.key]
                    if scale is None:
                        out[start:stop, j] = values
                    else:
                        np.multiply(values, scale, out=out[start:stop, j], casting="unsafe")
        if name in self.columns:
            self.columns[name][start:stop] = values


def _read_scalar_element(stream: _Stream, el: PlyElementHeader, req: _Request | None, bo: str, where: str) -> _ElementData | None:
    rec_dtype = np.dtype([(p.name, p.dtype.newbyteorder(bo)) for p in el.properties])
    size = rec_dtype.itemsize
    if req is None:
        need = el.count * size
        if stream.skip(need) < need:
            raise _truncated(where, el, 0)
        return None
    outs = _Outputs(el, req)
    per = max(1, _CHUNK_BYTES // max(size, 1))
    raw = np.empty(min(per, el.count) * size, np.uint8)
    done = 0
    while done < el.count:
        n = min(per, el.count - done)
        got = stream.readinto_exact(memoryview(raw)[: n * size])
        if got < n * size:
            raise _truncated(where, el, done + got // size)
        outs.fill_scalars(raw[: n * size].view(rec_dtype), done)
        done += n
    return _ElementData(el.count, outs.groups, outs.columns)


def _read_list_element(stream: _Stream, el: PlyElementHeader, req: _Request | None, bo: str, where: str) -> _ElementData | None:
    req = req or _Request()
    outs = _Outputs(el, req)
    if el.count == 0:
        return _ElementData(0, outs.groups, outs.columns,
                            {name: (np.zeros(0, np.int32), np.zeros(0, dt)) for name, dt in req.lists.items()})

    # Peek at the first record to learn its list lengths.
    first = bytearray()
    lengths: dict[str, int] = {}
    for p in el.properties:
        if not p.is_list:
            chunk = stream.read(p.dtype.itemsize)
            first += chunk
            if len(chunk) < p.dtype.itemsize:
                raise _truncated(where, el, 0)
            continue
        cdt = p.count_dtype.newbyteorder(bo)
        chunk = stream.read(cdt.itemsize)
        first += chunk
        if len(chunk) < cdt.itemsize:
            raise _truncated(where, el, 0)
        k = int(np.frombuffer(chunk, cdt)[0])
        if k < 0:
            raise InputError(where, f"element '{el.name}' record 0: list '{p.name}' has negative length {k}")
        if k > _MAX_LIST:
            raise InputError(where, f"element '{el.name}' record 0: list '{p.name}' claims {k} entries; the file is corrupt")
        lengths[p.name] = k
        items = stream.read(k * p.dtype.itemsize)
        first += items
        if len(items) < k * p.dtype.itemsize:
            raise _truncated(where, el, 0)
    stream.unread(bytes(first))
    if any(k == 0 for k in lengths.values()):
        var_counts, var_flat = _read_variable_tail(stream, el, req, outs, 0, bo, where)
        return _ElementData(el.count, outs.groups, outs.columns,
                            {name: (var_counts[name], var_flat[name]) for name in req.lists})

    fields = []
    for i, p in enumerate(el.properties):
        if p.is_list:
            fields.append((f"\0count{i}", p.count_dtype.newbyteorder(bo)))
            fields.append((p.name, p.dtype.newbyteorder(bo), (lengths[p.name],)))
        else:
            fields.append((p.name, p.dtype.newbyteorder(bo)))
    rec_dtype = np.dtype(fields)
    size = rec_dtype.itemsize
    count_fields = [(f"\0count{i}", p) for i, p in enumerate(el.properties) if p.is_list]

    fixed_lists = {name: np.empty((el.count, lengths[name]), dt) for name, dt in req.lists.items()}
    # Copying a list as one opaque V<k*size> field is ~2x faster than element-wise (unaligned)
    # copies; valid when the file's item type has the output's size and byte order (int/uint ->
    # int32: same bits; out-of-range uints turn negative and fail the index range check).
    raw_copy: dict[str, tuple[np.dtype, np.ndarray]] = {}
    for name, dt in req.lists.items():
        item = el.prop(name).dtype.newbyteorder(bo)
        if item.kind in "iu" and np.dtype(dt).kind in "iu" and item.itemsize == np.dtype(dt).itemsize \
                and item.isnative and lengths[name] > 0:
            width = lengths[name] * item.itemsize
            vdt = np.dtype({"names": [name], "formats": [f"V{width}"],
                            "offsets": [rec_dtype.fields[name][1]], "itemsize": rec_dtype.itemsize})
            raw_copy[name] = (vdt, fixed_lists[name].reshape(-1).view(f"V{width}"))

    def copy_lists(raw_bytes: np.ndarray, chunk: np.ndarray, start: int, count: int) -> None:
        for name in req.lists:
            if name in raw_copy:
                vdt, dst = raw_copy[name]
                np.copyto(dst[start:start + count], raw_bytes.view(vdt)[name][:count])
            else:
                fixed_lists[name][start:start + count] = chunk[name][:count]
    per = max(1, _CHUNK_BYTES // size)
    raw = np.empty(min(per, el.count) * size, np.uint8)
    done = 0
    switch_at = None
    while done < el.count:
        n = min(per, el.count - done)
        got = stream.readinto_exact(memoryview(raw)[: n * size])
        nrec = got // size
        chunk = raw[: nrec * size].view(rec_dtype)
        good = nrec
        for cname, p in count_fields:
            bad = chunk[cname] != lengths[p.name]
            if bad.any():
                good = min(good, int(np.argmax(bad)))
        if good < n:  # a record of another length (or the end of the file) inside this chunk
            if good:
                outs.fill_scalars(chunk[:good], done)
                copy_lists(raw[: nrec * size], chunk, done, good)
            stream.unread(bytes(raw[good * size: got]))
            done += good
            switch_at = done
            break
        outs.fill_scalars(chunk, done)
        copy_lists(raw[: n * size], chunk, done, n)
        done += n
    del raw, raw_copy

    if switch_at is None:
        lists = {}
        for name, arr in fixed_lists.items():
            lists[name] = (np.full(el.count, lengths[name], np.int32), arr.reshape(-1))
        return _ElementData(el.count, outs.groups, outs.columns, lists)

    # Mixed list lengths from record `switch_at` on.
    heads = {name: arr[:switch_at].reshape(-1) for name, arr in fixed_lists.items()}
    del fixed_lists
    var_counts, flats = _read_variable_tail(stream, el, req, outs, switch_at, bo, where, heads)
    del heads
    lists = {}
    for name in req.lists:
        counts = np.empty(el.count, np.int32)
        counts[:switch_at] = lengths[name]
        counts[switch_at:] = var_counts[name]
        lists[name] = (counts, flats[name])
    return _ElementData(el.count, outs.groups, outs.columns, lists)


def _gather(buf: bytes, pos: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Values of ``dtype`` (with explicit byte order) at arbitrary byte positions of ``buf``."""
    s = dtype.itemsize
    if s == 1:
        return np.frombuffer(buf, dtype)[pos]
    # An overlapping, unaligned view: element i is the value starting at byte i.
    view = np.ndarray((len(buf) - s + 1,), dtype=dtype, buffer=buf, offset=0, strides=(1,))
    return view[pos].astype(dtype.newbyteorder("="), copy=False)


# A record layout for the offset scans: ``segs`` lists, per list property in record order, the
# bytes of scalars before its length (``gap``) and its item size; ``tail`` is the bytes of the
# scalars after the last list. A record is ``gap0, len0, items0, gap1, len1, items1, ..., tail``.


def _layout(el: PlyElementHeader) -> tuple[tuple[tuple[int, int, PlyProperty], ...], int]:
    segs, gap = [], 0
    for p in el.properties:
        if p.is_list:
            segs.append((gap, p.dtype.itemsize, p))
            gap = 0
        else:
            gap += p.dtype.itemsize
    return tuple(segs), gap


def _scalar_step(b: bytes, segs: tuple[tuple[int, int], ...], tail: int) -> Callable[[int], int]:
    """``o -> start of the next record`` for uchar list lengths (IndexError past the data)."""
    if len(segs) == 1:
        (pre, isz), = segs
        base = pre + 1 + tail
        return lambda o: o + base + isz * b[o + pre]

    def step(o: int) -> int:
        for gap, isz in segs:
            o += gap
            o += 1 + isz * b[o]
        return o + tail
    return step


def _record_offsets_u1(b: bytes, nrec: int, segs: tuple[tuple[int, int], ...], tail: int) -> tuple[np.ndarray, int]:
    """Start offsets of ``nrec`` records whose lists all have uchar lengths (``segs``, ``tail``: above).

    Returns the offsets and the end of the last record; ``EOFError(i)`` when record ``i``
    runs past the data. Uses :func:`_record_offsets_blocked` for large elements.
    """
    if nrec >= _BLOCKED_MIN_RECORDS:
        return _record_offsets_blocked(b, nrec, segs, tail)
    offs = array("q", bytes(8 * nrec))
    o = 0
    i = 0
    try:
        if len(segs) == 1:  # inline: the common single-list face element
            (pre, isz), = segs
            base = pre + 1 + tail
            for i in range(nrec):
                offs[i] = o
                o += base + isz * b[o + pre]
        else:
            step = _scalar_step(b, segs, tail)
            for i in range(nrec):
                offs[i] = o
                o = step(o)
    except IndexError:
        raise EOFError(i) from None
    if o > len(b):
        raise EOFError(nrec - 1)
    return np.frombuffer(offs, np.int64), o


_BLOCKED_MIN_RECORDS = 1 << 17  # below this the plain scan is as fast


def _vector_step(barr: np.ndarray, p: np.ndarray, segs, tail: int, seen: np.ndarray | None = None):
    """The next record start of every position in ``p``, and whether its lengths were in the data
    (and, with ``seen`` (one row of 256 per list), all plausible)."""
    n = len(barr)
    ok = np.ones(p.shape, bool)
    for j, (gap, isz) in enumerate(segs):
        cpos = p + gap
        ok &= cpos < n
        c = barr[np.minimum(cpos, n - 1)]
        if seen is not None:
            ok &= seen[j][c]
        p = cpos + 1 + isz * c.astype(p.dtype)
    return p + tail, ok


def _record_offsets_blocked(b: bytes, nrec: int, segs: tuple[tuple[int, int], ...], tail: int) -> tuple[np.ndarray, int]:
    """The same as the sequential scan, mostly vectorised.

    Record boundaries are a chain: the next start is a function of the list lengths read at the
    current one (``o + base + isz * b[o + pre]`` for one list). The data is
    cut into blocks and, in lockstep across all blocks, a speculative chain is followed from near
    the start of every block to the block's end. Each chain starts at the first position whose
    next few records all have list lengths seen in the first records of the element (almost
    always a true record start). Chains are deterministic, so once the true chain (walked block
    by block from offset 0) lands on a position of a block's speculative chain it coincides with
    it up to the block's end; where it enters a block off that chain it is walked sequentially
    until it joins. The result is exact whatever the data; only the speed depends on guessing.
    """
    n = len(b)
    barr = np.frombuffer(b, np.uint8)
    step = _scalar_step(b, segs, tail)
    pdt = np.int32 if n < (1 << 31) - (1 << 20) else np.int64  # byte positions
    nblocks_target = int(max(16, min(8192, nrec // 64)))
    bk = max(256, -(-n // nblocks_target))
    nblocks = -(-n // bk)
    block0 = np.arange(nblocks, dtype=pdt) * pdt(bk)
    limit = np.minimum(block0 + bk, n).astype(pdt)

    # List lengths seen in the first records (a short sequential scan) -> plausible starts.
    seen = np.zeros((len(segs), 256), bool)
    o = 0
    try:
        for _ in range(min(nrec, 4096)):
            for j, (gap, isz) in enumerate(segs):
                o += gap
                c = b[o]
                seen[j, c] = True
                o += 1 + isz * c
            o += tail
    except IndexError:
        pass
    longest = tail + sum(gap + 1 + isz * int(np.flatnonzero(seen[j]).max() if seen[j].any() else 0)
                         for j, (gap, isz) in enumerate(segs))
    width = int(min(max(longest, 1), 1024))
    cand = block0[:, None] + np.arange(width, dtype=pdt)[None, :]
    ok = cand < limit[:, None]
    p = cand
    for _ in range(4):
        p, fine = _vector_step(barr, p, segs, tail, seen)
        ok &= fine
    pos = np.where(ok.any(axis=1), cand[np.arange(nblocks), ok.argmax(axis=1)], block0).astype(pdt)
    del cand, ok, p

    ids = np.arange(nblocks, dtype=pdt)
    exit_ = np.full(nblocks, -1, pdt)
    steps: list[tuple[np.ndarray, np.ndarray]] = []
    while len(ids):
        steps.append((ids, pos))
        nxt, inb = _vector_step(barr, pos, segs, tail)
        stay = inb & (nxt < limit[ids])
        if not stay.all():
            leave = ~stay
            exit_[ids[leave]] = np.where(inb[leave], nxt[leave], -1)
            ids, pos = ids[stay], nxt[stay]
        else:
            pos = nxt
    lengths = np.zeros(nblocks, np.int64)
    for s_ids, _ in steps:
        lengths[s_ids] += 1
    first = np.cumsum(lengths) - lengths
    chains = np.empty(int(lengths.sum()), pdt)
    for k_step, (s_ids, s_pos) in enumerate(steps):
        chains[first[s_ids] + k_step] = s_pos
    del steps

    on_chain = bytearray(n)  # 1 where some block's speculative chain has a record start
    np.frombuffer(on_chain, np.uint8)[chains] = 1

    segments: list[np.ndarray] = []
    o = 0
    got = 0
    last = -1
    while got < nrec:
        if o < 0 or o >= n:
            raise EOFError(got)
        j = o // bk
        if on_chain[o]:  # from here the true chain is block j's speculative chain
            seg = chains[first[j]: first[j] + lengths[j]]
            k = 0 if seg[0] == o else int(seg.searchsorted(o))
            take = min(len(seg) - k, nrec - got)
            segments.append(seg[k:k + take])
            got += take
            last = int(seg[k + take - 1])
            o = int(seg[k + take]) if k + take < len(seg) else int(exit_[j])
            continue
        # Off every speculative chain: walk until joining block j's chain or leaving the block.
        lim = (j + 1) * bk
        walk = array("q")
        try:
            while got < nrec and o < lim and not on_chain[o]:
                walk.append(o)
                got += 1
                last = o
                o = step(o)
        except IndexError:
            raise EOFError(max(got - 1, 0)) from None
        segments.append(np.frombuffer(walk, np.int64).astype(pdt))
    try:
        end = step(last)
    except IndexError:
        raise EOFError(nrec - 1) from None
    if end > n:
        raise EOFError(nrec - 1)
    return np.concatenate(segments), end


def _record_offsets_generic(b: bytes, nrec: int, segs, tail: int, bo: str, where: str, el_name: str) -> tuple[np.ndarray, int]:
    """The sequential scan for lists with any integer length type; ``segs`` holds (gap, item size, property)."""
    codes = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I"}
    plan = [(gap, struct.Struct(bo + codes[p.count_dtype.str[1:]]).unpack_from, p.count_dtype.itemsize, isz)
            for gap, isz, p in segs]
    offs = array("q", bytes(8 * nrec))
    o = 0
    i = 0
    try:
        for i in range(nrec):
            offs[i] = o
            for gap, unpack, cs, isz in plan:
                o += gap
                k = unpack(b, o)[0]
                if k < 0:
                    raise InputError(where, f"element '{el_name}' has a list of negative length {k}")
                o += cs + isz * k
            o += tail
    except struct.error:
        raise EOFError(i) from None
    if o > len(b):
        raise EOFError(nrec - 1)
    return np.frombuffer(offs, np.int64), o


def _read_variable_tail(stream: _Stream, el: PlyElementHeader, req: _Request, outs: _Outputs, start: int,
                        bo: str, where: str, heads: dict[str, np.ndarray] | None = None):
    """Parse records ``start..count`` of an element with variable-length lists (one or several).

    Returns, per list property, the lengths of those records' lists and, per kept list, the flat
    values of the whole element: ``heads[name]`` (the values of records ``0..start``, already
    read) followed by the values gathered here, written straight into one array.
    """
    nrec = el.count - start
    b = stream.read_rest()
    segs, tail = _layout(el)
    try:
        if all(p.count_dtype == np.uint8 for _, _, p in segs):
            offs, end = _record_offsets_u1(b, nrec, tuple((gap, isz) for gap, isz, _ in segs), tail)
        else:
            offs, end = _record_offsets_generic(b, nrec, segs, tail, bo, where, el.name)
    except EOFError as e:
        raise _truncated(where, el, start + int(e.args[0])) from None
    if end > len(b):
        raise _truncated(where, el, el.count - 1)

    # Walk the properties in record order with one byte position per record.
    wanted = set(outs.columns) | {name for g in req.groups for name in g.props}
    pos = offs.astype(np.int64)
    all_counts: dict[str, np.ndarray] = {}
    flat: dict[str, np.ndarray] = {}
    for p in el.properties:
        if not p.is_list:
            if p.name in wanted:
                outs.fill_from_values(p.name, _gather(b, pos, p.dtype.newbyteorder(bo)), start)
            pos += p.dtype.itemsize
            continue
        cdt = p.count_dtype.newbyteorder(bo)
        cs, isz = cdt.itemsize, p.dtype.itemsize
        counts = _gather(b, pos, cdt).astype(np.int32)
        all_counts[p.name] = counts
        if p.name in req.lists:
            item_dt = p.dtype.newbyteorder(bo)
            head = (heads or {}).get(p.name)
            h = 0 if head is None else len(head)
            out = np.empty(h + int(counts.sum(dtype=np.int64)), req.lists[p.name])
            if h:
                out[:h] = head
            cur = h
            for a in range(0, nrec, _GATHER_RECORDS):
                c = counts[a:a + _GATHER_RECORDS]
                m = int(c.sum(dtype=np.int64))
                if m == 0:
                    continue
                starts = pos[a:a + _GATHER_RECORDS] + cs
                first_item = np.cumsum(c, dtype=np.int64) - c
                ipos = np.repeat(starts - first_item * isz, c)
                ipos += np.arange(m, dtype=np.int64) * isz
                out[cur:cur + m] = _gather(b, ipos, item_dt)
                cur += m
            flat[p.name] = out
        pos += cs
        pos += counts.astype(np.int64) * isz
    stream.unread(memoryview(b)[end:])
    return all_counts, flat


def _read_binary(fh: IO[bytes], header: PlyHeader, requests: dict[str, _Request], where: str, size: int | None) -> dict[str, _ElementData]:
    bo = header.byte_order
    remaining = None if size is None else size - header.header_bytes
    stream = _Stream(fh)
    out: dict[str, _ElementData] = {}
    last = max((i for i, e in enumerate(header.elements) if e.name in requests), default=-1)
    for i, el in enumerate(header.elements[: last + 1]):
        if not el.properties:
            if el.name in requests:
                out[el.name] = _ElementData(el.count)
            continue
        if remaining is not None and el.count * el.min_record_bytes() > remaining:
            raise _truncated(where, el, remaining // max(el.min_record_bytes(), 1))
        req = requests.get(el.name)
        if el.has_lists:
            data = _read_list_element(stream, el, req, bo, where)
        else:
            data = _read_scalar_element(stream, el, req, bo, where)
        if data is not None:
            out[el.name] = data
        if remaining is not None:
            remaining -= el.count * el.min_record_bytes()  # a lower bound of what was used
    return out


# ----------------------------------------------------------------------------- ASCII bodies


_WHITESPACE = np.zeros(256, bool)
_WHITESPACE[list(b" \t\r\n\v\f")] = True


def _ascii_values(data: bytes, where: str, token_starts: np.ndarray, token_lines: np.ndarray) -> np.ndarray:
    """Every whitespace-separated token of ``data`` as float64 (exact for every PLY integer type)."""
    try:
        vals = np.fromstring(data, dtype=np.float64, sep=" ")  # C speed; stops at anything odd
        if len(vals) == len(token_starts):
            return vals
    except ValueError:
        pass
    # Spellings numpy's parser refuses but Python's float() takes ("Infinity"), or a bad token.
    tokens = data.split()
    out = np.empty(len(tokens), np.float64)
    for i, t in enumerate(tokens):
        try:
            out[i] = float(t)
        except ValueError:
            line = int(token_lines[i]) + 1
            raise InputError(where, f"PLY body line {line} (after the header): {t[:40].decode('ascii', 'replace')!r} is not a number") from None
    return out


def _as_type(vals: np.ndarray, dtype: np.dtype, where: str, what: Callable[[int], str]) -> np.ndarray:
    """``vals`` (float64) as ``dtype``; integer types must get integers in their range."""
    if dtype.kind == "f":
        with np.errstate(over="ignore", invalid="ignore"):
            return vals.astype(dtype)
    info = np.iinfo(dtype)
    bad = ~((vals == np.floor(vals)) & (vals >= info.min) & (vals <= info.max))  # NaN fails too
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(where, f"{what(i)}: {float(vals[i])!r} is not a {dtype.name} value")
    return vals.astype(dtype)


def _read_ascii(fh: IO[bytes], header: PlyHeader, requests: dict[str, _Request], where: str) -> dict[str, _ElementData]:
    """ASCII body, one record a line (blank lines are skipped), parsed with vectorised numpy.

    The tokens are parsed into one float64 array; each record's first token is known from its
    line, so properties (any number of lists included) are gathered for all records of an
    element at once, property by property.
    """
    data = _Stream(fh).read_rest()
    buf = np.frombuffer(data, np.uint8)
    ws = _WHITESPACE[buf]
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))  # first byte of each token
    del ws
    lines = np.searchsorted(np.flatnonzero(buf == 10), starts)  # line (0-based) of each token
    vals = _ascii_values(data, where, starts, lines)
    del starts, buf
    ntok = len(vals)
    rec_first = np.flatnonzero(np.diff(lines, prepend=-1))  # first token of each non-empty line
    rec_end = np.append(rec_first[1:], ntok)
    out: dict[str, _ElementData] = {}
    last = max((i for i, e in enumerate(header.elements) if e.name in requests), default=-1)
    line0 = 0  # records are the non-empty lines, in order
    for el in header.elements[: last + 1]:
        n = el.count
        if not el.properties:
            if el.name in requests:
                out[el.name] = _ElementData(n)
            continue
        if line0 + n > len(rec_first):
            raise _truncated(where, el, len(rec_first) - line0)
        req = requests.get(el.name)
        first, end = rec_first[line0:line0 + n], rec_end[line0:line0 + n]
        line0 += n
        if req is None and not el.has_lists:
            bad = (end - first) != len(el.properties)
            if bad.any():
                i = int(np.argmax(bad))
                raise InputError(where, f"element '{el.name}' record {i} (body line {int(lines[first[i]]) + 1}) has "
                                        f"{int(end[i] - first[i])} values; expected {len(el.properties)}")
            continue
        out_el = _ascii_element(vals, lines, first, end, el, req or _Request(), where,
                                int(rec_first[-1]) if len(rec_first) else -1)
        if req is not None:
            out[el.name] = out_el
    return out


def _ascii_element(vals: np.ndarray, lines: np.ndarray, first: np.ndarray, end: np.ndarray, el: PlyElementHeader,
                   req: _Request, where: str, last_line_first: int) -> _ElementData:
    """One element's records: ``first``/``end`` index each record's tokens in ``vals``."""
    outs = _Outputs(el, req)
    n = el.count
    pos = first.astype(np.int64)  # the next token of each record

    def at(i: int) -> str:
        return f"element '{el.name}' record {i} (body line {int(lines[first[i]]) + 1})"

    def need(k: np.ndarray | int, p: PlyProperty) -> None:
        short = pos + k > end
        if short.any():
            i = int(np.argmax(short))
            if first[i] == last_line_first:  # the file's last line, cut short
                raise InputError(where, f"truncated: {at(i)}, the last line, ends before property '{p.name}'")
            raise InputError(where, f"{at(i)} ends before property '{p.name}' ({int(end[i] - first[i])} values)")

    lists: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    wanted = set(req.columns) | {name for g in req.groups for name in g.props}
    for p in el.properties:
        if not p.is_list:
            need(1, p)
            if p.name in wanted:
                outs.fill_from_values(p.name, _as_type(vals[pos], p.dtype, where, lambda i: f"{at(i)} property '{p.name}'"), 0)
            pos += 1
            continue
        need(1, p)
        counts = _as_type(vals[pos], p.count_dtype, where, lambda i: f"{at(i)} length of list '{p.name}'").astype(np.int64)
        if (counts < 0).any():
            i = int(np.argmax(counts < 0))
            raise InputError(where, f"{at(i)}: list '{p.name}' has negative length {int(counts[i])}")
        pos += 1
        need(counts, p)
        if p.name in req.lists:
            total = int(counts.sum())
            idx = np.repeat(pos - (np.cumsum(counts) - counts), counts) + np.arange(total, dtype=np.int64)
            items = _as_type(vals[idx], p.dtype, where, lambda j: f"element '{el.name}' list '{p.name}' item {j}")
            lists[p.name] = (counts.astype(np.int32), items.astype(req.lists[p.name]))
        pos += counts
    extra = pos != end
    if extra.any():
        i = int(np.argmax(extra))
        raise InputError(where, f"{at(i)} has {int(end[i] - first[i])} values; expected {int(pos[i] - first[i])}")
    for name, dt in req.lists.items():
        lists.setdefault(name, (np.zeros(n, np.int32), np.zeros(0, dt)))
    return _ElementData(n, outs.groups, outs.columns, lists)


def _file_size(fh: IO[bytes]) -> int | None:
    try:
        return os.fstat(fh.fileno()).st_size
    except (AttributeError, OSError, io.UnsupportedOperation):
        pass
    size = getattr(fh, "_orig_file_size", None)  # zipfile.ZipExtFile
    return int(size) if isinstance(size, int) else None


def _read_elements(where: str, opener: Callable[[], IO[bytes]], build: Callable[[PlyHeader], dict[str, _Request]]):
    """Parse the header, let ``build`` validate it and say what to keep, then read the body."""
    try:
        with opener() as fh:
            header = _parse_header(fh, where)
            requests = build(header)
            if header.format != "ascii":
                return header, _read_binary(fh, header, requests, where, _file_size(fh))
            size = _file_size(fh)
            if size is not None:
                # Every ASCII value takes at least one character and one separator.
                need = sum(el.count * 2 * len(el.properties) for el in header.elements) - 1
                if need > size - header.header_bytes:
                    raise InputError(where, "truncated: the body is too short for the element counts in the header")
            return header, _read_ascii(fh, header, requests, where)
    except BaseException as e:
        raise _as_input_error(e, where) from None


# ----------------------------------------------------------------------------- mesh level


@dataclass
class PlyMesh:
    """What ``read_ply_mesh`` returns; arrays are in the file's own units and axes."""

    path: str
    header: PlyHeader
    points: np.ndarray  # (V, 3) float32 (or float64 when the file stores doubles)
    normals: np.ndarray | None = None  # (V, 3) float32; non-finite normals are zeroed
    colors: np.ndarray | None = None  # (V, 3) float32 in [0, 1]
    face_counts: np.ndarray | None = None  # (F,) int32; None when the file has no faces
    face_indices: np.ndarray | None = None  # (sum(face_counts),) int32
    face_props: dict[str, np.ndarray] = field(default_factory=dict)  # per-face scalars
    vertex_props: dict[str, np.ndarray] = field(default_factory=dict)  # requested per-vertex scalars

    @property
    def n_vertices(self) -> int:
        return len(self.points)

    @property
    def n_faces(self) -> int:
        return 0 if self.face_counts is None else len(self.face_counts)


def _as_input_error(e: BaseException, where: str) -> BaseException:
    """The one-line ``InputError`` for what reading a PLY raised (other exceptions pass as they are)."""
    if isinstance(e, InputError) or not isinstance(e, Exception):
        return e  # ours already, or KeyboardInterrupt/SystemExit: re-raise unchanged
    if isinstance(e, FileNotFoundError):
        return InputError(where, "file not found")
    if isinstance(e, IsADirectoryError):
        return InputError(where, "is a folder, not a PLY file")
    if isinstance(e, MemoryError):
        return InputError(where, "PLY file too large to read into memory")
    if isinstance(e, (OSError, EOFError, zlib.error, zipfile.BadZipFile)):
        return InputError(where, f"cannot read ({e})")
    if isinstance(e, (ValueError, IndexError, OverflowError, struct.error)):  # malformed data numpy tripped on
        return InputError(where, f"cannot parse PLY body ({type(e).__name__}: {e})")
    return e


def read_ply_header(path: str | os.PathLike, opener: Callable[[], IO[bytes]] | None = None, where: str | None = None) -> PlyHeader:
    """Only the header (cheap): element counts and property types."""
    w = where or os.fspath(path)
    opener = opener or (lambda: open(path, "rb"))
    try:
        with opener() as fh:
            return _parse_header(fh, w)
    except BaseException as e:
        raise _as_input_error(e, w) from None


def _float_prop(where: str, el: PlyElementHeader, name: str) -> PlyProperty:
    p = el.prop(name)
    if p is None:
        raise InputError(where, f"'{el.name}' element has no '{name}' property")
    if p.is_list:
        raise InputError(where, f"'{el.name}' property '{name}' is a list ({p.describe()}); expected float or double")
    if p.dtype.kind != "f":
        raise InputError(where, f"'{el.name}' property '{name}' is {p.type_name}; expected float or double")
    return p


def _color_scale(p: PlyProperty) -> float | None:
    """Factor to [0, 1]: uchar/char / 255, ushort/short / 65535, float as is, wider ints / 255."""
    if p.dtype.kind == "f":
        return None
    if p.dtype.itemsize == 2:
        return 1.0 / 65535.0
    return 1.0 / 255.0


def read_ply_mesh(
    path: str | os.PathLike,
    *,
    opener: Callable[[], IO[bytes]] | None = None,
    where: str | None = None,
    faces: str = "optional",
    vertex_props: tuple[str, ...] = (),
    normals: bool = True,
    colors: bool = True,
) -> PlyMesh:
    """Read and validate a PLY mesh or point cloud.

    ``faces``: ``"required"`` (InputError without a non-empty face element), ``"optional"`` or
    ``"ignore"`` (do not read faces; point clouds). ``opener`` returns a fresh binary stream of
    the file (e.g. a zip member); ``where`` is the name errors use (default: ``path``).
    ``vertex_props``: extra per-vertex scalar properties to return (missing ones are skipped).
    """
    w = where or os.fspath(path)
    opener = opener or (lambda: open(path, "rb"))
    plan: dict = {}

    def build(h: PlyHeader) -> dict[str, _Request]:
        v = h.element("vertex")
        if v is None:
            raise InputError(w, "PLY has no 'vertex' element")
        if v.count == 0:
            raise InputError(w, "PLY has no vertices (empty)")
        xyz = [_float_prop(w, v, n) for n in ("x", "y", "z")]
        pdt = np.dtype(np.float64) if any(p.dtype.itemsize == 8 for p in xyz) else np.dtype(np.float32)
        req = _Request(groups=[_Group("points", ("x", "y", "z"), pdt, (None, None, None))])
        if normals and all(v.prop(n) is not None for n in NORMAL_NAMES):
            for n in NORMAL_NAMES:
                _float_prop(w, v, n)
            req.groups.append(_Group("normals", NORMAL_NAMES, np.dtype(np.float32), (None, None, None)))
        if colors:
            for names in COLOR_NAMES:
                props = [v.prop(n) for n in names]
                if all(p is not None for p in props):
                    for p in props:
                        if p.is_list:
                            raise InputError(w, f"'vertex' property '{p.name}' is a list ({p.describe()}); expected a colour channel")
                    req.groups.append(_Group("colors", names, np.dtype(np.float32), tuple(_color_scale(p) for p in props)))
                    break
        req.columns = tuple(n for n in vertex_props if v.prop(n) is not None and not v.prop(n).is_list)
        requests = {"vertex": req}
        f = h.element("face")
        if faces != "ignore" and f is not None:
            ip = next((f.prop(n) for n in INDEX_NAMES if f.prop(n) is not None), None)
            if ip is None:
                raise InputError(w, "'face' element has no 'vertex_indices' list")
            if not ip.is_list:
                raise InputError(w, f"'face' property '{ip.name}' is {ip.type_name}, not a list of vertex indices")
            if ip.dtype.kind not in "iu":
                raise InputError(w, f"'face' property '{ip.name}' holds {ip.type_name} values; vertex indices must be integers")
            requests["face"] = _Request(
                columns=tuple(p.name for p in f.properties if not p.is_list),
                lists={ip.name: np.dtype(np.int32)},
            )
            plan["index_name"] = ip.name
        if faces == "required" and (f is None or f.count == 0):
            raise InputError(w, "PLY has no faces" if f is not None else "PLY has no 'face' element (a point cloud, not a mesh)")
        return requests

    header, data = _read_elements(w, opener, build)

    vd = data["vertex"]
    points = vd.groups["points"]
    if not np.isfinite(points).all():  # (the flat reduction is ~30x faster than per row)
        bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
        raise InputError(w, f"vertex {int(bad[0])} has a NaN or infinite coordinate ({len(bad)} vertices affected)")
    nrm = vd.groups.get("normals")
    if nrm is not None:
        ok = np.isfinite(nrm)
        if not ok.all():
            nrm[~ok] = 0.0
    col = vd.groups.get("colors")
    if col is not None:
        np.nan_to_num(col, copy=False, nan=0.0, posinf=1.0, neginf=0.0)
        np.clip(col, 0.0, 1.0, out=col)

    mesh = PlyMesh(w, header, points, nrm, col, vertex_props=dict(vd.columns))
    fd = data.get("face")
    if fd is not None:
        counts, flat = fd.lists[plan["index_name"]]
        mesh.face_counts, mesh.face_indices = counts, flat
        mesh.face_props = dict(fd.columns)
        _check_faces(w, counts, flat, len(points))
        if faces == "required" and len(counts) == 0:
            raise InputError(w, "PLY has no faces")
    return mesh


def _check_faces(where: str, counts: np.ndarray, flat: np.ndarray, n_vertices: int) -> None:
    if len(counts) == 0:
        return
    small = counts < 3
    if small.any():
        i = int(np.argmax(small))
        raise InputError(where, f"face {i} has {int(counts[i])} vertices (a face needs at least 3)")
    lo, hi = int(flat.min()), int(flat.max())
    if lo < 0 or hi >= n_vertices:
        bad = np.flatnonzero((flat < 0) | (flat >= n_vertices))[0]
        face = int(np.searchsorted(np.cumsum(counts, dtype=np.int64), bad, side="right"))
        raise InputError(where, f"face {face} refers to vertex {int(flat[bad])}, but there are only {n_vertices} vertices (index out of range)")
