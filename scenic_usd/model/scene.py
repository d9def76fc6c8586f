"""Scene tokens: the ego-centric height field around the root, per frame (SCENIC section 3.2).

Per frame the scene input is 145 numbers: an ``EGO_N`` x ``EGO_N`` (12 x 12) grid of terrain
heights covering ``EGO_EXTENT`` (1.2 m) square around the root, rotated with the root's heading
(element [i, j] lies ``u_i`` ahead and ``v_j`` to the left, ``u = v = ((k + 0.5) / n - 0.5) *
extent``: the same layout as ``SurfaceField.ego_heights``), flattened row-major, followed by the
root height. All heights are relative to the canonical frame's height (the goal's ground in the
goal-centric frame) and clipped to ``HEIGHT_CLIP`` (+-2 m; holes read as a 1 m drop below the
reference when the patch is built from a ``SurfaceField``).

Heights come from a :class:`HeightPatch`: a batch of single-layer square height rasters looked
up bilinearly with ``torch.nn.functional.grid_sample`` (differentiable in x, y, so the guidance
can use the same lookup). Training reads the window's own 128 x 128 dataset patch; sampling
builds one patch per segment from the scene's ``SurfaceField`` (``HeightPatch.from_surface``:
``height_below`` at the reference height + 1 m, i.e. surfaces a character could step onto, as
``ego_heights`` does), so both paths share one lookup.

Which root path the scene is sampled along
------------------------------------------
Seed frames: always their clean (known) root path. Future frames: **during sampling, the
root path of the current x0 estimate, re-sampled at every denoising step** (at the first step,
before any estimate exists, a straight line from the last seed root to the goal). **Training
uses the ground-truth future root path**, perturbed by Gaussian noise whose size grows with
the diffusion noise level (``sigma = scene_noise * sqrt(1 - alphabar_t)``, for position and
heading) to mimic the error of x0 estimates at that step. See ``scene_features``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
import torch.nn.functional as F

from scenic_usd.model.features import ROOT_POS_SLICE, ROOT_ROT_SLICE, Frame, heading_from_6d

EGO_N = 12
EGO_EXTENT = 1.2
SCENE_DIM = EGO_N * EGO_N + 1  # 145
HEIGHT_CLIP = (-2.0, 2.0)
PATCH_SIZE = 128
PATCH_CELL = 0.05
STEP_UP = 1.0  # a patch from a SurfaceField sees surfaces at or below reference + this
HOLE_DROP = 1.0  # a hole reads as a drop of this much below the reference


def ego_offsets(n: int = EGO_N, extent: float = EGO_EXTENT, dtype=torch.float32, device=None) -> torch.Tensor:
    """(n * n, 2) (forward u, left v) sample offsets, index i * n + j (i: back to front)."""
    return _ego_offsets(n, float(extent), dtype, None if device is None else torch.device(device)).clone()


@functools.lru_cache(maxsize=8)
def _ego_offsets(n: int, extent: float, dtype, device) -> torch.Tensor:
    # cached: the sampler reads scene tokens at every denoising step
    o = ((torch.arange(n, dtype=dtype, device=device) + 0.5) / n - 0.5) * extent
    u, v = torch.meshgrid(o, o, indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], -1)


def ego_points(root_xy: torch.Tensor, heading: torch.Tensor, n: int = EGO_N, extent: float = EGO_EXTENT) -> torch.Tensor:
    """(..., 2) root positions and (...) headings -> (..., n * n, 2) sample positions.

    In complex numbers (x + iy): the grid turned by the heading is one product, e^(i heading)
    times the offsets, a third of the real-valued ops."""
    off = _ego_offsets_complex(n, float(extent), root_xy.dtype, root_xy.device)
    turn = torch.polar(torch.ones_like(heading), heading)
    root = torch.complex(root_xy[..., 0], root_xy[..., 1])
    return torch.view_as_real(root[..., None] + turn[..., None] * off)


@functools.lru_cache(maxsize=8)
def _ego_offsets_complex(n: int, extent: float, dtype, device) -> torch.Tensor:
    o = _ego_offsets(n, extent, dtype, device)
    return torch.complex(o[:, 0], o[:, 1])


class HeightPatch:
    """A batch of square height rasters: ``heights`` (B, H, W) metres (absolute, world z),
    ``cell`` (B,) metres per pixel, ``center`` (B, 2) world (x, y) of the raster centre.

    Pixel (i, j) is centred at x = cx + (j - (W - 1) / 2) * cell, y = cy + (i - (H - 1) / 2) *
    cell: the dataset convention (patch centred on the origin, rows along y). Lookups outside
    the raster repeat the border.
    """

    _grid = None  # (image, centre, 1 / half extent) for grid_sample, made on the first ``sample``
    _table = None  # ``bilinear_table``
    _world = None  # the FramedPatch of ``sample_with_slope``

    def __init__(self, heights: torch.Tensor, cell, center=None):
        heights = torch.as_tensor(heights)
        if heights.dim() == 2:
            heights = heights[None]
        self.heights = heights.float()
        b = self.heights.shape[0]
        dev = self.heights.device
        self.cell = torch.as_tensor(cell, dtype=torch.float32, device=dev).reshape(-1).expand(b)
        if center is None:
            center = torch.zeros(b, 2, device=dev)
        self.center = torch.as_tensor(center, dtype=torch.float32, device=dev).reshape(-1, 2).expand(b, 2)

    def __len__(self) -> int:
        return self.heights.shape[0]

    def to(self, device) -> "HeightPatch":
        return HeightPatch(self.heights.to(device), self.cell.to(device), self.center.to(device))

    def __getitem__(self, b: int) -> "HeightPatch":
        """Row ``b`` as a batch of one (a batch of one is its own row: its cached table kept)."""
        if len(self) == 1 and b in (0, -1):
            return self
        return HeightPatch(self.heights[b:b + 1], self.cell[b:b + 1], self.center[b:b + 1])

    @classmethod
    def cat(cls, patches) -> "HeightPatch":
        """Patches of one raster size as one batch, in order."""
        return cls(torch.cat([p.heights for p in patches]), torch.cat([p.cell for p in patches]),
                   torch.cat([p.center for p in patches]))

    def expand(self, b: int) -> "HeightPatch":
        """Repeat a single patch for a batch of b."""
        if len(self) == b:
            return self
        return HeightPatch(self.heights.expand(b, -1, -1), self.cell.expand(b), self.center.expand(b, 2))

    def sample(self, xy: torch.Tensor) -> torch.Tensor:
        """(B, ..., 2) world xy -> (B, ...) bilinear heights (differentiable in xy)."""
        b = xy.shape[0]
        shape = xy.shape[1:-1]
        pts = xy.reshape(b, -1, 2)
        image, center, inv_half = self._grid_for(pts.dtype)
        g = (pts - center) * inv_half
        out = F.grid_sample(image, g[:, :, None, :], mode="bilinear", padding_mode="border", align_corners=True)
        return out[:, 0, :, 0].reshape((b,) + shape)

    def _grid_for(self, dtype):
        """(image (B, 1, H, W), centre (B, 1, 2), 1 / half extent (B, 1, 2)) for grid_sample, made
        once a patch (it is sampled at every denoising step)."""
        if self._grid is None or self._grid[0].dtype != dtype:
            _, h, w = self.heights.shape
            half = torch.stack([(w - 1) / 2 * self.cell, (h - 1) / 2 * self.cell], -1)  # (B, 2)
            self._grid = (self.heights[:, None].to(dtype), self.center[:, None, :].to(dtype),
                          1.0 / half[:, None, :].to(dtype))
        return self._grid

    def sample_with_slope(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, ..., 2) world xy -> heights (B, ...) as ``sample`` gives them, and their gradient
        (B, ..., 2) in closed form (zero beyond the border, where lookups repeat it): the
        final-step guidance's surface terms need both at every step, and a backward through
        ``grid_sample`` cost more than this whole lookup. ``FramedPatch`` reads it in a frame."""
        if self._world is None:
            self._world = FramedPatch(self)
        return self._world.sample_with_slope(xy)

    def bilinear_table(self) -> torch.Tensor:
        """(B, H * W, 4) per pixel (row y, column x): the bilinear coefficients (a, bx, by, bxy) of
        the cell it is the lower corner of, h = a + bx fx + by fy + bxy fx fy; made once a patch."""
        if self._table is None:
            hz = self.heights
            if hz.shape[1] < 2 or hz.shape[2] < 2:
                hz = F.pad(hz[:, None], (0, int(hz.shape[2] < 2), 0, int(hz.shape[1] < 2)), mode="replicate")[:, 0]
            nxt_x = torch.cat([hz[:, :, 1:], hz[:, :, -1:]], 2)
            nxt_y = torch.cat([hz[:, 1:], hz[:, -1:]], 1)
            nxt_xy = torch.cat([nxt_x[:, 1:], nxt_x[:, -1:]], 1)
            table = torch.stack([hz, nxt_x - hz, nxt_y - hz, nxt_xy - nxt_x - nxt_y + hz], -1)
            self._table = table[:, :self.heights.shape[1], :self.heights.shape[2]].reshape(len(self), -1, 4)
        return self._table

    @classmethod
    def flat(cls, z: float, center=(0.0, 0.0), size: int = 8, cell: float = 1.0) -> "HeightPatch":
        return cls(torch.full((1, size, size), float(z)), cell, torch.tensor([center], dtype=torch.float32))

    @classmethod
    def from_surface(
        cls,
        surface,
        center_xy,
        ref_z: float,
        size: int = PATCH_SIZE,
        cell: float = PATCH_CELL,
        step_up: float = STEP_UP,
    ) -> "HeightPatch":
        """Rasterise a ``SurfaceField`` (or None: flat ground at ``ref_z``) around ``center_xy``.

        Each pixel holds ``surface.height_below((x, y, ref_z + step_up))``; pixels with no
        surface (holes, off the field) read ``ref_z - HOLE_DROP``.
        """
        cx, cy = float(center_xy[0]), float(center_xy[1])
        if surface is None:
            return cls.flat(ref_z, (cx, cy))
        o = (np.arange(size) - (size - 1) / 2) * cell
        xx, yy = np.meshgrid(cx + o, cy + o, indexing="xy")  # rows along y
        q = np.stack([xx, yy, np.full_like(xx, ref_z + step_up)], -1)
        h = np.asarray(surface.height_below(q), dtype=np.float64)
        h = np.where(np.isfinite(h), h, ref_z - HOLE_DROP)
        return cls(torch.from_numpy(h.astype(np.float32))[None], cell, torch.tensor([[cx, cy]], dtype=torch.float32))


