"""The shared PLY reader: layouts, fast paths against plyfile, and every kind of bad file.

plyfile (GPL-3.0) is only a test oracle here (the ``test`` extra), never a runtime dependency:
files written by plyfile itself are read by ``_ply`` and compared with what plyfile reads back.
"""

from __future__ import annotations

import warnings
import zipfile

import numpy as np
import pytest

from fixtures_scenes import grid, write_ply
from scenic_usd.converters import _ply
from scenic_usd.converters._ply import read_ply_header, read_ply_mesh
from scenic_usd.errors import InputError

try:
    import plyfile  # the oracle; in the ``test`` extra
except ImportError:  # pragma: no cover - the bad-file tests still run without it
    plyfile = None
oracle = pytest.mark.skipif(plyfile is None, reason="plyfile (the test oracle) is not installed")


def _verts(pts, **extra):
    v = {"x": ("float", pts[:, 0]), "y": ("float", pts[:, 1]), "z": ("float", pts[:, 2])}
    v.update(extra)
    return v


def _ref(path):
    """(points, counts, flat) as plyfile reads them."""
    d = plyfile.PlyData.read(str(path))
    v = d["vertex"]
    pts = np.stack([v["x"], v["y"], v["z"]], axis=1)
    if "face" not in d:
        return pts, None, None
    lists = d["face"]["vertex_indices"]
    return pts, np.array([len(x) for x in lists]), (np.concatenate(list(lists)) if len(lists) else np.zeros(0))


def _random_mesh(rng, nv=60, nf=200, sizes=(3, 4)):
    pts = rng.random((nv, 3)).astype(np.float32)
    faces = [list(rng.integers(0, nv, rng.choice(sizes))) for _ in range(nf)]
    return pts, faces


@oracle
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
@pytest.mark.parametrize("sizes", [(3,), (4,), (3, 4), (3, 4, 5, 7)])
def test_layouts_match_plyfile(tmp_path, fmt, sizes):
    rng = np.random.default_rng(len(sizes))
    pts, faces = _random_mesh(rng, sizes=sizes)
    ids = np.arange(len(faces)) * 7 - 3
    p = write_ply(tmp_path / "m.ply", _verts(pts), faces, face_props={"object_id": ("int", ids)}, fmt=fmt)
    m = read_ply_mesh(p)
    rp, rc, rf = _ref(p)
    np.testing.assert_array_equal(m.points, rp)
    np.testing.assert_array_equal(m.face_counts, rc)
    np.testing.assert_array_equal(m.face_indices, rf)
    np.testing.assert_array_equal(m.face_props["object_id"], ids)
    assert m.face_counts.dtype == np.int32 and m.face_indices.dtype == np.int32


@pytest.mark.parametrize("first", [False, True])
def test_face_props_before_and_after_the_list(tmp_path, first):
    rng = np.random.default_rng(5)
    pts, faces = _random_mesh(rng, nf=50)
    props = {"a": ("ushort", np.arange(50)), "b": ("double", np.linspace(0, 1, 50))}
    p = write_ply(tmp_path / "m.ply", _verts(pts), faces, face_props=props, face_props_first=first,
                  count_type="int", index_type="uint")
    m = read_ply_mesh(p)
    np.testing.assert_array_equal(m.face_props["a"], np.arange(50))
    np.testing.assert_allclose(m.face_props["b"], np.linspace(0, 1, 50))
    np.testing.assert_array_equal(m.face_indices, np.concatenate(faces))


def test_switch_to_variable_after_a_long_fixed_run(tmp_path, monkeypatch):
    # The fixed-length reader runs through whole chunks of triangles, then meets quads.
    monkeypatch.setattr(_ply, "_CHUNK_BYTES", 64)
    rng = np.random.default_rng(6)
    pts = rng.random((30, 3)).astype(np.float32)
    faces = [list(rng.integers(0, 30, 3)) for _ in range(40)] + [list(rng.integers(0, 30, 4)) for _ in range(9)]
    p = write_ply(tmp_path / "m.ply", _verts(pts), faces, face_props={"object_id": ("int", np.arange(49))})
    m = read_ply_mesh(p)
    np.testing.assert_array_equal(m.face_counts, [3] * 40 + [4] * 9)
    np.testing.assert_array_equal(m.face_indices, np.concatenate(faces))
    np.testing.assert_array_equal(m.face_props["object_id"], np.arange(49))


