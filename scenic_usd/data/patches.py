"""Terrain patch database: 128 x 128 height patches for terrain fitting (PFNN section 5, SCENIC A.2.1).

A patch is a (128, 128) float32 grid of heights in metres with its mean removed; pixel (i, j)
has its centre at x = (j - 63.5) * cell, y = (i - 63.5) * cell, cell = 5.4 m / 128 = 0.0421875 m
(SCENIC's patch size; PFNN's own 128 px x 3.937 cm would be 5.04 m).

Sources
-------
* **Heightmaps** (PFNN ``generate_patches.py``): for each map, random centre, random rotation
  (uniform 0..360 deg) and a random flip of one axis with probability 1/2 (PFNN flips each axis
  with probability 1/2 and rotates by -90..90 deg: the same set of orientations), crop 128 x 128,
  subtract the mean. PFNN draws ``H * W // 15**2`` tries per map, H and W the map's own pixels
  (PFNN sparsity 15): for ``hmap_001_smooth.txt`` (504 x 302 px at 3.937 cm) that is 676 tries
  (``pfnn_tries_per_map``). We sample the map **in metres** at our cell (bilinear, batched
  ``torch.nn.functional.grid_sample``, reflecting at the border like PFNN's shift/rotate), so slopes
  are not distorted, and we draw ``max(676, map_share * n_patches)`` patches (overlapping
  crops: the one map alone gives too few for a 20,000-patch base).
  Dropped (heightmap patches): PFNN's rule, any |height - mean| > 1.5 m (PFNN: 50 raw units x
  3 cm), and **too steep**: the 99th percentile over the patch of the slope between neighbouring
  pixels above ``max_slope_deg`` (default 75 deg). The map is steep: its per-pixel slopes have
  median 15.8 deg and 95th percentile 50.8 deg, and the per-patch 99th percentile has median
  66 deg, so a pure maximum (median 78 deg over patches, set by single-pixel cliffs) or a 60 deg
  limit would drop most patches. On ``hmap_001_smooth`` about 15 % of the draws fail the 1.5 m
  rule and about 10 % the slope rule. Rejected draws are replaced by new ones.
* **Procedural** (``converters/terrain.py``): stairs (up and down, several rises 0.10-0.22 m and
  runs 0.26-0.40 m, 3-8 steps), slopes (4-30 deg), random steps, boxes (0.08-0.6 m high) and
  rough ground, plus a little flat ground, each rasterised once at the patch cell
  (``Terrain.heightgrid``) and cropped like the maps (random centre on the terrain, random
  rotation and flip, mean removed). Profile terrains extend with ``mode="nearest"`` (the
  profile is extruded sideways and the end flats continue), so any crop is valid. These are not
  slope-filtered (stairs have vertical risers by design), only by the 1.5 m rule.

Storage: ``PatchDB.save`` writes an **uncompressed** ``.npz`` (``np.savez``) with ``heights``
(N, 128, 128) float32, ``source`` (N,) str tags (``hmap_001_smooth``, ``stairs``, ...),
``params`` (N, 5) float32 [terrain index, centre x (m), centre y (m), angle (deg), flip],
``terrains`` (M,) str (what the terrain index refers to), ``cell`` and ``meta`` (JSON str).
``PatchDB.load(path, mmap=True)`` memory-maps the ``heights`` member (workers share the page
cache). No pickles anywhere. Sampling is deterministic for a given seed.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError
from scenic_usd.io.atomic import savez_atomic

__all__ = ["PATCH_SIZE", "PATCH_CELL", "PatchDB", "crop_patches", "pfnn_tries_per_map", "load_heightmap",
           "procedural_terrains", "build_patch_db", "patch_slope_deg", "npz_memmap", "pixel_centres",
           "PFNN_MAX_ABS_HEIGHT", "DEFAULT_MAX_SLOPE_DEG", "PROCEDURAL_SHARES", "too_steep"]

PATCH_SIZE = 128
PATCH_CELL = 5.4 / 128  # 0.0421875 m
PFNN_SPARSITY = 15
PFNN_MAX_ABS_HEIGHT = 1.5  # m (PFNN: |P| > 50 raw units, vscale 3 cm)
DEFAULT_MAX_SLOPE_DEG = 75.0
SLOPE_PERCENTILE = 99.0
PROCEDURAL_SHARES = {"stairs": 0.35, "slope": 0.15, "steps": 0.15, "boxes": 0.15, "rough": 0.15, "flat": 0.05}


def pixel_centres(size: int = PATCH_SIZE, cell: float = PATCH_CELL) -> np.ndarray:
    """(size,) pixel-centre coordinates along one axis: (k - (size - 1) / 2) * cell."""
    return (np.arange(size) - (size - 1) / 2.0) * cell


def pfnn_tries_per_map(shape: tuple[int, int], sparsity: int = PFNN_SPARSITY) -> int:
    """PFNN ``generate_patches.py``: ``H * W // sparsity**2`` with H, W in the map's own pixels."""
    return int(shape[0]) * int(shape[1]) // (sparsity * sparsity)