class FramedPatch:
    """A ``HeightPatch`` read in a canonical frame: xy in the frame (B, ..., 2) in, heights above
    the frame's origin out, and their slope in the frame. The final-step guidance works in the
    frame the motion was generated in; folding the frame into the lookup (a 2 x 2 map to pixel
    coordinates) replaces moving every joint and point to the world and their gradients back.
    ``frame`` None: the world itself."""

    def __init__(self, patch: HeightPatch, frame: Frame | None = None):
        self.patch = patch
        b, h, w = patch.heights.shape
        dev = patch.heights.device
        cell = patch.cell.to(dev)[:, None]
        if frame is None:
            turn, origin = torch.zeros(b, device=dev), torch.zeros(b, 3, device=dev)
        else:
            turn = frame.heading.to(patch.heights).reshape(-1).expand(b)
            origin = frame.origin.to(patch.heights).reshape(-1, 3).expand(b, 3)
        c, s_ = torch.cos(turn), torch.sin(turn)
        # pixel coordinates (column, row) = lin @ xy + off, from world = rotation(turn) @ xy + origin
        self.lin = torch.stack([torch.stack([c, -s_], -1), torch.stack([s_, c], -1)], -2) / cell[..., None]
        self.off = (origin[:, :2] - patch.center.to(dev)) / cell + torch.tensor([(w - 1) / 2, (h - 1) / 2], device=dev)
        self.z0 = origin[:, 2]
        self.size, self.width = (w - 1, h - 1), w
        self._cached = None  # ``_factors``

    def __len__(self) -> int:
        return len(self.patch)

    def __getitem__(self, b: int) -> "FramedPatch":
        """Row ``b`` as a batch of one (a batch of one is its own row: its cached table and factors kept)."""
        if len(self) == 1 and b in (0, -1):
            return self
        row = FramedPatch.__new__(FramedPatch)
        row.patch, row.size, row.width = self.patch[b], self.size, self.width
        row.lin, row.off, row.z0 = self.lin[b:b + 1], self.off[b:b + 1], self.z0[b:b + 1]
        row._cached = None
        return row

    def sample(self, xy: torch.Tensor) -> torch.Tensor:
        return self.sample_with_slope(xy)[0]

    def _factors(self, dtype) -> tuple[torch.Tensor, ...]:
        """The map's entries, offsets and z0 as (B, 1) columns in ``dtype``, made once a frame."""
        if self._cached is None or self._cached[0].dtype != dtype:
            lin, off = self.lin.to(dtype), self.off.to(dtype)
            self._cached = tuple(v[:, None].contiguous() for v in (
                lin[:, 0, 0], lin[:, 0, 1], lin[:, 1, 0], lin[:, 1, 1], off[:, 0], off[:, 1], self.z0.to(dtype)))
        return self._cached

    def sample_with_slope(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, ..., 2) -> heights (B, ...) and d height / d xy (B, ..., 2): bilinear, the border
        repeated beyond the raster (slope 0 there), as ``HeightPatch.sample``'s grid_sample.

        Written per coordinate, with each row's map as (B, 1) factors and fused multiply-adds
        (the guidance reads this at every step, and there a torch op costs a few microseconds
        whatever its size; products that broadcast over a trailing axis of 2 ran 20-40x slower
        a number than these (B, M) ones)."""
        b, shape = xy.shape[0], xy.shape[1:-1]
        l00, l01, l10, l11, o0, o1, z0 = self._factors(xy.dtype)
        x, y = xy.reshape(b, -1, 2).unbind(-1)
        col = torch.addcmul(torch.addcmul(o0, x, l00), y, l01)  # pixel coordinates
        row = torch.addcmul(torch.addcmul(o1, x, l10), y, l11)
        w, h = float(self.size[0]), float(self.size[1])
        col_in, row_in = col.clamp(0.0, w), row.clamp(0.0, h)
        inside_col, inside_row = (col_in == col).to(xy), (row_in == row).to(xy)  # else the border's slope: 0
        c0, r0 = col_in.floor().clamp_(max=max(w - 1, 0.0)), row_in.floor().clamp_(max=max(h - 1, 0.0))
        fx, fy = col_in - c0, row_in - r0
        index = torch.addcmul(c0, r0, torch.tensor(float(self.width), dtype=xy.dtype)).long()
        table = self.patch.bilinear_table().to(xy)  # (B, H * W, 4): one index_select over the rows' tables
        if b > 1:
            index = index + (torch.arange(b, device=xy.device) * table.shape[1])[:, None]
        a, bx, by, bxy = table.reshape(-1, 4).index_select(0, index.reshape(-1)).reshape(b, -1, 4).unbind(-1)
        height = torch.addcmul(torch.addcmul(torch.addcmul(a, bx, fx), by, fy), bxy, fx * fy) - z0
        d_col = torch.addcmul(bx, bxy, fy) * inside_col  # d height / d pixel coordinates
        d_row = torch.addcmul(by, bxy, fx) * inside_row
        slope = torch.stack([torch.addcmul(d_col * l00, d_row, l10), torch.addcmul(d_col * l01, d_row, l11)], -1)
        return height.reshape((b,) + shape), slope.reshape((b,) + shape + (2,))


def scene_features(
    root_pos: torch.Tensor, heading: torch.Tensor, frame: Frame, patch: HeightPatch
) -> torch.Tensor:
    """Scene inputs (B, N, 145) along a root path given in canonical coordinates.

    root_pos (B, N, 3) and heading (B, N) in ``frame`` (B,); ``patch`` in world coordinates.
    """
    return SceneReader(frame, patch, root_pos.dtype)(root_pos, heading)


class SceneReader:
    """``scene_features`` of one frame and patch, with what does not change along a path made
    once: the sampler reads the scene tokens of its predicted root path at every denoising step.

    In complex numbers x + iy, the ego sample k of a root r (canonical) with heading h is, in the
    world, o + e^(i f) (r + e^(i h) off_k) for the frame's origin o and heading f; in the patch's
    grid units (world - centre) / half extent. So a step is (a r + c) + e^(i h) off'_k with a, c
    and off' fixed: a few (B, N, E) ops (and products that broadcast over a trailing axis of 2,
    slow, are avoided)."""

    def __init__(self, frame: Frame, patch: HeightPatch, dtype=torch.float32):
        self.image, center, inv_half = patch._grid_for(dtype)
        origin, turn_angle = frame.origin.to(dtype), frame.heading.to(dtype)
        turn = torch.polar(torch.ones_like(turn_angle), turn_angle)  # (B,)
        shift = torch.complex(origin[:, 0], origin[:, 1]) - torch.complex(center[:, 0, 0], center[:, 0, 1])
        # a square raster's scale is one number, folded in here; else applied per axis after
        self.axis_scale = None if patch.heights.shape[1] == patch.heights.shape[2] else inv_half[:, :, None, :]
        scale = inv_half[:, 0, 0] if self.axis_scale is None else torch.ones_like(inv_half[:, 0, 0])
        off = _ego_offsets_complex(EGO_N, float(EGO_EXTENT), dtype, origin.device)
        self.a, self.c = (turn * scale)[:, None], (shift * scale)[:, None]
        self.off = (turn * scale)[:, None, None] * off  # (B, 1, E)
        self.z0 = origin[:, 2, None, None]

    def __call__(self, root_pos: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        b, n = heading.shape
        root = torch.complex(root_pos[..., 0], root_pos[..., 1])
        grid = (self.a * root + self.c)[..., None] + torch.polar(torch.ones_like(heading), heading)[..., None] * self.off
        g = torch.view_as_real(grid).reshape(b, -1, 1, 2)
        if self.axis_scale is not None:
            g = g * self.axis_scale
        h = F.grid_sample(self.image, g, mode="bilinear", padding_mode="border", align_corners=True)
        h = (h.reshape(b, n, -1) - self.z0).clamp(*HEIGHT_CLIP)
        return torch.cat([h, root_pos[..., 2:3].clamp(*HEIGHT_CLIP)], -1)


_ROOT_COLUMNS = tuple(range(ROOT_POS_SLICE.start, ROOT_POS_SLICE.stop)) + tuple(range(ROOT_ROT_SLICE.start, ROOT_ROT_SLICE.stop))


def root_path(x: torch.Tensor, normalizer) -> tuple[torch.Tensor, torch.Tensor]:
    """Root position (B, N, 3) and heading (B, N) in the canonical frame from normalised features."""
    root = normalizer.denormalize_columns(x, _ROOT_COLUMNS)
    return root[..., :3], heading_from_6d(root[..., 3:])


def perturb_path(
    pos: torch.Tensor, heading: torch.Tensor, sigma: torch.Tensor, sigma_heading: torch.Tensor, n_seed: int,
    noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training-time noise on the future part of a root path (sigma: (B,) metres, radians).

    The noise is one Gaussian offset per frame (x, y, z and heading), low-pass filtered by a
    5-frame box (and rescaled to unit variance) so it looks like an imperfect trajectory rather
    than jitter. Seed frames are left clean. ``noise``: the (B, N + 4, 4) standard normal
    draws, when the caller draws them (training draws them for the global batch); default
    drawn here.
    """
    b, n, _ = pos.shape
    if noise is None:
        noise = torch.randn(b, n + 4, 4)
    noise = noise.to(device=pos.device, dtype=pos.dtype)
    noise = noise.unfold(1, 5, 1).mean(-1) * math.sqrt(5.0)  # (B, N, 4), unit variance again
    mask = torch.zeros(1, n, 1, dtype=pos.dtype, device=pos.device)
    mask[:, n_seed:] = 1.0
    dp = noise[..., :3] * sigma[:, None, None] * mask
    dh = noise[..., 3] * sigma_heading[:, None] * mask[..., 0]
    return pos + dp, heading + dh


def straight_path(seed_pos: torch.Tensor, seed_heading: torch.Tensor, goal_xyz: torch.Tensor, goal_heading: torch.Tensor,
                  n_frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A first guess of the future root path before any x0 estimate exists.

    seed_pos (B, k, 3), seed_heading (B, k): the clean seed; goal_xyz (B, 3) (z: the pelvis
    height to aim for), goal_heading (B,). Returns (B, n_frames, 3), (B, n_frames): the seed,
    then a straight line from the last seed root to the goal with linearly blended heading.
    """
    k = seed_pos.shape[1]
    m = n_frames - k
    a = torch.arange(1, m + 1, dtype=seed_pos.dtype, device=seed_pos.device) / m  # (m,)
    p0 = seed_pos[:, -1]
    fut = p0[:, None] + a[None, :, None] * (goal_xyz - p0)[:, None]
    h0 = seed_heading[:, -1]
    dh = torch.remainder(goal_heading - h0 + math.pi, 2 * math.pi) - math.pi
    hf = h0[:, None] + a[None] * dh[:, None]
    return torch.cat([seed_pos, fut], 1), torch.cat([seed_heading, hf], 1)