@pytest.mark.parametrize("seed", range(4))
def test_blocked_offsets_equal_sequential_scan(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    n = 3000
    counts = rng.choice([3, 4, 5, 0, 9], size=n, p=[0.4, 0.4, 0.1, 0.05, 0.05]).astype(np.uint8)
    pre, post, isz = [(0, 0, 4), (2, 4, 4), (0, 1, 2)][seed % 3]
    buf = bytearray()
    for c in counts:
        buf += rng.integers(0, 256, pre, dtype=np.uint8).tobytes() + bytes([c])
        buf += rng.integers(0, 256, isz * int(c), dtype=np.uint8).tobytes()
        buf += rng.integers(0, 256, post, dtype=np.uint8).tobytes()
    buf += b"\x07" * 5  # trailing bytes of a following element
    b = bytes(buf)
    monkeypatch.setattr(_ply, "_BLOCKED_MIN_RECORDS", 10**9)
    segs = ((pre, isz),)
    seq, seq_end = _ply._record_offsets_u1(b, n, segs, post)
    blk, blk_end = _ply._record_offsets_blocked(b, n, segs, post)
    np.testing.assert_array_equal(seq, blk)
    assert seq_end == blk_end == len(b) - 5
    with pytest.raises(EOFError):
        _ply._record_offsets_blocked(b[: len(b) - 40], n, segs, post)


@pytest.mark.parametrize("seed", range(3))
def test_blocked_offsets_with_two_lists_equal_sequential_scan(seed, monkeypatch):
    # Records "gap0, len0, items0, gap1, len1, items1, tail" (faces with vertex_indices and texcoord).
    rng = np.random.default_rng(10 + seed)
    n = 3000
    segs, tail = [(((0, 4), (0, 4)), 0), (((2, 4), (1, 8)), 3), (((0, 2), (4, 1)), 1)][seed]
    buf = bytearray()
    starts = []
    for _ in range(n):
        starts.append(len(buf))
        for gap, isz in segs:
            c = int(rng.choice([0, 3, 4, 6, 9]))
            buf += rng.integers(0, 256, gap, dtype=np.uint8).tobytes() + bytes([c])
            buf += rng.integers(0, 256, isz * c, dtype=np.uint8).tobytes()
        buf += rng.integers(0, 256, tail, dtype=np.uint8).tobytes()
    end = len(buf)
    buf += b"\x05" * 7
    b = bytes(buf)
    monkeypatch.setattr(_ply, "_BLOCKED_MIN_RECORDS", 10**9)
    seq, seq_end = _ply._record_offsets_u1(b, n, segs, tail)
    blk, blk_end = _ply._record_offsets_blocked(b, n, segs, tail)
    np.testing.assert_array_equal(seq, starts)
    np.testing.assert_array_equal(blk, starts)
    assert seq_end == blk_end == end
    for fn in (_ply._record_offsets_u1, _ply._record_offsets_blocked):
        with pytest.raises(EOFError):
            fn(b[: end - 30], n, segs, tail)


def test_quads_colors_normals_alpha_and_extra_vertex_props(tmp_path):
    pts, quads = grid(3, 2)
    n = len(pts)
    v = _verts(pts, nx=("float", np.zeros(n)), ny=("float", np.zeros(n)), nz=("float", np.ones(n)),
               red=("uchar", np.full(n, 255)), green=("uchar", np.zeros(n)), blue=("uchar", np.full(n, 51)),
               alpha=("uchar", np.full(n, 7)), quality=("float", np.arange(n)))
    p = write_ply(tmp_path / "q.ply", v, quads)
    m = read_ply_mesh(p, vertex_props=("quality", "missing"))
    assert m.n_vertices == 12 and m.n_faces == 6 and set(m.face_counts) == {4}
    np.testing.assert_allclose(m.colors[0], [1.0, 0.0, 0.2], atol=1e-6)
    np.testing.assert_array_equal(m.normals[:, 2], 1.0)
    np.testing.assert_array_equal(m.vertex_props["quality"], np.arange(n))
    assert "missing" not in m.vertex_props


def test_point_cloud_and_double_coordinates(tmp_path):
    pts = np.random.default_rng(0).random((20, 3))
    p = write_ply(tmp_path / "c.ply", {"x": ("double", pts[:, 0]), "y": ("double", pts[:, 1]), "z": ("double", pts[:, 2])})
    m = read_ply_mesh(p)
    assert m.face_counts is None and m.points.dtype == np.float64
    np.testing.assert_array_equal(m.points, pts)
    with pytest.raises(InputError, match="no 'face' element"):
        read_ply_mesh(p, faces="required")


def test_reads_from_a_zip_member_stream(tmp_path):
    rng = np.random.default_rng(3)
    pts, faces = _random_mesh(rng, sizes=(3, 4))
    p = write_ply(tmp_path / "m.ply", _verts(pts), faces)
    z = tmp_path / "a.zip"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.write(p, "scene/m.ply")
    with zipfile.ZipFile(z) as zf:
        m = read_ply_mesh("scene/m.ply", opener=lambda: zf.open("scene/m.ply"), where=f"{z}!scene/m.ply")
    np.testing.assert_array_equal(m.face_indices, np.concatenate(faces))


def test_header_only(tmp_path):
    pts, quads = grid(2, 2)
    p = write_ply(tmp_path / "h.ply", _verts(pts), quads, comments=["made by a test"])
    h = read_ply_header(p)
    assert h.element("vertex").count == 9 and h.element("face").count == 4
    assert h.comments == ["made by a test"] and h.format == "binary_little_endian"


# ----------------------------------------------------------------------------- bad input


def _good(tmp_path, **kw):
    pts, quads = grid(3, 2)
    return write_ply(tmp_path / "g.ply", _verts(pts), quads, **kw), len(pts), len(quads)


def _expect(path, pattern, **kw):
    with pytest.raises(InputError, match=pattern) as e:
        read_ply_mesh(path, **kw)
    assert str(path) in str(e.value)
    assert "\n" not in str(e.value), "errors are one line"
    return e.value


@pytest.mark.parametrize("cut", [10, 60, 5])  # inside the vertices, inside the faces, in the last face
def test_truncated_binary(tmp_path, cut):
    p, _, _ = _good(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - cut])
    _expect(p, "truncated")


