"""Heightmap converter: 2D height grids (PFNN text maps, .npy, grayscale PNG, SCENIC/PFNN patch
databases) → one watertight terrain mesh, in metres with Z up.

Scales and defaults (``HeightmapConverter.Config``; ``hscale`` = metres per pixel, ``vscale`` =
metres per unit value; ``None`` picks the format's default):

===================  ===================  ==============  ===========  ==========================
format (``format``)  file                 hscale (m/px)   vscale (m)   z origin ("auto")
===================  ===================  ==============  ===========  ==========================
``pfnn-txt``         ``*.txt`` PFNN maps  0.03937007874   0.03         subtract the map's mean
``scenic-patches``   ``*.npz`` with ``X`` 5.4 / 128       0.03         as stored (mean-free)
``npy``              ``*.npy`` 2D float   0.05            1.0          as stored
``png16`` / ``png``  grayscale PNG        0.05            0.001        as stored
===================  ===================  ==============  ===========  ==========================

Derivation of the PFNN numbers: PFNN (``demo/pfnn.cpp`` ``struct Heightmap`` and
``generate_database.py`` ``patchfunc``) samples a map with ``hscale = 3.937007874`` and
``vscale = 3.0``: a world position (x, z) maps to cell ``(x / hscale + rows/2, z / hscale +
cols/2)`` and the height is ``vscale * (value - mean)``. PFNN's world unit is the centimetre (it
multiplies CMU BVH lengths by 5.6444 = 2.54 / 0.45 to get cm), so one pixel is 3.937 cm =
0.03937 m and one unit of value is 3 cm = 0.03 m. ``hmap_001_smooth.txt`` (504 x 302) thus
covers 19.8 m x 11.9 m with 7.3 m of relief. The demo subtracts the map's mean height, and so do
we by default for PFNN text maps (``z_origin="mean"``).

Patches: PFNN's ``generate_patches.py`` stores 128 x 128 crops of those maps (mean subtracted)
as ``patches.npz`` key ``X`` (N, 128, 128); SCENIC turns one patch into about 5.4 m, hence
5.4 / 128 = 0.0421875 m per pixel (PFNN's own scale would give 5.04 m); values keep PFNN's
0.03 m per unit. ``patch_index`` picks the patch (default 0).

Axes: PFNN's line index is its world X and its column index its world Z (Y up). With the usual
Y-up → Z-up change (x, y, z) → (x, -z, y), lines run along +X and columns along -Y, so PFNN maps
and patches line up with PFNN motions converted the same way. ``.npy`` and PNG grids use the
image convention: columns run along +X and row 0 is the +Y edge (the picture seen from above).
The grid is centred on the origin in x and y (PFNN centres on ``rows // 2``: at most half a
pixel, 2 cm, different).

Mesh: ``heightgrid_to_mesh`` puts one vertex per sample (2 triangles per grid square on top),
a flat base ``base_depth`` metres below the lowest sample, and side walls stitched to both, so
the mesh is closed and consistently wound (outward normals).
"""

from __future__ import annotations

import math
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenic_usd.converters.base import Converter, ConverterConfig, MeshPart, SceneData
from scenic_usd.errors import InputError

PFNN_HSCALE_M = 3.937007874 / 100.0  # 3.937 cm per pixel
PFNN_VSCALE_M = 3.0 / 100.0  # 3 cm per unit
SCENIC_PATCH_HSCALE_M = 5.4 / 128.0  # a 128-px patch is about 5.4 m in SCENIC

