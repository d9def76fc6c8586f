"""The walkable-surface field: a multi-layer heightfield raster of the upward-facing surfaces.

USD-free and numpy-only. Internal convention: metres, Z up.

Layout
------
A regular grid in x, y with square cells of ``cell`` metres (default 5 cm). ``origin`` is the
(x, y) of the **centre** of cell (row 0, column 0), so cell (j, i) is centred at
``origin + (i, j) * cell`` and covers ``± cell / 2`` around it; ``shape`` is (ny, nx) (rows are y).
Every cell stores up to ``L`` heights of upward-facing surfaces, sorted ascending, NaN where the
cell has fewer layers (``heights`` has shape (ny, nx, L), float32). ``L`` is the largest layer
count found in the data, capped at ``max_layers`` (8); when a cell has more, the lowest ones are
kept (the floor matters more than what is stacked on it).

A field built from a mesh also records the downward-facing surfaces ("ceilings": undersides of
tables, slabs and the base of terrain solids) the same way, which lets ``penetration_depth`` and
``is_inside_solid`` tell "inside a solid" from "in the free space under an overhang". Ceilings
are optional: the baked USD attributes hold only ``heights``, and fields from point clouds
(no normals) have none; the methods then fall back to the approximations documented on them.

Building
--------
``from_triangles``: vertical ray casting done by rasterising each triangle onto the cell
centres it covers: each face is cut by the rows of cell centres in its y range, each
(face, row) pair gives the exact x interval of the face on that row (edges included, so meshes
have no cracks), and every cell centre in it gets the z of the face's plane. Faces whose box
holds at most 2 x 2 cell centres (most faces of a dense mesh) skip the rows: each centre is
tested against the three edge lines, and only centres within 1e-6 cells of an edge line go
through the scan, so the result is the scan's. Vectorised over chunks of 32 768 faces, (face,
row) pairs or candidate cells, so work and memory follow the rows and covered cells (long
slivers cost no more than their area) and the extra memory is a few MB plus 8 bytes per hit
(1M triangles at 5 cm: ~0.15 s, ~10 MB). A face counts as support when its unit
normal has z > ``min_up_normal`` (default cos 60° = 0.5, i.e. slopes up to 60°); as a ceiling
when z < -``min_up_normal``. Winding decides which side is up (``two_sided=True`` treats every
face as both). Hits of one cell closer than ``merge_tol`` (default 5 cm, chained) merge into one
layer that keeps the highest hit (for ceilings: the lowest). A field always has at least one
(possibly all-NaN) layer.

``from_points``: per cell, the z values are split into clusters wherever consecutive sorted z
differ by more than ``layer_gap`` (15 cm). A cluster's height is the median of its points within
``top_band`` (6 cm) of its top: the top of the cluster, robust to scan noise (a floor with 1-2 cm
noise gives a clean layer, not its noisiest point). Cells with no points that lie in gaps of the
occupied area narrower than about ``2 * fill_holes`` cells (a morphological closing with a disk
of radius ``fill_holes``) copy the layers of the nearest occupied cell; the outer boundary of
the scan does not grow.

Querying
--------
Every query picks a layer in the cell nearest to (x, y) and then interpolates bilinearly between
the four surrounding cell centres, using in each neighbour the layer closest to the chosen height
and only when it is within ``blend_tol`` (``cell * tan 60°``, 8.7 cm at 5 cm cells) of it;
farther neighbours (a riser, a wall, another storey) are left out and the weights renormalised.
Slopes are smooth and step edges stay crisp at the cell boundary. Points outside the grid, or
whose nearest cell has no suitable layer, give NaN.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from scenic_usd.errors import InputError

DEFAULT_CELL = 0.05
MIN_UP_NORMAL = 0.5  # cos 60°: faces up to 60° from horizontal support the character
MERGE_TOL = 0.05  # hits of one cell closer than this are one layer
MAX_LAYERS = 8
LAYER_GAP = 0.15  # point clouds: a z gap larger than this separates two layers
TOP_BAND = 0.06  # point clouds: a layer's height is the median of its top TOP_BAND metres
QUERY_TOL = 0.02  # height_below accepts surfaces up to this far above the query z
MAX_CELLS = 64_000_000  # refuse grids above this many cells (x 4 bytes x layers)
EGO_STEP_UP = 1.0  # ego_heights looks for surfaces at or below ref_height + this
EGO_FILL = -1.0  # ego_heights value for "no surface" (hole / off the field) and its floor
_FCHUNK = 1 << 15  # faces, (face, row) pairs and candidate cells per rasterisation chunk
_NEXT = [1, 2, 0]  # rasterisation: edge k of a face runs from vertex k to vertex _NEXT[k]
_QCHUNK = 1 << 18  # query points per chunk
_WHERE = "surface field"


class SurfaceField:
    """Multi-layer heightfield of upward-facing surfaces (see the module docstring)."""

    def __init__(self, origin, cell: float, heights: np.ndarray, ceilings: np.ndarray | None = None):
        origin = np.asarray(origin, dtype=np.float64).reshape(-1)
        if origin.shape != (2,) or not np.isfinite(origin).all():
            raise InputError(_WHERE, f"origin must be 2 finite numbers, got {origin.tolist()!r}")
        cell = float(cell)
        if not (cell > 0 and math.isfinite(cell)):
            raise InputError(_WHERE, f"cell size must be a positive number of metres, got {cell!r}")
        heights = _as_layers(heights, "heights")
        if ceilings is not None:
            ceilings = _as_layers(ceilings, "ceilings")
            if ceilings.shape[:2] != heights.shape[:2]:
                raise InputError(_WHERE, f"ceilings shape {ceilings.shape[:2]} != heights shape {heights.shape[:2]}")
        self.origin = origin
        self.cell = cell
        self.heights = heights
        self.ceilings = ceilings
        ncell = heights.shape[0] * heights.shape[1]
        self._flat = heights.reshape(ncell, heights.shape[2])
        self._cflat = None if ceilings is None else ceilings.reshape(ncell, ceilings.shape[2])

    # ------------------------------------------------------------------ properties
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx): rows are y, columns are x."""
        return (int(self.heights.shape[0]), int(self.heights.shape[1]))

    @property
    def num_layers(self) -> int:
        return int(self.heights.shape[2])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the area the cells cover, in metres."""
        ny, nx = self.shape
        h = self.cell / 2
        ox, oy = self.origin
        x1 = ox + (nx - 1) * self.cell + h
        y1 = oy + (ny - 1) * self.cell + h
        return (float(ox - h), float(oy - h), float(x1), float(y1))

    @property
    def blend_tol(self) -> float:
        """Neighbours whose layer differs by more than this are not interpolated with."""
        return self.cell * math.tan(math.radians(60.0))

    def layer_counts(self) -> np.ndarray:
        """(ny, nx) int: number of layers in each cell."""
        return np.isfinite(self.heights).sum(axis=2)

    def top(self) -> np.ndarray:
        """(ny, nx) float32: the highest layer of each cell (NaN where empty)."""
        c = self.layer_counts()
        idx = np.maximum(c - 1, 0)[..., None]
        t = np.take_along_axis(self.heights, idx, axis=2)[..., 0]
        return np.where(c > 0, t, np.nan).astype(np.float32)

    def __repr__(self) -> str:
        ny, nx = self.shape
        b = ", ".join(f"{v:.3f}" for v in self.bounds)
        return f"SurfaceField({nx} x {ny} cells of {self.cell:g} m, {self.num_layers} layers, bounds=({b}))"

    # ------------------------------------------------------------------ serialisation
    def to_arrays(self) -> dict:
        """Plain numpy arrays and scalars for baking: origin (2,) float64 (centre of cell 0, 0),
        cell (float, metres), heights (ny, nx, L) float32; plus ceilings (ny, nx, Lc) when known."""
        d = {"origin": self.origin.copy(), "cell": float(self.cell), "heights": self.heights.copy()}
        if self.ceilings is not None:
            d["ceilings"] = self.ceilings.copy()
        return d

    @classmethod
    def from_arrays(cls, d: dict) -> "SurfaceField":
        """Inverse of ``to_arrays`` (``ceilings`` optional; (ny, nx) heights mean one layer)."""
        for k in ("origin", "cell", "heights"):
            if k not in d:
                raise InputError(_WHERE, f"missing '{k}'")
        return cls(d["origin"], d["cell"], d["heights"], d.get("ceilings"))

    # ------------------------------------------------------------------ building
    @classmethod
    def from_triangles(
        cls,
        vertices: np.ndarray,
        faces: np.ndarray,
        cell: float = DEFAULT_CELL,
        min_up_normal: float = MIN_UP_NORMAL,
        merge_tol: float = MERGE_TOL,
        max_layers: int = MAX_LAYERS,
        two_sided: bool = False,
        ceilings: bool = True,
        max_cells: int = MAX_CELLS,
    ) -> "SurfaceField":
        """Rasterise a triangle mesh (V, 3) / (F, 3) into a field (see the module docstring)."""
        cell = _check_cell(cell)
        v = np.asarray(vertices)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise InputError(_WHERE, f"vertices must be a non-empty (V, 3) array, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InputError(_WHERE, f"faces must be a non-empty (F, 3) array, got shape {f.shape}")
        if not np.isfinite(v).all():
            raise InputError(_WHERE, "vertices contain NaN or infinite values")
        if not np.issubdtype(f.dtype, np.integer):
            raise InputError(_WHERE, "faces must be integer vertex indices")
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(_WHERE, "faces index vertices out of range")
        # per column: a reduction along axis 0 of the strided (V, 2) view is ~10x slower
        lo = np.array([v[:, 0].min(), v[:, 1].min()], dtype=np.float64)
        hi = np.array([v[:, 0].max(), v[:, 1].max()], dtype=np.float64)
        k0, nx, ny = _grid_for(lo, hi, cell, max_cells)
        origin = (k0 + 0.5) * cell
        up_keys, down_keys = _rasterise(v, f, origin, cell, nx, ny, min_up_normal, two_sided, ceilings)
        heights = _layers_from_keys(up_keys, nx * ny, merge_tol, max_layers, keep_top=True).reshape(ny, nx, -1)
        del up_keys
        ceil = None
        if ceilings:
            ceil = _layers_from_keys(down_keys, nx * ny, merge_tol, max_layers, keep_top=False).reshape(ny, nx, -1)
        return cls(origin, cell, heights, ceil)

    @classmethod
    def from_points(
        cls,
        points: np.ndarray,
        cell: float = DEFAULT_CELL,
        layer_gap: float = LAYER_GAP,
        top_band: float = TOP_BAND,
        max_layers: int = MAX_LAYERS,
        fill_holes: int = 3,
        min_points: int = 1,
        max_cells: int = MAX_CELLS,
    ) -> "SurfaceField":
        """Rasterise a point cloud (N, 3) into a field (see the module docstring).

        ``min_points``: clusters with fewer points are dropped (raise it for clouds with
        floating outliers). ``fill_holes``: radius in cells of the hole filling (0: none).
        """
        cell = _check_cell(cell)
        p = np.asarray(points)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(_WHERE, f"points must be an (N, 3) array, got shape {p.shape}")
        p = p[np.isfinite(p).all(axis=1)]
        if len(p) == 0:
            raise InputError(_WHERE, "no finite points")
        lo = p[:, :2].min(axis=0).astype(np.float64)
        hi = p[:, :2].max(axis=0).astype(np.float64)
        k0, nx, ny = _grid_for(lo, hi, cell, max_cells)
        origin = (k0 + 0.5) * cell
        ix = np.clip(np.floor(p[:, 0] / cell).astype(np.int64) - int(k0[0]), 0, nx - 1)
        iy = np.clip(np.floor(p[:, 1] / cell).astype(np.int64) - int(k0[1]), 0, ny - 1)
        cid = iy * nx + ix
        del ix, iy
        cid, z = _sort_by_cell_and_z(cid, p[:, 2].astype(np.float32))
        n = len(z)
        new = np.ones(n, dtype=bool)
        new[1:] = (cid[1:] != cid[:-1]) | (np.diff(z) > layer_gap)
        starts = np.flatnonzero(new)
        ends = np.append(starts[1:], n) - 1
        counts = ends - starts + 1
        clus = np.cumsum(new) - 1
        zmax = z[ends]
        band = z >= (zmax[clus] - top_band)
        nband = np.bincount(clus[band], minlength=len(starts))
        bstart = ends - nband + 1
        value = 0.5 * (z[bstart + (nband - 1) // 2].astype(np.float64) + z[bstart + nband // 2])
        ccell = cid[starts]
        keep = counts >= max(int(min_points), 1)
        flat = _layers_from_clusters(ccell[keep], value[keep], nx * ny, max_layers)
        heights = flat.reshape(ny, nx, -1)
        if fill_holes > 0 and heights.shape[2] > 0:
            heights = _fill_holes(heights, int(fill_holes))
        return cls(origin, cell, heights, None)

    # ------------------------------------------------------------------ queries
    def height_below(self, xyz, max_step_up: float = 0.0, tol: float = QUERY_TOL) -> np.ndarray:
        """(..., 3) → (...,): height of the supporting surface under (x, y) at or below
        ``z + max_step_up + tol``; the highest such layer, interpolated as described in the module
        docstring. NaN where there is none or (x, y) is off the field."""
        q = _points(xyz, 3)
        out = np.full(len(q), np.nan)
        if self.num_layers == 0:
            return out.reshape(np.shape(xyz)[:-1])
        for s in _chunks(len(q)):
            x, y, z = q[s, 0], q[s, 1], q[s, 2]
            idx, ok = self._nearest(x, y)
            rows = self._flat[idx]
            thr = (z + max_step_up + tol)[:, None]
            cnt = (rows <= thr).sum(axis=1)  # layers are ascending, NaN last
            hc = np.take_along_axis(rows, np.maximum(cnt - 1, 0)[:, None], axis=1)[:, 0].astype(np.float64)
            hc[~ok | (cnt == 0)] = np.nan
            out[s] = self._blend(x, y, hc)
        return out.reshape(np.shape(xyz)[:-1])

    def surface_above(self, xyz) -> np.ndarray:
        """(..., 3) → (...,): the lowest layer strictly above z (interpolated), NaN if none."""
        q = _points(xyz, 3)
        out = np.full(len(q), np.nan)
        for s in _chunks(len(q)):
            out[s] = self._above(q[s, 0], q[s, 1], q[s, 2])[0]
        return out.reshape(np.shape(xyz)[:-1])

    def penetration_depth(self, points, max_depth: float = 0.5) -> np.ndarray:
        """(..., 3) → (...,) >= 0: how far each point is below the nearest upward surface above it.

        Approximation: the surface is the lowest layer above the point in its nearest cell
        (interpolated like ``height_below``); a point deeper than ``max_depth`` below it counts
        as 0 (it is taken to be under another storey or under the ground, not stuck in a
        surface). With ceilings (fields from meshes) a point that has a downward-facing surface
        between itself and that layer is in free space under an overhang (under a table) and
        gets 0; without ceilings (point clouds, fields read back from USD) any point up to
        ``max_depth`` below a layer counts. Off-field points and NaN give 0.
        """
        q = _points(points, 3)
        out = np.zeros(len(q))
        for s in _chunks(len(q)):
            x, y, z = q[s, 0], q[s, 1], q[s, 2]
            h, hn = self._above(x, y, z)
            d = h - z
            free = self._ceiling_between(x, y, z, hn)
            good = np.isfinite(d) & (d > 0) & (d <= max_depth) & ~free
            out[s] = np.where(good, d, 0.0)
        return out.reshape(np.shape(points)[:-1])

    def is_inside_solid(self, points, tol: float = 0.01, max_depth: float = 0.5) -> np.ndarray:
        """(..., 3) → (...,) bool: whether each point (a goal, a start) lies inside geometry.

        With ceilings: inside when the nearest surface above the point (more than ``tol`` above)
        faces up, i.e. the point would have to go up through a solid's top to get out (the same
        parity rule as a vertical ray test); ``max_depth`` is not used. Without ceilings: inside
        when an upward surface lies between ``tol`` and ``max_depth`` above the point.
        """
        q = _points(points, 3)
        out = np.zeros(len(q), dtype=bool)
        for s in _chunks(len(q)):
            x, y, z = q[s, 0], q[s, 1], q[s, 2] + tol
            h, hn = self._above(x, y, z)
            if self._cflat is None:
                out[s] = np.isfinite(h) & (hn - z <= max_depth)
            else:
                out[s] = np.isfinite(hn) & ~self._ceiling_between(x, y, z, hn)
        return out.reshape(np.shape(points)[:-1])

    def ego_heights(
        self,
        root_xy,
        heading,
        ref_height,
        n: int = 12,
        extent: float = 1.2,
        step_up: float = EGO_STEP_UP,
        fill: float = EGO_FILL,
    ) -> np.ndarray:
        """(T, n, n) float32 egocentric heightmap around each root, relative to ``ref_height``.

        The samples are the centres of an n x n grid of side ``extent`` metres centred on the
        root and rotated with ``heading`` (radians, counter-clockwise from +X): element [t, i, j]
        lies ``u_i`` metres ahead and ``v_j`` metres to the left, with ``u = v = ((k + 0.5) / n -
        0.5) * extent`` (i: back to front, j: right to left). Each holds the surface at or below
        ``ref_height + step_up`` (``height_below``), so steps up to ``step_up`` above the
        reference are seen ahead; ``ref_height`` is meant to be the ground height under the root
        (e.g. ``height_below`` of the root), so flat ground reads 0. Samples with no surface (a
        hole, off the field) read ``fill`` (-1 m, "hole"), and drops deeper than ``fill`` are
        clipped to it, so ``fill`` also means "a drop of at least 1 m".
        """
        xy = np.asarray(root_xy, dtype=np.float64).reshape(-1, 2)
        t = len(xy)
        hd = np.broadcast_to(np.asarray(heading, dtype=np.float64).reshape(-1), (t,))
        ref = np.broadcast_to(np.asarray(ref_height, dtype=np.float64).reshape(-1), (t,))
        o = ((np.arange(n) + 0.5) / n - 0.5) * float(extent)
        u = o[:, None]  # forward, index i
        v = o[None, :]  # left, index j
        c, s = np.cos(hd)[:, None, None], np.sin(hd)[:, None, None]
        px = xy[:, 0, None, None] + u * c - v * s
        py = xy[:, 1, None, None] + u * s + v * c
        pz = np.broadcast_to((ref + step_up)[:, None, None], px.shape)
        h = self.height_below(np.stack([px, py, pz], axis=-1))
        rel = h - ref[:, None, None]
        rel = np.where(np.isfinite(rel), np.maximum(rel, fill), fill)
        return rel.astype(np.float32)

    # ------------------------------------------------------------------ internals
    def _nearest(self, x, y):
        ny, nx = self.shape
        gx = np.rint((x - self.origin[0]) / self.cell)
        gy = np.rint((y - self.origin[1]) / self.cell)
        ok = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)  # NaN compares False
        ix = np.where(ok, gx, 0).astype(np.int64)
        iy = np.where(ok, gy, 0).astype(np.int64)
        return iy * nx + ix, ok

    def _above(self, x, y, z):
        """Lowest layer > z at the nearest cell: (interpolated, nearest-cell value)."""
        if self.num_layers == 0:
            return np.full(len(x), np.nan), np.full(len(x), np.nan)
        idx, ok = self._nearest(x, y)
        rows = self._flat[idx]
        cnt = (rows <= z[:, None]).sum(axis=1)
        L = rows.shape[1]
        hn = np.take_along_axis(rows, np.minimum(cnt, max(L - 1, 0))[:, None], axis=1)[:, 0].astype(np.float64)
        hn[~ok | (cnt >= L)] = np.nan
        return self._blend(x, y, hn), hn

    def _ceiling_between(self, x, y, z, h):
        """Whether a ceiling lies strictly between z and h at the nearest cell."""
        if self._cflat is None or self._cflat.shape[1] == 0:
            return np.zeros(len(x), dtype=bool)
        idx, ok = self._nearest(x, y)
        rows = self._cflat[idx]
        with np.errstate(invalid="ignore"):
            between = (rows > z[:, None]) & (rows < h[:, None])
        return ok & between.any(axis=1)

    def _blend(self, x, y, hc):
        """Bilinear interpolation around (x, y) of the layers closest to hc (see module doc)."""
        ny, nx = self.shape
        if self.num_layers == 0:
            return np.full(len(x), np.nan)
        gx = (x - self.origin[0]) / self.cell
        gy = (y - self.origin[1]) / self.cell
        valid = np.isfinite(hc)
        gx = np.where(valid, gx, 0.0)
        gy = np.where(valid, gy, 0.0)
        i0 = np.floor(gx)
        j0 = np.floor(gy)
        fx = gx - i0
        fy = gy - j0
        i0 = i0.astype(np.int64)
        j0 = j0.astype(np.int64)
        acc = np.zeros(len(x))
        wsum = np.zeros(len(x))
        tol = self.blend_tol
        hq = np.where(valid, hc, 0.0)
        for di, dj in ((0, 0), (1, 0), (0, 1), (1, 1)):
            ii = i0 + di
            jj = j0 + dj
            w = (fx if di else 1.0 - fx) * (fy if dj else 1.0 - fy)
            ok = valid & (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny) & (w > 0)
            rows = self._flat[np.where(ok, jj * nx + ii, 0)]
            d = np.abs(rows - hq[:, None])
            d = np.where(np.isnan(d), np.inf, d)
            k = np.argmin(d, axis=1)[:, None]
            best = np.take_along_axis(rows, k, axis=1)[:, 0]
            use = ok & (np.take_along_axis(d, k, axis=1)[:, 0] <= tol)
            acc += np.where(use, w * best, 0.0)
            wsum += np.where(use, w, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = acc / wsum
        out[~valid | (wsum <= 0)] = np.nan
        return out


# ---------------------------------------------------------------------- helpers


def ground_height(surface, xyz, fallback: float) -> float:
    """Height of the surface below the point xyz (``surface.height_below``), or ``fallback``
    where there is none or there is no surface (None: flat ground at ``fallback``)."""
    if surface is None:
        return fallback
    h = float(np.asarray(surface.height_below(np.asarray(xyz, np.float64).reshape(1, 3)))[0])
    return h if math.isfinite(h) else fallback


def _check_cell(cell) -> float:
    cell = float(cell)
    if not (cell > 0 and math.isfinite(cell)):
        raise InputError(_WHERE, f"cell size must be a positive number of metres, got {cell!r}")
    return cell


def _as_layers(a, name) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[0] == 0 or a.shape[1] == 0:
        raise InputError(_WHERE, f"{name} must be (rows, columns, layers), got shape {a.shape}")
    if np.isinf(a).any():
        raise InputError(_WHERE, f"{name} contain infinite values")
    return np.ascontiguousarray(np.sort(a, axis=2))  # ascending, NaN last


def _grid_for(lo, hi, cell, max_cells):
    k0 = np.floor(lo / cell)
    k1 = np.maximum(np.ceil(hi / cell - 1e-9) - 1, k0)  # a maximum exactly on a cell edge adds no cell
    nx, ny = (int(v) for v in (k1 - k0 + 1))
    if nx * ny > max_cells:
        raise InputError(
            _WHERE,
            f"{nx} x {ny} cells of {cell:g} m exceed the limit of {max_cells} cells; use a larger cell size",
        )
    return k0, nx, ny


def _points(a, dim) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] != dim:
        raise InputError("query points", f"expected an array of shape (..., {dim}), got {a.shape}")
    return a.reshape(-1, dim)


def _chunks(n):
    for a in range(0, n, _QCHUNK):
        yield slice(a, min(a + _QCHUNK, n))


def _sortable(z32: np.ndarray) -> np.ndarray:
    """float32 → uint32 keys with the same order."""
    b = np.ascontiguousarray(z32, dtype=np.float32).view(np.uint32)
    neg = (b >> np.uint32(31)).astype(bool)
    return np.where(neg, ~b, b | np.uint32(0x80000000))


def _unsortable(k: np.ndarray) -> np.ndarray:
    b = k.astype(np.uint32)  # a copy, modified in place (no where/mask temporaries)
    pos = b >= np.uint32(0x80000000)
    np.bitwise_and(b, np.uint32(0x7FFFFFFF), out=b, where=pos)
    np.invert(b, out=b, where=~pos)
    return b.view(np.float32)


def _sort_by_cell_and_z(cid: np.ndarray, z32: np.ndarray):
    """Sort (cell, z) pairs by cell then z using one packed uint64 key."""
    key = (cid.astype(np.uint64) << np.uint64(32)) | _sortable(z32).astype(np.uint64)
    key.sort()
    cid = (key >> np.uint64(32)).astype(np.int64)
    z = _unsortable(key & np.uint64(0xFFFFFFFF))
    return cid, z


def _layers_from_clusters(ccell, value, ncells, max_layers) -> np.ndarray:
    """Clusters sorted by (cell, height) → (ncells, L) float32, lowest ``max_layers`` kept."""
    m = len(ccell)
    if m == 0:
        return np.full((ncells, 1), np.nan, dtype=np.float32)  # at least one (empty) layer
    first = np.ones(m, dtype=bool)
    np.not_equal(ccell[1:], ccell[:-1], out=first[1:])
    if first.all():  # one cluster per cell (a plain terrain): a single layer, no ranks needed
        out = np.full((ncells, min(1, max_layers)), np.nan, dtype=np.float32)
        if max_layers >= 1:
            out[ccell, 0] = value
        return out
    # rank of each cluster in its cell, in place on one index array (no further m-sized temporaries)
    rank = np.arange(m, dtype=np.int32 if m < 2**31 else np.int64)
    run = np.where(first, rank, 0)
    del first
    np.maximum.accumulate(run, out=run)
    rank -= run
    del run
    L = int(min(rank.max() + 1, max_layers))
    out = np.full((ncells, L), np.nan, dtype=np.float32)
    if L == 0:
        return out
    flat = ccell.astype(np.int32 if ncells * L < 2**31 else np.int64) * L
    flat += rank
    keep = rank < L
    if keep.all():  # the usual case: no cell has more than max_layers clusters
        out.reshape(-1)[flat] = value
    else:
        out.reshape(-1)[flat[keep]] = value[keep]
    return out


def _hit_key(cid: np.ndarray, z32: np.ndarray) -> np.ndarray:
    """(cell, z) hits → packed uint64 keys (cell in the high word) that sort by cell then z."""
    return (cid.astype(np.uint64) << np.uint64(32)) | _sortable(z32).astype(np.uint64)


def _layers_from_keys(key, ncells, merge_tol, max_layers, keep_top) -> np.ndarray:
    """Packed (cell, z) hit keys (see ``_hit_key``; sorted here, in place) → (ncells, L) layers."""
    if len(key) == 0:
        return np.full((ncells, 1), np.nan, dtype=np.float32)
    key.sort()
    # read both halves through a uint32 view instead of shifting/masking copies of the keys
    words = key.view(np.uint32).reshape(-1, 2)
    lo_w, hi_w = (0, 1) if sys.byteorder == "little" else (1, 0)
    cid = words[:, hi_w]
    z = _unsortable(words[:, lo_w])
    n = len(z)
    new = np.ones(n, dtype=bool)  # first hit of each layer
    new[1:] = (cid[1:] != cid[:-1]) | (np.diff(z) > merge_tol)
    if keep_top:  # the layer's value is its last (highest) hit: boolean masks, no index arrays
        pick = np.empty(n, dtype=bool)
        pick[:-1] = new[1:]
        pick[-1] = True
    else:
        pick = new
    return _layers_from_clusters(cid[new], z[pick], ncells, max_layers)


def _rasterise(v, f, origin, cell, nx, ny, min_up, two_sided, want_down):
    """Vertical rays through every cell centre against the up (and down) faces.

    One pass over chunks of ``_FCHUNK`` faces, whose coordinates are gathered once into a
    contiguous (coordinate, vertex, face) float64 block: contiguous rows make the arithmetic ~4x
    faster than strided views of v[f], and chunking keeps every temporary at a few MB. Faces
    whose box holds at most 2 x 2 cell centres (most faces of a dense mesh) test those centres
    directly (``_small_faces``); the others, and the few centres that test cannot settle, go
    through the exact scanline rasteriser (``_scan``), whose results the direct test reproduces.
    Returns the packed (cell, z) keys of the up hits and of the down hits (``_hit_key``; empty
    when not ``want_down``)."""
    ups, downs = [], []
    ox, oy = float(origin[0]), float(origin[1])
    for a in range(0, len(f), _FCHUNK):
        t = np.take(v, f[a : a + _FCHUNK], axis=0).transpose(2, 1, 0).astype(np.float64, order="C")
        up, dn = _classify(t, min_up, two_sided, want_down)
        lo, cy = _cover(t[1], oy, cell, ny, 1e-9)  # rows, exactly as the scan counts them
        # columns with a looser tolerance than the scan's: a superset of the columns it can hit
        clo, cx = _cover(t[0], ox, cell, nx, 1e-6)
        live = (up | dn) & (cy > 0) & (cx > 0)
        if not live.any():
            continue
        all_up = not dn.any() and bool(up[live].all())  # the usual case: no masks needed

        def emit(cid, z, k):  # k: the face (in this chunk) of each hit
            if all_up:
                ups.append(_hit_key(cid, z))
                return
            for out, side in ((ups, up[k]), (downs, dn[k])):
                if side.any():
                    out.append(_hit_key(cid[side], z[side]))

        small = live & (cy <= 2) & (cx <= 2)
        rest = np.flatnonzero(live & ~small)
        if small.any():
            k, ix, iy, unsure = _small_faces(t[0], t[1], small, clo, cx, lo, cy, ox, oy, cell)
            z = _plane_z(np.take(t, k, axis=2), ox + ix * cell, oy + iy * cell)
            emit((iy * nx + ix).astype(np.int32), z, k)
            if len(unsure):
                rest = np.concatenate([rest, unsure])
            del k, ix, iy, z
        if len(rest):
            ts = np.take(t, rest, axis=2)
            lo_r, cy_r = lo[rest], cy[rest]
            plane = _planes(ts)
            for s in _runs(cy_r, _FCHUNK):
                for cid, z, k in _scan(ts, plane, lo_r[s], cy_r[s], s.start, ox, oy, cell, nx):
                    emit(cid, z, rest[k])
            del ts, plane
        del t

    def cat(parts):
        out = np.concatenate(parts) if parts else np.zeros(0, np.uint64)
        parts.clear()  # free the pieces before the caller sorts
        return out

    return cat(ups), cat(downs)


def _small_faces(x, y, small, clo, cx, lo, cy, ox, oy, cell):
    """The faces where ``small`` (x, y: (3, n) vertex coordinates), whose candidate centres,
    columns clo + 0..cx-1 by rows lo + 0..cy-1, are at most 2 x 2: test each centre against the
    three edge lines instead of scanning rows. A centre farther than 1e-6 cells on the inner
    side of every edge line is certainly hit by the exact scan, and one that far on the outer
    side of some edge line (and on the inner side of another) certainly is not: the scan's own
    tolerances are 1e-9 cells. Anything in between is ``unsure`` and its face is left to the
    scan. Returns (face, ix, iy) of the hits of the sure faces and the indices of the unsure
    faces."""
    # |edge| <= the box diagonal < 3 sqrt(2) cells, so |w| > thr means distance > 1e-6 cells
    thr = 1e-6 * cell * 3.0 * math.sqrt(2.0) * cell
    unsure = np.zeros(len(small), dtype=bool)
    hits = []
    for oj in (0, 1):
        for oi in (0, 1):
            if oi == oj == 0:  # every small face: test them all in place, no gathers
                k, xk, yk, ix, iy = None, x, y, clo, lo
            else:
                k = np.flatnonzero(small & (oi < cx) & (oj < cy))
                if len(k) == 0:
                    continue
                xk, yk = np.take(x, k, axis=1), np.take(y, k, axis=1)
                ix, iy = clo[k] + oi, lo[k] + oj
            # vertices relative to the centre: small numbers, so w is accurate to ~1e-15 cells^2
            ax = xk - (ox + ix * cell)
            ay = yk - (oy + iy * cell)
            w = ax * ay[_NEXT] - ay * ax[_NEXT]  # twice the signed area of (centre, edge k)
            del ax, ay
            pos = w > thr
            neg = w < -thr
            del w
            # same side of all three edges: inside (either winding); both sides: outside
            inside = (pos[0] & pos[1] & pos[2]) | (neg[0] & neg[1] & neg[2])
            doubt = ~inside & ~((pos[0] | pos[1] | pos[2]) & (neg[0] | neg[1] | neg[2]))
            if k is None:
                inside &= small
                unsure |= doubt & small
                hit = np.flatnonzero(inside)
                hits.append((hit, clo[hit], lo[hit]))
            else:
                unsure[k[doubt]] = True
                hit = np.flatnonzero(inside)
                hits.append((k[hit], ix[hit], iy[hit]))
    k, ix, iy = (np.concatenate(p) for p in zip(*hits))
    if unsure.any():  # an unsure face is rasterised by the scan, all its centres
        keep = ~unsure[k]
        k, ix, iy = k[keep], ix[keep], iy[keep]
    return k, ix, iy, np.flatnonzero(unsure)


def _plane_z(t, px, py):
    """z of each face's plane (t: (3, 3, n)) at (px, py), float32; the scan's formula."""
    gx, gy = _planes(t)
    x2, y2, z2 = t[0, 2], t[1, 2], t[2, 2]
    return (z2 + gx * (px - x2) + gy * (py - y2)).astype(np.float32)


def _classify(t, min_up, two_sided, want_down):
    """Per face: (up, down) bool masks from the unit normal's z, with the float64 arithmetic of
    ``np.cross`` on the edge vectors (so borderline slopes are classified exactly as before)."""
    e1 = t[:, 1] - t[:, 0]
    e2 = t[:, 2] - t[:, 0]
    n0 = e1[1] * e2[2] - e1[2] * e2[1]
    n1 = e1[2] * e2[0] - e1[0] * e2[2]
    n2 = e1[0] * e2[1] - e1[1] * e2[0]
    del e1, e2
    ln = n0 * n0
    ln += n1 * n1
    ln += n2 * n2
    np.sqrt(ln, out=ln)
    with np.errstate(invalid="ignore", divide="ignore"):
        nz = n2 / ln
    nz[ln == 0] = 0.0
    if two_sided:
        up = np.abs(nz) > min_up
        return up, (up if want_down else np.zeros_like(up))
    up = nz > min_up
    if not want_down:
        return up, np.zeros_like(up)
    dn = nz < -min_up
    return up & ~dn, dn  # (both only when min_up < 0: down wins, as it always has)


def _cover(coord, o, cell, n, tol):
    """(3, T) vertex coordinates → (first index, count) of the cell centres in each face's range."""
    lo = np.minimum(coord[0], coord[1])
    np.minimum(lo, coord[2], out=lo)
    hi = np.maximum(coord[0], coord[1])
    np.maximum(hi, coord[2], out=hi)
    # in place: ceil((min - o) / cell - tol) and floor((max - o) / cell + tol), clipped to the grid
    lo -= o
    lo /= cell
    lo -= tol
    np.clip(np.ceil(lo, out=lo), 0, n, out=lo)
    hi -= o
    hi /= cell
    hi += tol
    np.clip(np.floor(hi, out=hi), -1, n - 1, out=hi)
    hi -= lo
    hi += 1
    return lo.astype(np.int64), np.maximum(hi, 0, out=hi).astype(np.int64)