def test_truncated_ascii(tmp_path):
    p, _, _ = _good(tmp_path, fmt="ascii")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 30])
    _expect(p, "truncated|cannot parse")


def test_truncated_header_and_not_a_ply(tmp_path):
    p = tmp_path / "t.ply"
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")
    _expect(p, "no 'end_header'")
    p.write_bytes(b"solid cube\nfacet normal 0 0 1\n")
    _expect(p, "not a PLY file")
    p.write_bytes(b"")
    _expect(p, "not a PLY file")
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float128 x\nend_header\n")
    _expect(p, "unknown property type")
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n"
                  b"property float y\nproperty float z\nend_header\n" + b"\0" * 24)
    _expect(p, "truncated")


def test_missing_file(tmp_path):
    _expect(tmp_path / "nope.ply", "file not found")


@pytest.mark.parametrize("ptype", ["uchar", "int", "list"])
def test_wrong_coordinate_type(tmp_path, ptype):
    pts = np.zeros((4, 3))
    p = tmp_path / "w.ply"
    if ptype == "list":
        p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nproperty float y\n"
                      b"property float z\nend_header\n1 0.5 0 0\n")
        _expect(p, "'x' is a list")
        return
    v = {"x": (ptype, pts[:, 0]), "y": ("float", pts[:, 1]), "z": ("float", pts[:, 2])}
    write_ply(p, v, [[0, 1, 2]])
    _expect(p, f"'x' is {ptype}; expected float or double")


def test_wrong_index_type_and_missing_properties(tmp_path):
    pts = np.zeros((4, 3), np.float32)
    p = write_ply(tmp_path / "f.ply", _verts(pts), [[0, 1, 2]], index_type="float")
    _expect(p, "vertex indices must be integers")
    p = write_ply(tmp_path / "n.ply", _verts(pts), [[0, 1, 2]], index_name="corners")
    _expect(p, "no 'vertex_indices' list")
    p = write_ply(tmp_path / "y.ply", {"x": ("float", pts[:, 0]), "z": ("float", pts[:, 2])})
    _expect(p, "no 'y' property")
    p = write_ply(tmp_path / "c.ply", _verts(pts), [[0, 1, 2]], face_props={"x": ("float", [1.0])})
    p.write_bytes(p.read_bytes().replace(b"property uchar red", b""))
    read_ply_mesh(p)  # a face scalar called x is fine