# --------------------------------------------------------------------------- cropping


def crop_patches(grid: np.ndarray, grid_cell: float, origin: tuple[float, float], centres: np.ndarray,
                 angles_deg: np.ndarray, flips: np.ndarray, size: int = PATCH_SIZE, cell: float = PATCH_CELL,
                 mode: str = "reflect", chunk: int = 1024) -> np.ndarray:
    """Bilinear crops of ``grid`` (``grid[r, c]`` at (origin_x + c * grid_cell, origin_y + r * grid_cell)).

    Patch pixel (i, j) samples the grid at R(angle) @ (x_j, s * y_i) + centre, s = -1 when flipped.
    Returns (n, size, size) float32, mean NOT removed. Vectorised: one batched bilinear lookup
    per chunk of patches (``torch.nn.functional.grid_sample``, the equivalent of
    ``scipy.ndimage.map_coordinates(order=1)``, about 5x faster on CPU). Outside the grid:
    ``mode="reflect"`` mirrors it, ``"nearest"`` repeats the edge.
    """
    import torch

    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    n = len(centres)
    ang = np.radians(np.asarray(angles_deg, dtype=np.float64).reshape(n))
    flip = np.where(np.asarray(flips, dtype=bool).reshape(n), -1.0, 1.0)
    g = np.asarray(grid, dtype=np.float32)
    ny, nx = g.shape
    if ny < 2 or nx < 2:
        raise ValueError("grid must be at least 2 x 2")
    inp = torch.from_numpy(np.ascontiguousarray(g))[None, None]
    pad = {"reflect": "reflection", "nearest": "border"}[mode]
    # affine map from the patch's normalised pixel coords (align_corners: -1..1 over the pixel
    # centres) to the grid's: world = R(angle) diag(h, flip * h) (xo, yo) + centre, h = half width
    h = (size - 1) / 2.0 * cell
    sx, sy = 2.0 / ((nx - 1) * grid_cell), 2.0 / ((ny - 1) * grid_cell)
    c, s = np.cos(ang), np.sin(ang)
    theta = np.empty((n, 2, 3))
    theta[:, 0, 0], theta[:, 0, 1] = sx * c * h, -sx * s * h * flip
    theta[:, 1, 0], theta[:, 1, 1] = sy * s * h, sy * c * h * flip
    theta[:, 0, 2] = sx * (centres[:, 0] - origin[0]) - 1.0
    theta[:, 1, 2] = sy * (centres[:, 1] - origin[1]) - 1.0
    theta_t = torch.from_numpy(theta.astype(np.float32))
    out = np.empty((n, size, size), dtype=np.float32)
    with torch.no_grad():
        for a in range(0, n, chunk):
            b = min(n, a + chunk)
            gr = torch.nn.functional.affine_grid(theta_t[a:b], [b - a, 1, size, size], align_corners=True)
            res = torch.nn.functional.grid_sample(inp, gr.reshape(1, (b - a) * size, size, 2), mode="bilinear",
                                                  padding_mode=pad, align_corners=True)
            out[a:b] = res.reshape(b - a, size, size).numpy()
    return out