# format -> (hscale m/px, vscale m/unit, z origin for "auto")
FORMAT_DEFAULTS: dict[str, tuple[float, float, str]] = {
    "pfnn-txt": (PFNN_HSCALE_M, PFNN_VSCALE_M, "mean"),
    "scenic-patches": (SCENIC_PATCH_HSCALE_M, PFNN_VSCALE_M, "none"),
    "npy": (0.05, 1.0, "none"),
    "png16": (0.05, 0.001, "none"),
    "png": (0.05, 0.001, "none"),
}
Z_ORIGINS = ("auto", "none", "mean", "min")
SUFFIX_FORMATS = {".txt": "pfnn-txt", ".npy": "npy", ".png": "png", ".npz": "scenic-patches"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass
class Heightgrid:
    """Heights sampled on a regular grid: ``heights[j, i]`` is the surface height at
    ``(origin[0] + i * cell, origin[1] + j * cell)`` (rows are y, columns are x), metres."""

    heights: np.ndarray  # (ny, nx) float
    cell: float
    origin: tuple[float, float] = (0.0, 0.0)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.heights.shape)

    @property
    def size(self) -> tuple[float, float]:
        """(x, y) extent in metres, from the first to the last sample."""
        ny, nx = self.heights.shape
        return ((nx - 1) * self.cell, (ny - 1) * self.cell)

    def centred(self) -> "Heightgrid":
        """The same grid moved so that its centre is at x = y = 0."""
        sx, sy = self.size
        return Heightgrid(self.heights, self.cell, (-sx / 2, -sy / 2))

    def to_mesh(self, base_depth: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        return heightgrid_to_mesh(self.heights, self.cell, self.origin, base_depth)


def heightgrid_to_mesh(heights, cell: float, origin=(0.0, 0.0), base_depth: float = 0.5):
    """Watertight mesh of a height grid: (vertices (V, 3) float64, faces (F, 3) int64).

    Top: one vertex per sample at ``origin + (i, j) * cell``, two triangles per grid square;
    base: a flat fan ``base_depth`` below the lowest sample; walls: two triangles per boundary
    segment between the top's rim and the base's rim. Outward-facing, consistently wound.
    """
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
        raise ValueError(f"heights must be a 2D grid of at least 2 x 2 samples, got shape {h.shape}")
    if not np.isfinite(h).all():
        raise ValueError("heights contain NaN or infinite values")
    cell = float(cell)
    base_depth = float(base_depth)
    if not (cell > 0 and math.isfinite(cell)):
        raise ValueError(f"cell must be positive, got {cell}")
    if not (base_depth > 0 and math.isfinite(base_depth)):
        raise ValueError(f"base_depth must be positive, got {base_depth}")
    ny, nx = h.shape
    ox, oy = float(origin[0]), float(origin[1])
    xs = ox + np.arange(nx) * cell
    ys = oy + np.arange(ny) * cell
    gx, gy = np.meshgrid(xs, ys)
    top = np.stack([gx.ravel(), gy.ravel(), h.ravel()], axis=1)
    idx = np.arange(ny * nx, dtype=np.int64).reshape(ny, nx)
    a = idx[:-1, :-1].ravel()
    b = idx[:-1, 1:].ravel()
    c = idx[1:, :-1].ravel()
    d = idx[1:, 1:].ravel()
    top_faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    # rim, counter-clockwise seen from above
    rim = np.concatenate([idx[0, :-1], idx[:-1, -1], idx[-1, :0:-1], idx[:0:-1, 0]])
    P = len(rim)
    zb = float(h.min()) - base_depth
    base = top[rim].copy()
    base[:, 2] = zb
    centre = np.array([[ox + (nx - 1) * cell / 2, oy + (ny - 1) * cell / 2, zb]])
    n_top = len(top)
    bi = n_top + np.arange(P, dtype=np.int64)
    ci = n_top + P
    t0, t1 = rim, np.roll(rim, -1)
    b0, b1 = bi, np.roll(bi, -1)
    walls = np.concatenate([np.stack([t0, b0, b1], 1), np.stack([t0, b1, t1], 1)])
    fan = np.stack([np.full(P, ci, dtype=np.int64), b1, b0], 1)
    vertices = np.concatenate([top, base, centre])
    faces = np.concatenate([top_faces, walls, fan])
    return vertices, faces


@dataclass
class HeightmapConfig(ConverterConfig):
    """Options of the heightmap converter (see the module docstring for per-format defaults)."""

    hscale: float | None = None  # metres per pixel (None: the format's default)
    vscale: float | None = None  # metres per unit of value (None: the format's default)
    base_depth: float = 0.5  # metres from the lowest sample down to the flat base
    patch_index: int = 0  # which patch of a patches.npz
    z_origin: str = "auto"  # "auto" (format default), "none", "mean" (subtract mean), "min" (lowest at 0)


class HeightmapConverter(Converter):
    name = "heightmap"
    description = "height grids: PFNN .txt maps, .npy arrays, grayscale (16-bit) PNG, patches.npz (key X)"
    priority = 30
    Config = HeightmapConfig

    @classmethod
    def recognises(cls, source: Path) -> bool:
        source = Path(source)
        if not source.is_file():
            return False
        try:
            return _format_of(source) is not None
        except (OSError, ValueError):
            return False

    def load(self, source: Path) -> SceneData:
        source = Path(source)
        if not source.is_file():
            raise InputError(source, "not a file")
        fmt = SUFFIX_FORMATS.get(source.suffix.lower())
        if fmt is None:
            raise InputError(source, "not a heightmap (.txt grid, 2D .npy, grayscale PNG or .npz with key X)")
        cfg: HeightmapConfig = self.config  # type: ignore[assignment]
        grid, fmt = read_grid(source, fmt, patch_index=cfg.patch_index)
        hg = grid_to_heightgrid(grid, fmt, cfg, source)
        try:
            v, f = hg.to_mesh(cfg.base_depth)
        except ValueError as exc:
            raise InputError(source, str(exc)) from None
        mesh = MeshPart(
            name="terrain",
            points=v.astype(np.float32),
            face_counts=np.full(len(f), 3, dtype=np.int32),
            face_indices=f.reshape(-1).astype(np.int32),
            labels={"class": ["terrain"]},
            walkable=True,
        )
        return SceneData(
            dataset="heightmap",
            format=fmt,
            source_file=str(source),
            meters_per_unit=1.0,
            up=(0.0, 0.0, 1.0),
            meshes=[mesh],
        )


def grid_to_heightgrid(grid: np.ndarray, fmt: str, cfg: HeightmapConfig, source) -> Heightgrid:
    """Raw 2D grid (as stored) → centred ``Heightgrid`` in metres (axes as in the module doc)."""
    hs_def, vs_def, z_def = FORMAT_DEFAULTS[fmt]
    hscale = hs_def if cfg.hscale is None else float(cfg.hscale)
    vscale = vs_def if cfg.vscale is None else float(cfg.vscale)
    if not (hscale > 0 and math.isfinite(hscale)):
        raise InputError(source, f"hscale must be a positive number of metres per pixel, got {cfg.hscale!r}")
    if not (vscale > 0 and math.isfinite(vscale)):
        raise InputError(source, f"vscale must be a positive number of metres per unit, got {cfg.vscale!r}")
    if cfg.z_origin not in Z_ORIGINS:
        raise InputError(source, f"z_origin must be one of {', '.join(Z_ORIGINS)}, got {cfg.z_origin!r}")
    if not (float(cfg.base_depth) > 0 and math.isfinite(float(cfg.base_depth))):
        raise InputError(source, f"base_depth must be a positive number of metres, got {cfg.base_depth!r}")
    g = np.asarray(grid, dtype=np.float64)
    if g.ndim != 2:
        raise InputError(source, f"expected a 2D height grid, got shape {g.shape}")
    if g.shape[0] < 2 or g.shape[1] < 2:
        raise InputError(source, f"height grid must be at least 2 x 2, got {g.shape[0]} x {g.shape[1]}")
    if not np.isfinite(g).all():
        raise InputError(source, "height grid contains NaN or infinite values")
    zo = z_def if cfg.z_origin == "auto" else cfg.z_origin
    if zo == "mean":
        g = g - g.mean()
    elif zo == "min":
        g = g - g.min()
    if fmt in ("pfnn-txt", "scenic-patches"):
        h = g.T[::-1]  # lines → +X, columns → -Y
    else:
        h = g[::-1]  # columns → +X, row 0 → +Y edge
    return Heightgrid(np.ascontiguousarray(h * vscale), hscale).centred()


def read_grid(source: Path, fmt: str, patch_index: int = 0) -> tuple[np.ndarray, str]:
    """The raw 2D grid of ``source`` as stored, and its (possibly refined) format name."""
    if fmt == "pfnn-txt":
        return _read_text_grid(source), fmt
    if fmt == "npy":
        return _read_npy(source), fmt
    if fmt == "png":
        img = read_png_gray(source)
        return img, ("png16" if img.dtype == np.uint16 else "png")
    if fmt == "scenic-patches":
        return _read_patches(source, patch_index), fmt
    raise InputError(source, f"unknown heightmap format {fmt!r}")


# ---------------------------------------------------------------------- detection


def _format_of(source: Path) -> str | None:
    suffix = source.suffix.lower()
    if suffix == ".txt":
        return "pfnn-txt" if _looks_like_text_grid(source) else None
    if suffix == ".npy":
        try:
            a = np.load(source, mmap_mode="r", allow_pickle=False)
        except Exception:
            return None
        return "npy" if getattr(a, "ndim", 0) == 2 else None
    if suffix == ".png":
        info = _png_header(source)
        return "png" if info is not None and info[2] == 0 else None
    if suffix == ".npz":
        try:
            with zipfile.ZipFile(source) as z:
                return "scenic-patches" if "X.npy" in z.namelist() else None
        except (zipfile.BadZipFile, OSError):
            return None
    return None


def _looks_like_text_grid(source: Path) -> bool:
    """At least 3 rows of at least 3 numbers each, all rows the same length (first 64 KiB)."""
    with open(source, "rb") as fh:
        head = fh.read(1 << 16)
        complete = len(fh.read(1)) == 0
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        return False
    lines = text.splitlines()
    if not complete and lines:
        lines = lines[:-1]  # the last line may be cut by the read
    rows = [line.split() for line in lines if line.strip()]
    if not rows or len(rows[0]) < 3 or (complete and len(rows) < 3):
        return False
    if any(len(r) != len(rows[0]) for r in rows):
        return False
    try:
        [float(t) for r in rows[:3] for t in r]
    except ValueError:
        return False
    return True


# ---------------------------------------------------------------------- readers


def _read_text_grid(source: Path) -> np.ndarray:
    try:
        text = Path(source).read_text(encoding="ascii")
    except UnicodeDecodeError:
        raise InputError(source, "not a plain-text height grid (non-ASCII bytes)") from None
    rows = [line.split() for line in text.splitlines()]
    numbered = [(i + 1, r) for i, r in enumerate(rows) if r]
    if not numbered:
        raise InputError(source, "empty height grid")
    width = len(numbered[0][1])
    for lineno, r in numbered:
        if len(r) != width:
            first = numbered[0][0]
            raise InputError(source, f"ragged rows: line {lineno} has {len(r)} values, line {first} has {width}")
    flat = [t for _, r in numbered for t in r]
    try:
        a = np.array(flat, dtype=np.float64)
    except ValueError:
        for lineno, r in numbered:
            for t in r:
                try:
                    float(t)
                except ValueError:
                    raise InputError(source, f"line {lineno}: {t!r} is not a number") from None
        raise InputError(source, "non-numeric values") from None
    a = a.reshape(len(numbered), width)
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(source, f"line {numbered[bad[0]][0]}: NaN or infinite value")
    return a


def _read_npy(source: Path) -> np.ndarray:
    try:
        a = np.load(source, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise InputError(source, f"cannot read .npy: {exc}") from None
    if not isinstance(a, np.ndarray) or a.dtype.kind not in "fiub":
        raise InputError(source, f"expected a numeric array, got dtype {getattr(a, 'dtype', type(a))}")
    if a.ndim != 2:
        raise InputError(source, f"expected a 2D array, got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise InputError(source, "array contains NaN or infinite values")
    return a


def _read_patches(source: Path, index: int) -> np.ndarray:
    try:
        with np.load(source, allow_pickle=False) as z:
            if "X" not in z.files:
                raise InputError(source, f"no key 'X' in the patch database (keys: {', '.join(z.files) or 'none'})")
            X = z["X"]
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise InputError(source, f"cannot read .npz: {exc}") from None
    if X.ndim != 3:
        raise InputError(source, f"'X' must be (N, rows, columns), got shape {X.shape}")
    if X.dtype.kind not in "fiu":
        raise InputError(source, f"'X' must be numeric, got dtype {X.dtype}")
    n = X.shape[0]
    if not (-n <= int(index) < n) or n == 0:
        raise InputError(source, f"patch_index {index} out of range: the database has {n} patches")
    p = np.asarray(X[int(index)], dtype=np.float64)
    if not np.isfinite(p).all():
        raise InputError(source, f"patch {index} contains NaN or infinite values")
    return p


def _png_header(source: Path):
    """(width, height, colour type, bit depth, interlace) from the IHDR chunk, or None."""
    with open(source, "rb") as fh:
        head = fh.read(33)
    if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    w, h, depth, ctype, _comp, _filt, interlace = struct.unpack(">IIBBBBB", head[16:29])
    return w, h, ctype, depth, interlace


def read_png_gray(source: Path) -> np.ndarray:
    """A grayscale PNG as a 2D array: uint16 for 16-bit images, uint8 for 8-bit ones (Pillow decodes it)."""
    from PIL import Image

    info = _png_header(source)
    if info is None:
        raise InputError(source, "not a PNG file")
    if info[2] != 0:
        raise InputError(source, f"expected a grayscale PNG (colour type 0), got colour type {info[2]}")
    try:
        with Image.open(source) as im:
            a = np.array(im)
    except Exception as exc:  # Pillow raises many types for broken files
        raise InputError(source, f"cannot decode PNG: {exc}") from None
    if a.ndim != 2:
        raise InputError(source, f"expected a single-channel PNG, got shape {a.shape}")
    # Pillow's mode for 16-bit grey has been "I" (int32) and is now "I;16": fix the dtype either way.
    if info[3] == 16:
        a = a.astype(np.uint16)
    elif info[3] == 8:
        a = a.astype(np.uint8)
    return a