def test_colour_as_list_is_rejected(tmp_path):
    p = tmp_path / "c.ply"
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
                  b"property list uchar uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n0 0 0 1 5 6 7\n")
    _expect(p, "'red' is a list")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_nan_and_inf_coordinates(tmp_path, bad, fmt):
    pts, quads = grid(3, 2)
    pts[5, 1] = bad
    p = write_ply(tmp_path / "nan.ply", _verts(pts), quads, fmt=fmt)
    e = _expect(p, "vertex 5 has a NaN or infinite coordinate")
    assert "1 vertices affected" in e.problem


def test_nan_normals_are_zeroed_not_fatal(tmp_path):
    pts, quads = grid(2, 1)
    n = len(pts)
    nz = np.ones(n)
    nz[2] = np.nan
    p = write_ply(tmp_path / "nn.ply", _verts(pts, nx=("float", np.zeros(n)), ny=("float", np.zeros(n)), nz=("float", nz)), quads)
    m = read_ply_mesh(p)
    assert np.isfinite(m.normals).all() and m.normals[2, 2] == 0


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
@pytest.mark.parametrize("bad", [12, -1, 1 << 31])
def test_face_index_out_of_range(tmp_path, fmt, bad):
    pts, quads = grid(3, 2)  # 12 vertices
    faces = [list(q) for q in quads]
    faces[4][2] = bad
    index_type = "uint" if bad >= 1 << 31 else "int"
    p = write_ply(tmp_path / "oor.ply", _verts(pts), faces, fmt=fmt, index_type=index_type)
    e = _expect(p, "index out of range")
    assert "face 4 " in e.problem


def test_faces_with_too_few_corners(tmp_path):
    pts, _ = grid(2, 1)
    p = write_ply(tmp_path / "two.ply", _verts(pts), [[0, 1, 2], [0, 1]])
    _expect(p, "face 1 has 2 vertices")
    p = write_ply(tmp_path / "zero.ply", _verts(pts), [[], [0, 1, 2]])
    _expect(p, "face 0 has 0 vertices")


def test_empty_files(tmp_path):
    p = write_ply(tmp_path / "e.ply", {"x": ("float", []), "y": ("float", []), "z": ("float", [])}, [])
    _expect(p, "no vertices")
    pts, _ = grid(1, 1)
    p = write_ply(tmp_path / "nf.ply", _verts(pts), [])
    assert read_ply_mesh(p).n_faces == 0
    _expect(p, "no faces", faces="required")


def test_corrupt_list_length(tmp_path):
    pts, quads = grid(3, 2)
    p = write_ply(tmp_path / "c.ply", _verts(pts), quads)
    data = bytearray(p.read_bytes())
    hdr = data.index(b"end_header\n") + len(b"end_header\n")
    data[hdr + 12 * len(pts) + 17 * 2] = 250  # third face claims 250 corners
    p.write_bytes(bytes(data))
    _expect(p, "truncated")


def test_unsafe_header_lines(tmp_path):
    p = tmp_path / "h.ply"
    base = b"ply\nformat binary_little_endian 1.0\n"
    for body, pat in [
        (b"property float x\nend_header\n", "property before any element"),
        (b"element vertex -3\nend_header\n", "non-negative"),
        (b"element vertex 1\nproperty float x\nproperty float x\nend_header\n", "declared twice"),
        (b"element vertex 1\nproperty list float int v\nend_header\n", "not an integer type"),
        (b"element vertex 1\nbogus line\nend_header\n", "unknown keyword"),
    ]:
        p.write_bytes(base + body)
        _expect(p, pat)
    p.write_bytes(b"ply\nelement vertex 1\nproperty float x\nend_header\n")
    _expect(p, "no 'format' line")
    p.write_bytes(b"ply\nformat binary_middle_endian 1.0\nend_header\n")
    _expect(p, "unsupported format")


def test_mixed_coordinate_types_and_non_adjacent_fields(tmp_path):
    rng = np.random.default_rng(9)
    pts = rng.random((25, 3))
    v = {"x": ("double", pts[:, 0]), "q": ("uchar", np.arange(25)), "y": ("float", pts[:, 1]), "z": ("float", pts[:, 2])}
    p = write_ply(tmp_path / "mix.ply", v, [[0, 1, 2], [2, 3, 4]], index_type="ushort", count_type="ushort")
    m = read_ply_mesh(p)
    assert m.points.dtype == np.float64
    np.testing.assert_array_equal(m.points[:, 0], pts[:, 0])
    np.testing.assert_array_equal(m.points[:, 1:], pts[:, 1:].astype(np.float32))
    np.testing.assert_array_equal(m.face_indices, [0, 1, 2, 2, 3, 4])