def _slopes(p: np.ndarray, cell: float) -> np.ndarray:
    gx = np.abs(np.diff(p, axis=2))[:, :-1, :]
    gy = np.abs(np.diff(p, axis=1))[:, :, :-1]
    return np.sqrt(gx * gx + gy * gy).reshape(len(p), -1) / np.float32(cell)


def patch_slope_deg(patches: np.ndarray, cell: float = PATCH_CELL, percentile: float = SLOPE_PERCENTILE) -> np.ndarray:
    """(n,) the ``percentile`` of the per-pixel slope (degrees, forward differences) of each patch."""
    g = _slopes(np.asarray(patches, dtype=np.float32), cell)
    q = np.percentile(g, percentile, axis=1) if percentile < 100 else g.max(axis=1)
    return np.degrees(np.arctan(q))


def too_steep(patches: np.ndarray, max_slope_deg: float, cell: float = PATCH_CELL,
              percentile: float = SLOPE_PERCENTILE) -> np.ndarray:
    """(n,) bool: ``patch_slope_deg(...) > max_slope_deg``, computed as "more than 1 - percentile/100
    of the pixels are steeper" (no sort)."""
    g = _slopes(np.asarray(patches, dtype=np.float32), cell)
    frac = (g > np.float32(math.tan(math.radians(max_slope_deg)))).mean(axis=1)
    return frac > (1.0 - percentile / 100.0) + 1e-9


# --------------------------------------------------------------------------- sources


@dataclass
class TerrainGrid:
    """A height grid to crop from: ``heights[r, c]`` at (origin_x + c * cell, origin_y + r * cell)."""

    tag: str
    name: str
    heights: np.ndarray
    cell: float
    origin: tuple[float, float]
    mode: str = "reflect"
    centre_box: tuple[float, float, float, float] | None = None  # x0, x1, y0, y1 for crop centres
    filter_slope: bool = False

    def extent(self) -> tuple[float, float, float, float]:
        ny, nx = self.heights.shape
        x0, y0 = self.origin
        return x0, x0 + (nx - 1) * self.cell, y0, y0 + (ny - 1) * self.cell


def load_heightmap(path: str | os.PathLike) -> TerrainGrid:
    """A PFNN text heightmap in metres (``converters.heightmap`` reading: PFNN hscale/vscale, mean removed)."""
    from scenic_usd.converters.heightmap import HeightmapConfig, grid_to_heightgrid, read_grid

    p = Path(path)
    if not p.is_file():
        raise InputError(p, "no such heightmap file")
    raw, fmt = read_grid(p, "pfnn-txt")
    hg = grid_to_heightgrid(raw, fmt, HeightmapConfig(), p)
    tg = TerrainGrid(p.name.split(".")[0], p.name, np.asarray(hg.heights, np.float64), float(hg.cell),
                     (float(hg.origin[0]), float(hg.origin[1])), mode="reflect", filter_slope=True)
    tg.raw_shape = tuple(raw.shape)  # type: ignore[attr-defined]
    return tg


def _terrain_grid(tag: str, terr, cell: float, mode: str, centre_box) -> TerrainGrid:
    """A procedural terrain rasterised at ``cell``, named by its kind and parameters (the
    database's cache key); ``centre_box`` (callable of the grid, or a tuple) bounds patch centres."""
    hg = terr.heightgrid(cell)
    box = centre_box(hg) if callable(centre_box) else centre_box
    return TerrainGrid(tag, f"{tag}:{json.dumps(terr.params, sort_keys=True, default=str)}",
                       np.asarray(hg.heights, np.float64), float(hg.cell), (float(hg.origin[0]), float(hg.origin[1])),
                       mode=mode, centre_box=box)