def _planes(t):
    """Per face (gx, gy) of its plane z = z2 + gx (x - x2) + gy (y - y2)."""
    (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = t
    d = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
    d = np.where(np.abs(d) > 1e-30, d, 1.0)  # faces with class != 0 have a non-zero xy area
    gx = ((y1 - y2) * (z0 - z2) + (y2 - y0) * (z1 - z2)) / d
    gy = ((x2 - x1) * (z0 - z2) + (x0 - x2) * (z1 - z2)) / d
    return gx, gy


def _runs(counts, limit):
    """Consecutive slices of ``counts`` whose sums stay <= limit (at least one item each)."""
    m = len(counts)
    cum = np.cumsum(counts)
    if m == 0 or cum[-1] <= limit:
        yield slice(0, m)
        return
    a = 0
    while a < m:
        base = cum[a - 1] if a > 0 else 0
        b = max(int(np.searchsorted(cum, base + limit, side="right")), a + 1)
        yield slice(a, b)
        a = b


def _expand(first, counts):
    """Runs of consecutive integers: item k gives first[k], ..., first[k] + counts[k] - 1.
    Returns (owner of each value, values); the identity when every count is 1."""
    if len(counts) and counts.min() == 1 and counts.max() == 1:
        return np.arange(len(counts)), first
    owner = np.repeat(np.arange(len(counts)), counts)
    start = np.cumsum(counts) - counts
    return owner, np.arange(len(owner)) + np.repeat(first - start, counts)


def _scan(t, plane, lo, cy, first, ox, oy, cell, nx):
    """Exact scanline rasterisation of the faces t[:, :, first:first + len(lo)] (rows lo, count
    cy): yields (cell ids int32, z float32, face index in t) per sub-chunk of at most
    ``_FCHUNK`` cells."""
    owner, row = _expand(lo, cy)
    fr = owner + first  # face of each (face, row) pair
    p = np.take(t[:2], fr, axis=2)  # (x / y, vertex, pair)
    x, y = p[0], p[1]
    xb, yb = x[_NEXT], y[_NEXT]
    yc = oy + row * cell
    tol = 1e-9 * cell
    # exact x interval of each face on its row: the extreme crossings of the edges whose y range
    # (± tol) holds the row; a horizontal edge contributes both its ends
    hit = (yc >= np.minimum(y, yb) - tol) & (yc <= np.maximum(y, yb) + tol)
    dy = yb - y
    flat = np.abs(dy) <= tol
    with np.errstate(invalid="ignore", divide="ignore"):
        sp = np.clip((yc - y) / np.where(flat, 1.0, dy), 0.0, 1.0)
    xa = x + sp * (xb - x)
    del sp, dy
    xr = np.where(flat, np.maximum(x, xb), xa)
    np.copyto(xa, np.minimum(x, xb), where=flat)
    del p, x, y, xb, yb, flat
    xa[~hit] = np.inf
    xr[~hit] = -np.inf
    del hit
    xl = np.minimum(np.minimum(xa[0], xa[1]), xa[2])
    xr = np.maximum(np.maximum(xr[0], xr[1]), xr[2])
    del xa
    with np.errstate(invalid="ignore"):
        i_lo = np.clip(np.ceil((xl - ox) / cell - 1e-9), 0, nx)
        i_hi = np.clip(np.floor((xr - ox) / cell + 1e-9), -1, nx - 1)
    del xl, xr
    cnt = np.maximum(i_hi - i_lo + 1, 0).astype(np.int64)
    keep = np.flatnonzero(cnt)  # pairs with at least one cell centre inside
    i_lo, cnt, row, fr = i_lo[keep].astype(np.int64), cnt[keep], row[keep], fr[keep]
    gx, gy = plane
    x2, y2, z2 = t[0, 2], t[1, 2], t[2, 2]
    for c in _runs(cnt, _FCHUNK):
        q, ix = _expand(i_lo[c], cnt[c])
        iy = row[c][q]
        k = fr[c][q]
        px = ox + ix * cell
        py = oy + iy * cell
        z = (z2[k] + gx[k] * (px - x2[k]) + gy[k] * (py - y2[k])).astype(np.float32)
        yield (iy * nx + ix).astype(np.int32), z, k


def _fill_holes(heights: np.ndarray, radius: int) -> np.ndarray:
    from scipy import ndimage

    ny, nx, _ = heights.shape
    mask = np.isfinite(heights[..., 0])
    if mask.all() or not mask.any():
        return heights
    r = radius
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = (xx * xx + yy * yy) <= r * r + 0.5
    padded = np.pad(mask, r + 1)
    closed = ndimage.binary_closing(padded, structure=disk)[r + 1 : r + 1 + ny, r + 1 : r + 1 + nx]
    holes = closed & ~mask
    if not holes.any():
        return heights
    _, (iy, ix) = ndimage.distance_transform_edt(~mask, return_indices=True)
    out = heights.copy()
    out[holes] = heights[iy[holes], ix[holes]]
    return out