# ----------------------------------------------------------------------------- files written by plyfile


_FORMATS = {"ascii": dict(text=True), "binary_little_endian": dict(byte_order="<"), "binary_big_endian": dict(byte_order=">")}


def _plyfile_write(path, fmt, elements):
    """Write ``elements`` [(name, {prop: values}, {list prop: (length type, item type)})] with plyfile."""
    out = []
    for name, cols, list_types in elements:
        n = len(next(iter(cols.values())))
        dt = [(k, "O") if k in list_types else (k, np.asarray(v).dtype.str) for k, v in cols.items()]
        arr = np.empty(n, dt)
        for k, v in cols.items():
            if k in list_types:
                for i, x in enumerate(v):
                    arr[k][i] = np.asarray(x, list_types[k][1])
            else:
                arr[k] = v
        out.append(plyfile.PlyElement.describe(arr, name, len_types={k: t[0] for k, t in list_types.items()},
                                               val_types={k: t[1] for k, t in list_types.items()}))
    plyfile.PlyData(out, **_FORMATS[fmt]).write(str(path))
    return path


def _plyfile_read(path):
    with warnings.catch_warnings():  # plyfile's loadtxt warns about every empty ASCII list
        warnings.simplefilter("ignore", UserWarning)
        return plyfile.PlyData.read(str(path))


def _read_everything(path):
    """Every property of every element through ``_ply``'s own reader (scalars and lists alike)."""
    def build(h):
        return {e.name: _ply._Request(columns=tuple(p.name for p in e.properties if not p.is_list),
                                      lists={p.name: p.dtype for p in e.properties if p.is_list}) for e in h.elements}
    return _ply._read_elements(str(path), lambda: open(path, "rb"), build)[1]


def _assert_same_as_plyfile(path):
    ref = _plyfile_read(path)
    ours = _read_everything(path)
    assert set(ours) == {e.name for e in ref.elements}
    for e in ref.elements:
        got = ours[e.name]
        assert got.count == e.count
        for p in e.properties:
            col = e.data[p.name]
            if isinstance(p, plyfile.PlyListProperty):
                counts, flat = got.lists[p.name]
                np.testing.assert_array_equal(counts, [len(x) for x in col], err_msg=f"{e.name}.{p.name}")
                want = np.concatenate([np.asarray(x) for x in col]) if len(col) else np.zeros(0)
                assert flat.dtype == want.dtype or len(want) == 0
                np.testing.assert_array_equal(flat, want, err_msg=f"{e.name}.{p.name}")
            else:
                assert got.columns[p.name].dtype == col.dtype.newbyteorder("=")
                np.testing.assert_array_equal(got.columns[p.name], col, err_msg=f"{e.name}.{p.name}")


def _scene_elements(rng, nv=80, nf=300, sizes=(3, 4, 5), texcoord_first=False, count_type="u1", empty_tex=False):
    pts = rng.standard_normal((nv, 3)).astype(np.float32) * 1e3
    vertex = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
              "nx": rng.random(nv).astype(np.float32), "ny": rng.random(nv).astype(np.float32),
              "nz": rng.random(nv).astype(np.float32),
              "red": rng.integers(0, 256, nv).astype(np.uint8), "green": rng.integers(0, 256, nv).astype(np.uint8),
              "blue": rng.integers(0, 256, nv).astype(np.uint8), "quality": rng.random(nv),
              "label": rng.integers(-5, 5, nv).astype(np.int16)}
    faces = [rng.integers(0, nv, rng.choice(sizes)) for _ in range(nf)]
    tex = [rng.random(2 * len(f)).astype(np.float32) for f in faces]
    if empty_tex:
        for i in range(0, nf, 3):
            tex[i] = np.zeros(0, np.float32)
    face = {"texcoord": tex, "vertex_indices": faces} if texcoord_first else {"vertex_indices": faces, "texcoord": tex}
    face["segment_id"] = np.arange(nf, dtype=np.int32) * 3 - 7
    face["material"] = rng.integers(0, 9, nf).astype(np.uint8)
    lists = {"vertex_indices": (count_type, "i4"), "texcoord": (count_type, "f4")}
    # An element scenic-usd does not read, between the two it does, with a list of its own.
    camera = {"id": np.arange(4, dtype=np.int32), "view": [rng.random(k) for k in (0, 3, 16, 1)], "fov": rng.random(4)}
    elements = [("vertex", vertex, {}), ("camera", camera, {"view": ("u1", "f8")}), ("face", face, lists)]
    return elements, pts, faces, face["segment_id"]