def _profile_grid(tag: str, terr, cell: float) -> TerrainGrid:
    """A profile (stairs, slope) along +X: patch centres anywhere along its length, at y = 0."""
    return _terrain_grid(tag, terr, cell, "nearest",
                         lambda hg: (hg.origin[0], hg.origin[0] + (hg.heights.shape[1] - 1) * hg.cell, 0.0, 0.0))


def _square_grid(tag: str, terr, cell: float, mode: str, m: float) -> TerrainGrid:
    """A square terrain whose patch centres stay within ``m`` of its middle."""
    return _terrain_grid(tag, terr, cell, mode, (-m, m, -m, m))


def procedural_terrains(seed: int = 0, cell: float = PATCH_CELL) -> list[TerrainGrid]:
    """The procedural terrain grids the database crops from (deterministic for a seed)."""
    from scenic_usd.converters import terrain as T

    rng = np.random.default_rng([seed, 7])
    r = PATCH_SIZE * cell / math.sqrt(2.0)  # half diagonal of a patch
    grids: list[TerrainGrid] = []
    for rise in (0.10, 0.14, 0.17, 0.20, 0.22):
        for run in (0.26, 0.32, 0.40):
            steps = int(rng.integers(3, 9))
            down = bool(rng.random() < 0.75)
            terr = T.stairs(rise=rise, run=run, steps=steps, width=1.0, landing=float(rng.uniform(0.8, 2.0)),
                            flat=1.5, down=down)
            grids.append(_profile_grid("stairs", terr, cell))
    for angle in (4.0, 8.0, 12.0, 16.0, 20.0, 25.0, 30.0):
        terr = T.slope(angle=angle, length=float(rng.uniform(2.0, 4.0)), width=1.0, landing=1.5, flat=1.5,
                       down=bool(rng.random() < 0.7))
        grids.append(_profile_grid("slope", terr, cell))
    for k in range(8):
        terr = T.steps(count=int(rng.integers(4, 10)), run=float(rng.uniform(0.4, 1.0)),
                       max_step=float(rng.uniform(0.12, 0.3)), min_step=0.05, width=1.0, flat=1.5,
                       seed=int(rng.integers(0, 2**31 - 1)))
        grids.append(_profile_grid("steps", terr, cell))
    ext = 12.0
    for k in range(8):
        terr = T.boxes(count=int(rng.integers(8, 22)), size=(0.3, 1.6), height=(0.08, 0.6), extent=(ext, ext),
                       clear_radius=0.0, rotate=True, seed=int(rng.integers(0, 2**31 - 1)))
        grids.append(_square_grid("boxes", terr, cell, "nearest", ext / 2 - r - cell))
    size = 14.0
    for k in range(8):
        terr = T.rough(amplitude=float(rng.uniform(0.03, 0.3)), scale=float(rng.uniform(0.25, 1.2)),
                       size=(size, size), cell=cell, seed=int(rng.integers(0, 2**31 - 1)))
        grids.append(_square_grid("rough", terr, cell, "reflect", size / 2 - r - cell))
    grids.append(TerrainGrid("flat", "flat", np.zeros((2, 2)), 1.0, (-0.5, -0.5), mode="nearest",
                             centre_box=(0.0, 0.0, 0.0, 0.0)))
    return grids


# --------------------------------------------------------------------------- database


