"""Heightmap converter: formats, scales, watertight meshes, errors."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scenic_usd.converters.heightmap import (
    PFNN_HSCALE_M,
    PFNN_VSCALE_M,
    SCENIC_PATCH_HSCALE_M,
    HeightmapConverter,
    heightgrid_to_mesh,
    read_png_gray,
)
from scenic_usd.errors import InputError
from scenic_usd.scene.surface import SurfaceField

PFNN_MAP = Path("/work/shared/data/pfnn/heightmaps/hmap_001_smooth.txt")


def write_png(path: Path, img: np.ndarray, colour_type: int = 0) -> None:
    """Minimal PNG writer (grayscale 8/16-bit; rows use all five filter types in turn)."""
    img = np.asarray(img)
    h, w = img.shape[:2]
    depth = 16 if img.dtype == np.uint16 else 8
    if depth == 16:
        raw = img.astype(">u2").tobytes()
    else:
        raw = img.astype(np.uint8).tobytes()
    bpp = (depth // 8) * (1 if colour_type == 0 else 3)
    stride = w * bpp
    rows = np.frombuffer(raw, np.uint8).reshape(h, stride).astype(np.int32)
    out = bytearray()
    prior = np.zeros(stride, np.int32)
    for y in range(h):
        ft = y % 5
        cur = rows[y]
        left = np.concatenate([np.zeros(bpp, np.int32), cur[:-bpp]])
        ul = np.concatenate([np.zeros(bpp, np.int32), prior[:-bpp]])
        if ft == 0:
            f = cur
        elif ft == 1:
            f = cur - left
        elif ft == 2:
            f = cur - prior
        elif ft == 3:
            f = cur - (left + prior) // 2
        else:
            p = left + prior - ul
            pa, pb, pc = np.abs(p - left), np.abs(p - prior), np.abs(p - ul)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prior, ul))
            f = cur - pred
        out.append(ft)
        out += (f & 0xFF).astype(np.uint8).tobytes()
        prior = cur

    def chunk(tag, body):
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, 0)
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(out))) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)


def as_trimesh(data):
    (m,) = data.meshes
    assert (m.face_counts == 3).all()
    return trimesh.Trimesh(np.asarray(m.points, float), m.face_indices.reshape(-1, 3), process=False)


def convert(path, **cfg):
    conv = HeightmapConverter(HeightmapConverter.Config(**cfg))
    assert HeightmapConverter.detect(path)
    data = conv.read(path)
    data.check()
    return data, as_trimesh(data)


def test_heightgrid_mesh_watertight():
    h = np.random.default_rng(0).normal(size=(7, 9))
    v, f = heightgrid_to_mesh(h, 0.1, (1.0, 2.0), base_depth=0.3)
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert len(f) == 2 * 6 * 8 + 2 * 2 * (6 + 8) + 2 * (6 + 8)
    np.testing.assert_allclose(m.bounds, [[1.0, 2.0, h.min() - 0.3], [1.8, 2.6, h.max()]])
    # the volume is the grid's: flat grid → a box
    v, f = heightgrid_to_mesh(np.zeros((3, 4)), 0.5, (0, 0), base_depth=0.2)
    assert trimesh.Trimesh(v, f, process=False).volume == pytest.approx(1.5 * 1.0 * 0.2)
    with pytest.raises(ValueError):
        heightgrid_to_mesh(np.array([[0.0, np.nan], [0, 0]]), 1.0)
    with pytest.raises(ValueError):
        heightgrid_to_mesh(np.zeros((1, 5)), 1.0)


def test_npy_scales_and_orientation(tmp_path):
    g = np.zeros((5, 8))  # 5 rows, 8 columns
    g[0, 7] = 2.0  # first row, last column: the +X, +Y corner (image convention)
    p = tmp_path / "grid.npy"
    np.save(p, g)
    data, m = convert(p, hscale=0.1, vscale=0.5, base_depth=0.25)
    assert data.dataset == "heightmap" and data.format == "npy"
    assert m.is_watertight and m.volume > 0
    np.testing.assert_allclose(m.bounds, [[-0.35, -0.2, -0.25], [0.35, 0.2, 1.0]], atol=1e-6)
    top = m.vertices[np.argmax(m.vertices[:, 2])]
    np.testing.assert_allclose(top, [0.35, 0.2, 1.0], atol=1e-6)
    # defaults: 5 cm per pixel, 1 m per unit
    _, m2 = convert(p)
    np.testing.assert_allclose(m2.extents[:2], [0.35, 0.2], atol=1e-6)
    assert m2.bounds[1, 2] == pytest.approx(2.0)


def test_pfnn_text_defaults(tmp_path):
    g = np.array([[10.0, 20.0, 30.0], [10.0, 10.0, 10.0], [0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])  # 4 lines x 3
    p = tmp_path / "hmap_test.txt"
    p.write_text("\n".join(" ".join(f"{v:.6e}" for v in row) for row in g) + "\n")
    data, m = convert(p)
    assert data.format == "pfnn-txt"
    assert m.is_watertight
    # lines run along +X (4 samples), columns along -Y (3 samples); mean removed, 3 cm per unit
    np.testing.assert_allclose(m.extents[:2], [3 * PFNN_HSCALE_M, 2 * PFNN_HSCALE_M], atol=1e-6)
    zmax = m.bounds[1, 2]
    assert zmax == pytest.approx((30.0 - g.mean()) * PFNN_VSCALE_M, abs=1e-6)
    top = m.vertices[np.argmax(m.vertices[:, 2])]
    assert top[0] == pytest.approx(-1.5 * PFNN_HSCALE_M, abs=1e-6)  # line 0 → smallest x
    assert top[1] == pytest.approx(-1.0 * PFNN_HSCALE_M, abs=1e-6)  # last column → smallest y
    # explicit scales and no recentring
    _, m2 = convert(p, hscale=1.0, vscale=1.0, z_origin="none")
    np.testing.assert_allclose(m2.extents[:2], [3.0, 2.0])
    assert m2.bounds[1, 2] == pytest.approx(30.0)


def test_png16(tmp_path):
    rng = np.random.default_rng(3)
    img = rng.integers(0, 65535, size=(6, 9)).astype(np.uint16)
    p = tmp_path / "h16.png"
    write_png(p, img)
    np.testing.assert_array_equal(read_png_gray(p), img)
    data, m = convert(p, hscale=0.2, vscale=1e-4)
    assert data.format == "png16"
    assert m.is_watertight
    np.testing.assert_allclose(m.extents[:2], [8 * 0.2, 5 * 0.2], atol=1e-6)
    assert m.bounds[1, 2] == pytest.approx(img.max() * 1e-4, rel=1e-6)
    img8 = rng.integers(0, 255, size=(4, 4)).astype(np.uint8)
    write_png(tmp_path / "h8.png", img8)
    np.testing.assert_array_equal(read_png_gray(tmp_path / "h8.png"), img8)
    data8, _ = convert(tmp_path / "h8.png")
    assert data8.format == "png"


# What the pure-Python decoder that Pillow replaced returned for these images: exactly the arrays
# written (the former test_png16 asserted it; checked again against Pillow on 42 images, 1x1 to
# 40x33, 8 and 16 bit, every filter type, when it was removed).
OLD_DECODER_16 = np.array([[0, 1, 258, 65535, 32768],
                           [65534, 255, 256, 4660, 43981],
                           [7, 65280, 1000, 0, 65535],
                           [12345, 54321, 2, 3, 513],
                           [40000, 20000, 10000, 5000, 2500],
                           [1, 65535, 0, 65535, 1]], dtype=np.uint16)  # six rows: filters 0-4, then 0 again
OLD_DECODER_8 = np.array([[0, 1, 2, 255, 128],
                          [254, 127, 3, 200, 100],
                          [50, 25, 12, 6, 255],
                          [9, 99, 199, 249, 0],
                          [255, 0, 255, 0, 255]], dtype=np.uint8)


@pytest.mark.parametrize("expected", [OLD_DECODER_16, OLD_DECODER_8], ids=["16-bit", "8-bit"])
def test_png_decoding_matches_the_old_decoder(tmp_path, expected):
    p = tmp_path / "grey.png"
    write_png(p, expected)  # rows use the five PNG filter types in turn; 16-bit samples are big-endian
    got = read_png_gray(p)
    assert got.dtype == expected.dtype and got.shape == expected.shape
    np.testing.assert_array_equal(got, expected)
    data, m = convert(p, hscale=1.0, vscale=1.0)
    assert data.format == ("png16" if expected.dtype == np.uint16 else "png")
    assert m.bounds[1, 2] == pytest.approx(float(expected.max()))


def test_truncated_png_is_an_input_error(tmp_path):
    good, cut = tmp_path / "good.png", tmp_path / "cut.png"
    write_png(good, OLD_DECODER_16)
    cut.write_bytes(good.read_bytes()[:50])  # the header is intact, the image data is cut short
    assert HeightmapConverter.detect(cut)
    with pytest.raises(InputError, match="cannot decode PNG"):
        HeightmapConverter().read(cut)


def test_png16_written_by_pil(tmp_path):
    from PIL import Image

    img = (np.arange(12 * 10).reshape(12, 10) * 500).astype(np.uint16)
    p = tmp_path / "pil16.png"
    Image.fromarray(img).save(p)
    np.testing.assert_array_equal(read_png_gray(p), img)
    data, m = convert(p, hscale=0.1, vscale=0.001)
    assert data.format == "png16"
    assert m.bounds[1, 2] == pytest.approx(img.max() * 0.001, rel=1e-6)


def test_patches_npz(tmp_path):
    X = np.zeros((3, 128, 128), np.float32)
    X[2] = np.linspace(-10, 10, 128)[None, :]
    p = tmp_path / "patches.npz"
    np.savez(p, X=X, C=np.zeros((3, 4)))
    data, m = convert(p, patch_index=2)
    assert data.format == "scenic-patches"
    assert m.is_watertight
    np.testing.assert_allclose(m.extents[:2], [127 * SCENIC_PATCH_HSCALE_M] * 2, atol=1e-5)
    assert m.extents[0] == pytest.approx(5.36, abs=0.01)  # about 5.4 m
    assert m.bounds[1, 2] == pytest.approx(10 * PFNN_VSCALE_M, abs=1e-5)
    with pytest.raises(InputError, match="out of range"):
        HeightmapConverter(HeightmapConverter.Config(patch_index=3)).read(p)


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("words.txt", "1 2 3\n4 five 6\n", "line 2: 'five' is not a number"),
        ("ragged.txt", "1 2 3\n4 5\n", "ragged rows"),
        ("nan.txt", "1 2 3\n4 nan 6\n", "NaN"),
        ("inf.txt", "1 2 3\n4 inf 6\n", "NaN or infinite"),
        ("short.txt", "1 2 3\n", "at least 2 x 2"),
    ],
)
def test_bad_text(tmp_path, name, content, match):
    p = tmp_path / name
    p.write_text(content)
    with pytest.raises(InputError, match=match) as exc:
        HeightmapConverter().read(p)
    assert exc.value.where == str(p)


def test_bad_arrays(tmp_path):
    def fails(path, match, **cfg):
        with pytest.raises(InputError, match=match) as exc:
            HeightmapConverter(HeightmapConverter.Config(**cfg)).read(path)
        assert exc.value.where == str(path)

    p3 = tmp_path / "cube.npy"
    np.save(p3, np.zeros((2, 3, 4)))
    assert not HeightmapConverter.detect(p3)
    fails(p3, "2D array")
    pn = tmp_path / "nan.npy"
    np.save(pn, np.array([[0.0, np.nan], [1.0, 2.0]]))
    fails(pn, "NaN")
    pz = tmp_path / "noX.npz"
    np.savez(pz, Y=np.zeros((2, 4, 4)))
    assert not HeightmapConverter.detect(pz)
    fails(pz, "no key 'X'")
    pz2 = tmp_path / "flat.npz"
    np.savez(pz2, X=np.zeros((4, 4)))
    fails(pz2, r"\(N, rows, columns\)")
    pp = tmp_path / "patches.npz"
    np.savez(pp, X=np.zeros((2, 4, 4)))
    fails(pp, "out of range", patch_index=5)
    prgb = tmp_path / "rgb.png"
    write_png(prgb, np.zeros((3, 3, 3), np.uint8), colour_type=2)
    assert not HeightmapConverter.detect(prgb)
    fails(prgb, "grayscale")
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    fails(tmp_path / "broken.png", "PNG")
    ok = tmp_path / "ok.npy"
    np.save(ok, np.zeros((3, 3)))
    fails(ok, "hscale", hscale=-1.0)
    fails(ok, "vscale", vscale=float("nan"))
    fails(ok, "z_origin", z_origin="median")
    fails(ok, "base_depth", base_depth=0.0)
    obj = tmp_path / "ok.obj"
    obj.write_text("v 0 0 0\n")
    fails(obj, "not a heightmap")


def test_detect(tmp_path):
    (tmp_path / "notes.txt").write_text("hello world\n")
    assert not HeightmapConverter.detect(tmp_path / "notes.txt")
    (tmp_path / "g.txt").write_text("1 2 3\n3 4 5\n6 7 8\n")
    assert HeightmapConverter.detect(tmp_path / "g.txt")
    (tmp_path / "footsteps.txt").write_text("98 156\n210 270\n330 391 *\n")  # PFNN labels, not a map
    assert not HeightmapConverter.detect(tmp_path / "footsteps.txt")
    (tmp_path / "pairs.txt").write_text("98 156\n210 270\n330 391\n")
    assert not HeightmapConverter.detect(tmp_path / "pairs.txt")
    (tmp_path / "x.json").write_text("{}")
    assert not HeightmapConverter.detect(tmp_path / "x.json")
    assert not HeightmapConverter.detect(tmp_path)


@pytest.mark.skipif(not PFNN_MAP.exists(), reason="shared PFNN data not available")
def test_real_pfnn_heightmap():
    data, m = convert(PFNN_MAP)
    assert data.format == "pfnn-txt"
    raw = np.loadtxt(PFNN_MAP)
    assert raw.shape == (504, 302)
    # 504 lines along X, 302 columns along Y, 3.937 cm per pixel: about 19.8 m x 11.9 m
    np.testing.assert_allclose(m.extents[:2], [503 * PFNN_HSCALE_M, 301 * PFNN_HSCALE_M], rtol=1e-6)
    relief = (raw.max() - raw.min()) * PFNN_VSCALE_M
    assert relief == pytest.approx(7.3, abs=0.05)
    assert m.bounds[1, 2] == pytest.approx((raw.max() - raw.mean()) * PFNN_VSCALE_M, abs=1e-4)
    assert m.is_watertight
    sf = SurfaceField.from_triangles(m.vertices, m.faces, cell=0.05)
    # the sample at line 252, column 151 sits at x = 0.5 px, y = -0.5 px from the centre
    x = (252 - 251.5) * PFNN_HSCALE_M
    y = -(151 - 150.5) * PFNN_HSCALE_M
    h = sf.height_below(np.array([[x, y, 100.0]]))[0]
    assert h == pytest.approx((raw[252, 151] - raw.mean()) * PFNN_VSCALE_M, abs=0.03)