@oracle
@pytest.mark.parametrize("fmt", list(_FORMATS))
@pytest.mark.parametrize("variant", ["mixed", "triangles", "texcoord_first", "int_counts", "empty_texcoords"])
def test_plyfile_written_files_read_the_same(tmp_path, fmt, variant):
    rng = np.random.default_rng(abs(hash((fmt, variant))) % 2**32)
    kw = {"mixed": {}, "triangles": {"sizes": (3,)}, "texcoord_first": {"texcoord_first": True},
          "int_counts": {"count_type": "i4"}, "empty_texcoords": {"empty_tex": True}}[variant]
    elements, pts, faces, seg = _scene_elements(rng, **kw)
    p = _plyfile_write(tmp_path / "scene.ply", fmt, elements)
    _assert_same_as_plyfile(p)
    m = read_ply_mesh(p, vertex_props=("quality", "label"))
    ref = _plyfile_read(p)
    v = ref["vertex"]
    np.testing.assert_array_equal(m.points, pts)
    np.testing.assert_array_equal(m.normals, np.stack([v["nx"], v["ny"], v["nz"]], 1))
    np.testing.assert_allclose(m.colors, np.stack([v["red"], v["green"], v["blue"]], 1) / 255.0, rtol=1e-6)
    np.testing.assert_array_equal(m.vertex_props["quality"], v["quality"])
    np.testing.assert_array_equal(m.vertex_props["label"], v["label"])
    np.testing.assert_array_equal(m.face_counts, [len(f) for f in faces])
    np.testing.assert_array_equal(m.face_indices, np.concatenate(faces))
    # Against what plyfile reads back, not `seg`: plyfile (1.x) writes the scalars of big-endian
    # elements that have list properties in native (little-endian) order, and reads them back as
    # written; the file holds those bytes, so `_ply` must read what plyfile reads.
    np.testing.assert_array_equal(m.face_props["segment_id"], ref["face"]["segment_id"])
    if fmt != "binary_big_endian":
        np.testing.assert_array_equal(m.face_props["segment_id"], seg)
    assert m.face_indices.dtype == np.int32 and m.face_counts.dtype == np.int32


@oracle
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_plyfile_written_multi_list_faces_on_the_blocked_scan(tmp_path, fmt, monkeypatch):
    # Enough mixed faces for the vectorised (blocked) offset scan, and a fixed run before the switch.
    monkeypatch.setattr(_ply, "_BLOCKED_MIN_RECORDS", 64)
    monkeypatch.setattr(_ply, "_CHUNK_BYTES", 512)
    monkeypatch.setattr(_ply, "_GATHER_RECORDS", 100)
    rng = np.random.default_rng(21)
    elements, _, faces, _ = _scene_elements(rng, nf=5000, sizes=(3, 4, 4, 6))
    face = elements[2][1]
    for i in range(200):  # a long run of triangles first: the fixed-size path, then the switch
        face["vertex_indices"][i] = face["vertex_indices"][i][:3] if len(face["vertex_indices"][i]) >= 3 else np.array([0, 1, 2])
        face["texcoord"][i] = np.zeros(6, np.float32) + i
    p = _plyfile_write(tmp_path / "big.ply", fmt, elements)
    _assert_same_as_plyfile(p)


@oracle
def test_plyfile_ascii_point_cloud_and_vertex_only_scalars(tmp_path):
    rng = np.random.default_rng(4)
    n = 50
    v = {"x": rng.random(n), "y": rng.random(n), "z": rng.random(n),  # doubles
         "intensity": rng.integers(0, 65535, n).astype(np.uint16), "t": rng.random(n).astype(np.float32),
         "flag": rng.integers(-128, 127, n).astype(np.int8), "id": rng.integers(0, 2**32 - 1, n).astype(np.uint32)}
    p = _plyfile_write(tmp_path / "cloud.ply", "ascii", [("vertex", v, {})])
    _assert_same_as_plyfile(p)
    m = read_ply_mesh(p, vertex_props=("intensity", "id"))
    assert m.face_counts is None and m.points.dtype == np.float64
    np.testing.assert_array_equal(m.points, np.stack([v["x"], v["y"], v["z"]], 1))
    np.testing.assert_array_equal(m.vertex_props["id"], v["id"])