@dataclass
class PatchDB:
    """N height patches (metres, mean removed) and where each came from."""

    heights: np.ndarray  # (N, S, S) float32
    source: np.ndarray  # (N,) str
    params: np.ndarray  # (N, 5) float32
    terrains: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    cell: float = PATCH_CELL
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.heights.shape[0])

    @property
    def size(self) -> int:
        return int(self.heights.shape[1])

    def subset(self, idx) -> "PatchDB":
        idx = np.asarray(idx)
        return PatchDB(np.ascontiguousarray(self.heights[idx]), self.source[idx], self.params[idx], self.terrains,
                       self.cell, dict(self.meta))

    def counts(self) -> dict[str, int]:
        tags, n = np.unique(self.source, return_counts=True)
        return {str(t): int(k) for t, k in zip(tags, n)}

    def save(self, path: str | os.PathLike) -> Path:
        """Uncompressed ``.npz`` (memory-mappable ``heights``), written atomically."""
        return savez_atomic(path, heights=np.ascontiguousarray(self.heights, dtype=np.float32),
                            source=np.asarray(self.source, dtype=str), params=np.asarray(self.params, dtype=np.float32),
                            terrains=np.asarray(self.terrains, dtype=str), cell=np.array(self.cell, dtype=np.float64),
                            meta=np.array(json.dumps(self.meta, sort_keys=True, default=str)))

    @classmethod
    def load(cls, path: str | os.PathLike, mmap: bool = True) -> "PatchDB":
        p = Path(path)
        if not p.is_file():
            raise InputError(p, "no such patch database")
        try:
            with np.load(p, allow_pickle=False) as z:
                if "heights" not in z.files:
                    raise InputError(p, "not a patch database (no 'heights' array)")
                rest = {k: z[k] for k in ("source", "params", "terrains", "cell", "meta")}
                heights = None if mmap else z["heights"]
        except (zipfile.BadZipFile, ValueError, OSError) as exc:
            raise InputError(p, f"unreadable patch database ({exc})") from None
        if heights is None:
            heights = npz_memmap(p, "heights")
            if heights is None:
                with np.load(p, allow_pickle=False) as z:
                    heights = z["heights"]
        return cls(heights, rest["source"].astype(str), rest["params"], rest["terrains"].astype(str),
                   float(rest["cell"]), json.loads(str(rest["meta"])))


def npz_memmap(path: str | os.PathLike, key: str) -> np.ndarray | None:
    """A read-only memmap of one member of an uncompressed ``.npz``; None if it is compressed."""
    with zipfile.ZipFile(path) as zf:
        try:
            info = zf.getinfo(key + ".npy")
        except KeyError:
            return None
        if info.compress_type != zipfile.ZIP_STORED:
            return None
        with open(path, "rb") as fh:
            fh.seek(info.header_offset)
            local = fh.read(30)
            name_len = int.from_bytes(local[26:28], "little")
            extra_len = int.from_bytes(local[28:30], "little")
            start = info.header_offset + 30 + name_len + extra_len
            fh.seek(start)
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                return None
            offset = fh.tell()
    if dtype.hasobject:
        return None
    return np.memmap(path, dtype=dtype, mode="r", shape=shape, offset=offset, order="F" if fortran else "C")


def _draw(tg: TerrainGrid, n: int, rng: np.random.Generator, cell: float, max_abs: float,
          max_slope: float | None, max_rounds: int = 50):
    """n accepted crops of one grid (rejection sampling, vectorised per round)."""
    keep_h, keep_p = [], []
    got, tries = 0, 0
    x0, x1, y0, y1 = tg.centre_box if tg.centre_box is not None else tg.extent()
    for _ in range(max_rounds):
        need = n - got
        if need <= 0:
            break
        m = max(16, int(need * 1.3) + 8)
        tries += m
        centres = np.stack([rng.uniform(x0, x1, m) if x1 > x0 else np.full(m, x0),
                            rng.uniform(y0, y1, m) if y1 > y0 else np.full(m, y0)], axis=1)
        angles = rng.uniform(0.0, 360.0, m)
        flips = rng.random(m) < 0.5
        P = crop_patches(tg.heights, tg.cell, tg.origin, centres, angles, flips, cell=cell, mode=tg.mode)
        P -= P.mean(axis=(1, 2), keepdims=True)
        ok = np.abs(P).max(axis=(1, 2)) <= max_abs
        if tg.filter_slope and max_slope is not None:
            ok &= ~too_steep(P, max_slope, cell)
        idx = np.flatnonzero(ok)[:need]
        keep_h.append(P[idx])
        keep_p.append(np.column_stack([centres[idx], angles[idx], flips[idx]]))
        got += len(idx)
    if got < n:
        raise ValueError(f"{tg.name}: only {got} of {n} patches pass the filters after {tries} draws")
    return np.concatenate(keep_h), np.concatenate(keep_p), tries