# ----------------------------------------------------------------------------- bad ASCII and multi-list files


def _ascii(tmp_path, body: str, face_extra: str = "") -> object:
    p = tmp_path / "bad.ply"
    p.write_bytes(("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                   "element face 2\nproperty list uchar int vertex_indices\n" + face_extra + "end_header\n" + body).encode())
    return p


VERTS = "0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize("body, extra, pattern", [
    (VERTS + "3 0 1 2\n3 0 1 2 9\n", "", "record 1 .*has 5 values; expected 4"),
    (VERTS + "3 0 1\n3 0 1 2\n", "", "record 0 .*ends before property 'vertex_indices'"),
    (VERTS + "3 0 1 2\n3 0 1\n", "", "truncated"),
    (VERTS + "3 0 1 2\n", "", "truncated"),
    ("0 0 0\n1 0 zero\n0 1 0\n3 0 1 2\n3 0 1 2\n", "", "line 2 .*'zero' is not a number"),
    (VERTS + "3 0 1 2\n3.5 0 1 2\n", "", "length of list 'vertex_indices': 3.5 is not a uint8"),
    (VERTS + "3 0 1 2\n300 0 1 2\n", "", "is not a uint8"),
    (VERTS + "3 0 1 2\n3 0 1.5 2\n", "", "list 'vertex_indices' item 4: 1.5 is not a int32"),
    (VERTS + "3 0 1 2 2 0.5 0.5\n3 0 1 2 1\n", "property list uchar float texcoord\n", "ends before property 'texcoord'|truncated"),
    (VERTS + "3 0 1 2 1 0.5\n3 0 1 2 0 7\n", "property list uchar float texcoord\n", "record 1 .*has 6 values; expected 5"),
    ("0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n3 0 1 2\n", "", "vertex 1 has a NaN"),
])
def test_bad_ascii_bodies(tmp_path, body, extra, pattern):
    _expect(_ascii(tmp_path, body, extra), pattern)


def test_ascii_tolerates_blank_lines_crlf_and_odd_spacing(tmp_path):
    p = _ascii(tmp_path, "0 0 0\r\n\n  1\t0 0  \r\n0 1 0\n3 0 1 2\n\n3 2 1 0")  # no final newline either
    m = read_ply_mesh(p)
    np.testing.assert_array_equal(m.face_indices, [0, 1, 2, 2, 1, 0])
    np.testing.assert_array_equal(m.points[1], [1, 0, 0])


def _multi_list_binary(tmp_path, count_type="uchar"):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    faces = [[0, 1, 2], [0, 1, 2, 3], [1, 2, 3], [0, 2, 3, 1]]
    hdr = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
           f"element face 4\nproperty list {count_type} int vertex_indices\nproperty list {count_type} float texcoord\nend_header\n")
    cdt = {"uchar": "<u1", "int": "<i4"}[count_type]
    body = pts.astype("<f4").tobytes()
    for f in faces:
        body += np.asarray(len(f), cdt).tobytes() + np.asarray(f, "<i4").tobytes()
        body += np.asarray(2 * len(f), cdt).tobytes() + np.zeros(2 * len(f), "<f4").tobytes()
    p = tmp_path / "ml.ply"
    p.write_bytes(hdr.encode() + body)
    return p, faces


@pytest.mark.parametrize("count_type", ["uchar", "int"])
@pytest.mark.parametrize("cut", [1, 9, 30])
def test_truncated_multi_list_binary(tmp_path, count_type, cut):
    p, faces = _multi_list_binary(tmp_path, count_type)
    np.testing.assert_array_equal(read_ply_mesh(p).face_indices, np.concatenate(faces))
    p.write_bytes(p.read_bytes()[:-cut])
    _expect(p, "truncated")


def test_negative_list_length_in_multi_list_binary(tmp_path):
    p, _ = _multi_list_binary(tmp_path, "int")
    data = bytearray(p.read_bytes())
    off = data.index(b"end_header\n") + 11 + 48 + (4 + 12) + (4 + 24)  # second face's vertex count
    data[off:off + 4] = np.asarray(-2, "<i4").tobytes()
    p.write_bytes(bytes(data))
    _expect(p, "negative length")