def build_patch_db(heightmaps=(), n_patches: int = 20000, map_share: float = 0.5, seed: int = 0,
                   max_slope_deg: float | None = DEFAULT_MAX_SLOPE_DEG, max_abs_height: float = PFNN_MAX_ABS_HEIGHT,
                   cell: float = PATCH_CELL, procedural: bool = True, progress: bool = False) -> PatchDB:
    """Sample the patch database (deterministic for ``seed``); see the module doc.

    heightmaps: PFNN text heightmap paths. ``map_share`` of ``n_patches`` comes from the maps
    (at least PFNN's ``H * W // 225`` per map), split by map area; the rest from
    ``procedural_terrains`` by ``PROCEDURAL_SHARES``, spread evenly over the terrains of a kind.
    """
    n_patches = int(n_patches)
    maps = [load_heightmap(p) for p in heightmaps]
    grids: list[TerrainGrid] = list(maps)
    counts: list[int] = []
    pfnn_tries = {tg.name: pfnn_tries_per_map(tg.raw_shape) for tg in maps}  # type: ignore[attr-defined]
    n_maps = 0
    if maps:
        area = np.array([tg.heights.size for tg in maps], dtype=np.float64)
        want = max(int(round(map_share * n_patches)), 0) if procedural else n_patches
        per = np.floor(want * area / area.sum()).astype(int)
        per = np.maximum(per, [pfnn_tries[tg.name] for tg in maps]) if want else per
        counts += [int(k) for k in per]
        n_maps = int(per.sum())
    if procedural:
        procs = procedural_terrains(seed, cell)
        rest = max(n_patches - n_maps, 0)
        by_tag: dict[str, list[TerrainGrid]] = {}
        for tg in procs:
            by_tag.setdefault(tg.tag, []).append(tg)
        tags = list(by_tag)
        share = np.array([PROCEDURAL_SHARES.get(t, 0.0) for t in tags])
        per_tag = np.floor(rest * share / share.sum()).astype(int)
        per_tag[np.argmax(share)] += rest - per_tag.sum()
        for t, k in zip(tags, per_tag):
            lst = by_tag[t]
            split = np.full(len(lst), k // len(lst))
            split[: k % len(lst)] += 1
            grids += lst
            counts += [int(v) for v in split]
    heights, source, params, names, info = [], [], [], [], {}
    it = zip(grids, counts)
    if progress:
        from tqdm import tqdm

        it = tqdm(list(it), desc="patches", unit="terrain")
    for ti, (tg, k) in enumerate(it):
        names.append(tg.name)
        if k <= 0:
            continue
        sub = np.random.default_rng([seed, ti])
        P, par, tries = _draw(tg, k, sub, cell, max_abs_height, max_slope_deg)
        heights.append(P)
        source += [tg.tag] * len(P)
        params.append(np.column_stack([np.full(len(P), ti), par]).astype(np.float32))
        d = info.setdefault(tg.tag, {"patches": 0, "tries": 0})
        d["patches"] += int(len(P))
        d["tries"] += int(tries)
    if not heights:
        raise ValueError("no patches: give heightmaps or enable procedural terrains")
    H = np.concatenate(heights).astype(np.float32)
    meta = {
        "cell": cell, "size": PATCH_SIZE, "seed": seed, "n_patches": int(len(H)), "map_share": map_share,
        "max_slope_deg": max_slope_deg, "slope_percentile": SLOPE_PERCENTILE, "max_abs_height_m": max_abs_height,
        "pfnn_tries_per_map": pfnn_tries,
        "map_shapes_px": {tg.name: list(tg.raw_shape) for tg in maps},  # type: ignore[attr-defined]
        "per_source": info, "heightmaps": [str(p) for p in heightmaps],
    }
    return PatchDB(H, np.array(source, dtype=str), np.concatenate(params), np.array(names, dtype=str), cell, meta)
