"""Terrain fitting: find the patches a motion segment could have been performed on (PFNN section 5).

Input: a motion segment (60 frames at 30 fps in the dataset build) as a ``MotionClip``.

1. **Sole points** f (T, 4, 3): heel = ankle joint (7, 8) and toe = foot joint (10, 11), each
   lowered by its height above the sole in *our* SMPL22 rest pose,
   ``motion.contacts.SMPL_FOOT_HEIGHTS`` (7.0 cm ankle, 1.45 cm foot joint: measured, pelvis
   0.935 m above the soles). SCENIC's 5.3 / 4.3 cm (``SCENIC_FOOT_HEIGHTS``, the default of
   ``foot_contacts``) put the heel and toe sole points of a flat SMPL22 foot 4.5 cm apart in
   height, which no terrain can fit; with the SMPL numbers they agree to 0.1 mm.
2. **Fitting contacts** c (T, 4): speed only (PFNN: squared displacement per frame below a
   threshold, no height test, since the ground is what we are looking for): a point is in
   contact while its speed is below ``FitConfig.contact_speed`` (0.25 m/s); then
   ``clean_contacts`` drops a contact sample lying more than 2 cm above another contact sample
   of the same point within 8 cm (a lifted heel, a crouch), which no terrain could meet.
3. **Patch frame** (``canonical_frame``): the segment is moved so the mean of its pelvis xy
   trajectory is the origin, turned about Z so its mean facing (PFNN's "across" vector from the
   hips and shoulders, crossed with up) is +X, and shifted in z so the mean contact sole height is
   0 (the lowest sole point when nothing is in contact).
4. **Energies** for every patch p, with h_p(s) its bilinear height under sample s (pixel (i, j)
   centred at x = (j - 63.5) cell, y = (i - 63.5) cell) and the best offset
   o_p = mean_{s in C}(f_s - h_p(s)) (the least-squares height shift; with no contacts
   o_p = min_s(f_s - h_p(s)), terrain touching the lowest foot). From PFNN's
   ``generate_database.py`` (``process_heights``; a mean over each sample set):

   * E_contact (PFNN ``terr_down_err``) = mean_{s in C} (h_p(s) + o_p - f_s)^2
     -- PFNN writes it offset-free, ((h - mean h) - (f - mean f))^2, the same number;
   * E_penetration (``terr_up_err``) = mean_{s in U} max(h_p(s) + o_p - f_s, 0)^2, U = the
     samples not in contact (swing feet; ``penetration_on="all"`` uses every sample);
   * E_jump (``terr_over_err``) = mean_{s in A} max((f_s - l) - (h_p(s) + o_p), 0)^2: the
     terrain may be at most l below a foot. PFNN applies it only to its "jumpy" clips, on every
     swing sample, with l = 5 cm (``terr_over_minh = 5.0``); here it applies to every clip on
     the samples of **airborne frames** (no point in contact, A) with l = ``jump_margin``
     = 0.3 m, so real jumps get obstacles under them and runs (feet < 30 cm in flight) are not
     affected (``jump_on="swing", jump_margin=0.05`` gives PFNN's rule);
   * E_fit = 0.1 E_contact + E_penetration + E_jump (PFNN's weights; ``reduce="sum"`` uses sums
     instead of means).

   Samples outside the patch are left out of every term (``coverage`` reports the fraction
   inside). All patches are scored at once: the bilinear corner pixels and weights are the same
   for every patch, so per chunk of patches (``FitConfig.chunk``) one gather of the distinct
   corner pixels and one matrix product (``sample_matrix``) give the (chunk, M) heights; the
   ``top_k`` (3) lowest E_fit are kept.
5. **Refinement** (PFNN: ``RBF(smooth=0.1, function='linear')`` fitted to the contact
   residuals and added to the terrain): the residuals r_s = f_s - (h_p(s) + o_p) over the contact
   samples inside the patch are averaged in bins of ``rbf_bin`` metres (a standing foot gives
   many near-identical samples, which would make the interpolation matrix singular), fitted with
   ``scipy.interpolate.RBFInterpolator(kernel="linear", smoothing=rbf_smoothing)`` (degree-0
   polynomial: bounded far field) and added at every pixel centre. Reported: the mean
   |f - h| over the contact samples in cm, before (offset patch) and after refinement.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from scenic_usd.motion._rot import yaw_matrix
from scenic_usd.motion.clip import CONTACT_JOINTS, MotionClip
from scenic_usd.motion.contacts import SMPL_FOOT_HEIGHTS, foot_contacts

__all__ = ["FitConfig", "TerrainFit", "SegmentFit", "sole_points", "fit_contacts", "canonical_frame",
           "to_frame", "bilinear_setup", "sample_matrix", "sample_heights", "energy_terms", "search_patches",
           "refine_patch", "contact_error_cm", "fit_segment", "terrain_contacts", "SOLE_HEIGHTS", "clean_contacts"]

SOLE_HEIGHTS = np.asarray(SMPL_FOOT_HEIGHTS, dtype=np.float64)
_L_HIP, _R_HIP, _L_SHO, _R_SHO = 1, 2, 16, 17


@dataclass
class FitConfig:
    """Options of the terrain fit (see the module doc for the formulas)."""

    w_contact: float = 0.1
    w_penetration: float = 1.0
    w_jump: float = 1.0
    jump_margin: float = 0.3
    jump_on: str = "airborne"  # or "swing" (PFNN)
    penetration_on: str = "swing"  # or "all"
    reduce: str = "mean"  # or "sum"
    top_k: int = 3
    chunk: int = 4096
    contact_speed: float = 0.25  # m/s, fitting contacts
    clean_radius: float = 0.08  # m, see clean_contacts (0 disables)
    clean_tol: float = 0.02  # m
    rbf_smoothing: float = 1e-4
    rbf_bin: float = 0.04  # m
    refine: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TerrainFit:
    """One fitted patch: the database row, its energies and the refined heights."""

    patch_index: int
    source: str
    energy: float
    terms: dict
    offset: float
    patch: np.ndarray  # (S, S) float32, offset and refinement included
    err_before_cm: float
    err_after_cm: float


@dataclass
class SegmentFit:
    """A segment in its patch frame with its best terrains (best first)."""

    clip: MotionClip  # the segment in the patch frame
    soles: np.ndarray  # (T, 4, 3) sole points in the patch frame
    contacts: np.ndarray  # (T, 4) fitting contacts
    fits: list[TerrainFit]
    centre: tuple[float, float]
    yaw: float
    z0: float
    coverage: float
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- motion side


def sole_points(clip_or_positions) -> np.ndarray:
    """(T, 4, 3) heel L, heel R, toe L, toe R sole points (joint minus its height above the sole)."""
    pos = clip_or_positions.global_positions() if isinstance(clip_or_positions, MotionClip) else clip_or_positions
    feet = np.array(pos[:, list(CONTACT_JOINTS)], dtype=np.float64)
    feet[..., 2] -= SOLE_HEIGHTS
    return feet


def fit_contacts(soles: np.ndarray, fps: float, speed: float = 0.25) -> np.ndarray:
    """(T, 4) speed-only contacts (``foot_contacts`` with no height test), ``speed`` in m/s."""
    return foot_contacts(soles, fps, ground=0.0, heights=(0, 0, 0, 0), height_tol=np.inf, speed=speed / 30.0)


def clean_contacts(soles: np.ndarray, contacts: np.ndarray, radius: float = 0.08, tol: float = 0.02) -> np.ndarray:
    """Drop contact samples standing above another contact of the same point nearby.

    A contact sample of a foot point is dropped when a contact sample of the same point less
    than ``radius`` away horizontally is more than ``tol`` lower: a heel lifting while the toes
    still stand (slow, so speed-only contacts keep it), or the crouch before a jump in place. No
    terrain can meet both heights at one spot, and the lower one is where the ground is.
    """
    c = np.asarray(contacts, dtype=float).copy()
    for k in range(c.shape[1]):
        idx = np.flatnonzero(c[:, k] > 0.5)
        if len(idx) < 2:
            continue
        p = soles[idx, k]
        d = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=-1)
        lower = (d < radius) & (p[None, :, 2] < p[:, None, 2] - tol)
        c[idx[lower.any(axis=1)], k] = 0.0
    return c


def canonical_frame(clip: MotionClip, positions: np.ndarray | None = None) -> tuple[tuple[float, float], float]:
    """(centre xy, yaw): the mean pelvis xy and the mean facing angle of a segment."""
    pos = clip.global_positions() if positions is None else positions
    across = (pos[:, _L_SHO] - pos[:, _R_SHO]) + (pos[:, _L_HIP] - pos[:, _R_HIP])
    fwd = np.cross(across, np.array([0.0, 0.0, 1.0]))[:, :2]
    n = np.linalg.norm(fwd, axis=-1, keepdims=True)
    fwd = (fwd / np.maximum(n, 1e-9)).mean(0)
    yaw = math.atan2(fwd[1], fwd[0]) if np.linalg.norm(fwd) > 1e-6 else 0.0
    c = clip.root_pos[:, :2].mean(0)
    return (float(c[0]), float(c[1])), float(yaw)


def to_frame(clip: MotionClip, centre, yaw: float, z0: float = 0.0) -> MotionClip:
    """The clip expressed in a frame at (centre, z0) turned by ``yaw``: p' = Rz(-yaw) (p - (cx, cy, z0))."""
    r = yaw_matrix(-yaw)
    out = clip.copy()
    out.root_pos = (clip.root_pos - np.array([centre[0], centre[1], z0])) @ r.T
    rot = clip.local_rot.copy()
    rot[:, 0] = r @ rot[:, 0]
    out.local_rot = rot
    return out


# --------------------------------------------------------------------------- patch side


def bilinear_setup(xy: np.ndarray, size: int, cell: float):
    """Corner flat indices (M, 4), weights (M, 4) float32 and inside (M,) for points xy (M, 2)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    half = (size - 1) / 2.0
    jf = xy[:, 0] / cell + half
    i_f = xy[:, 1] / cell + half
    inside = (jf >= 0) & (jf <= size - 1) & (i_f >= 0) & (i_f <= size - 1)
    jf = np.clip(jf, 0, size - 1)
    i_f = np.clip(i_f, 0, size - 1)
    j0 = np.minimum(np.floor(jf).astype(np.int64), size - 2)
    i0 = np.minimum(np.floor(i_f).astype(np.int64), size - 2)
    a, b = jf - j0, i_f - i0
    idx = np.stack([i0 * size + j0, i0 * size + j0 + 1, (i0 + 1) * size + j0, (i0 + 1) * size + j0 + 1], axis=1)
    w = np.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], axis=1).astype(np.float32)
    return idx, w, inside


def sample_heights(heights: np.ndarray, xy: np.ndarray, cell: float) -> np.ndarray:
    """Bilinear heights of one (S, S) or many (N, S, S) patches at xy (M, 2) (clamped at the edge)."""
    h = np.asarray(heights)
    single = h.ndim == 2
    h = h[None] if single else h
    idx, w, _ = bilinear_setup(xy, h.shape[-1], cell)
    flat = h.reshape(h.shape[0], -1)
    out = (flat[:, idx] * w).sum(-1)
    return out[0] if single else out


def sample_own_heights(heights: np.ndarray, xy: np.ndarray, cell: float) -> np.ndarray:
    """Bilinear heights of N patches (N, S, S), each at its own points xy (N, ..., 2) -> (N, ...)."""
    h = np.asarray(heights)
    n = len(h)
    idx, w, _ = bilinear_setup(xy, h.shape[-1], cell)
    owner = np.repeat(np.arange(n), len(idx) // n)[:, None]
    out = (h.reshape(n, -1)[owner, idx].astype(np.float32) * w).sum(-1)
    return out.reshape(np.shape(xy)[:-1])


def _weights(mask: np.ndarray, how: str) -> np.ndarray:
    """float32 (M,) weights that turn ``v @ w`` into the mean (or sum) over the masked samples."""
    k = int(mask.sum())
    w = mask.astype(np.float32)
    return w / k if (how == "mean" and k) else w


def energy_terms(h: np.ndarray, f: np.ndarray, contact: np.ndarray, airborne: np.ndarray,
                 cfg: FitConfig = FitConfig(), valid: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """E_fit terms of N candidate terrains, h (N, M) heights under the M samples with sole heights f (M,).

    contact (M,): contact samples; airborne (M,): samples of frames with no contact; valid (M,):
    samples to use (default all). Returns offset, contact, penetration, jump, total (each (N,)).
    Masked means are matrix-vector products, so the cost is a few passes over (N, M).
    """
    h = np.asarray(h, dtype=np.float32)
    f = np.asarray(f, dtype=np.float32)
    valid = np.ones(h.shape[1], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    contact = np.asarray(contact, dtype=bool) & valid
    airborne = np.asarray(airborne, dtype=bool) & valid
    if contact.any():
        wc = _weights(contact, "mean")
        offset = (float(f @ wc) - h @ wc).astype(np.float64)  # mean(f - h) over the contacts
    elif valid.any():
        offset = (f[None, valid] - h[:, valid]).min(axis=1).astype(np.float64)
    else:
        offset = np.zeros(h.shape[0])
    r = h + (offset.astype(np.float32)[:, None] - f[None, :])  # terrain above the sole (> 0: foot below)
    tmp = np.empty_like(r)
    np.square(r, out=tmp)
    e_c = (tmp @ _weights(contact, cfg.reduce)).astype(np.float64)
    pen_mask = valid & (~contact if cfg.penetration_on == "swing" else np.ones_like(valid))
    np.maximum(r, 0, out=tmp)
    np.square(tmp, out=tmp)
    e_p = (tmp @ _weights(pen_mask, cfg.reduce)).astype(np.float64)
    jump_mask = airborne if cfg.jump_on == "airborne" else (valid & ~contact)
    if jump_mask.any():
        np.negative(r, out=tmp)
        tmp -= np.float32(cfg.jump_margin)  # (f - l) - (h + o)
        np.maximum(tmp, 0, out=tmp)
        np.square(tmp, out=tmp)
        e_j = (tmp @ _weights(jump_mask, cfg.reduce)).astype(np.float64)
    else:
        e_j = np.zeros(h.shape[0])
    total = cfg.w_contact * e_c + cfg.w_penetration * e_p + cfg.w_jump * e_j
    return {"offset": offset, "contact": e_c, "penetration": e_p, "jump": e_j, "total": total}


def sample_matrix(xy: np.ndarray, size: int, cell: float):
    """Bilinear sampling as a matrix: (pixel indices U, weights (U, M) float32, inside (M,)).

    The heights of all M samples under patches ``flat`` (N, size * size) are
    ``flat[:, pixels] @ weights``; only the U distinct corner pixels are read (a standing foot
    reuses the same few pixels for many frames).
    """
    idx, w, inside = bilinear_setup(xy, size, cell)
    pixels, inv = np.unique(idx, return_inverse=True)
    mat = np.zeros((len(pixels), idx.shape[0]), dtype=np.float32)
    np.add.at(mat, (inv.reshape(idx.shape), np.repeat(np.arange(idx.shape[0])[:, None], 4, axis=1)), w)
    return pixels, mat, inside


def search_patches(heights: np.ndarray, xy: np.ndarray, f: np.ndarray, contact: np.ndarray, airborne: np.ndarray,
                   cfg: FitConfig = FitConfig(), cell: float | None = None) -> tuple[np.ndarray, dict]:
    """Brute force over all patches (N, S, S): indices of the ``top_k`` lowest E_fit and their terms.

    Per chunk of ``cfg.chunk`` patches: one gather of the distinct corner pixels and one
    (chunk, U) @ (U, M) product give the heights under every sample (``sample_matrix``).
    """
    from scenic_usd.data.patches import PATCH_CELL

    cell = PATCH_CELL if cell is None else cell
    n, size = heights.shape[0], heights.shape[-1]
    pixels, mat, inside = sample_matrix(xy, size, cell)
    flat = heights.reshape(n, size * size)
    totals = np.empty(n, dtype=np.float64)
    chunk = max(int(cfg.chunk), 1)
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        h = np.asarray(flat[a:b][:, pixels], dtype=np.float32) @ mat
        totals[a:b] = energy_terms(h, f, contact, airborne, cfg, inside)["total"]
    k = min(int(cfg.top_k), n)
    top = np.argpartition(totals, k - 1)[:k] if k < n else np.arange(n)
    top = top[np.argsort(totals[top], kind="stable")]
    h_top = np.asarray(flat[top][:, pixels], dtype=np.float32) @ mat
    terms = energy_terms(h_top, f, contact, airborne, cfg, inside)
    terms["inside"] = inside
    return top, terms


def refine_patch(patch: np.ndarray, xy_c: np.ndarray, residual: np.ndarray, cell: float,
                 smoothing: float = 1e-4, bin_size: float = 0.04) -> np.ndarray:
    """``patch`` plus a linear-kernel RBF through the contact residuals (binned); float32 (S, S)."""
    from scipy.interpolate import RBFInterpolator

    from scenic_usd.data.patches import pixel_centres

    p = np.asarray(patch, dtype=np.float64)
    if len(xy_c) == 0:
        return p.astype(np.float32)
    key = np.floor(np.asarray(xy_c) / bin_size).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    k = inv.max() + 1
    cnt = np.bincount(inv, minlength=k).astype(np.float64)
    cx = np.bincount(inv, xy_c[:, 0], k) / cnt
    cy = np.bincount(inv, xy_c[:, 1], k) / cnt
    cr = np.bincount(inv, residual, k) / cnt
    size = p.shape[0]
    u = pixel_centres(size, cell)
    gx, gy = np.meshgrid(u, u)  # gx[i, j] = x_j, gy[i, j] = y_i
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    if k == 1:
        corr = np.full(len(pts), cr[0])
    else:
        rbf = RBFInterpolator(np.column_stack([cx, cy]), cr, kernel="linear", smoothing=smoothing, degree=0)
        corr = rbf(pts)
    return (p + corr.reshape(size, size)).astype(np.float32)


def contact_error_cm(patch: np.ndarray, xy: np.ndarray, f: np.ndarray, cell: float) -> float:
    """Mean |f - h| (cm) of sole heights f at points xy over a patch; nan for no points."""
    if len(xy) == 0:
        return float("nan")
    return float(100.0 * np.abs(sample_heights(patch, xy, cell) - np.asarray(f)).mean())


def terrain_contacts(clip: MotionClip, patch: np.ndarray, cell: float, **opts) -> np.ndarray:
    """(T, 4) contacts of a clip (patch frame) against a patch: ``foot_contacts`` with that ground
    and the sole heights ``SOLE_HEIGHTS`` (3 cm height tolerance, 0.45 m/s by default)."""
    feet = clip.global_positions()[:, list(CONTACT_JOINTS)]
    opts.setdefault("heights", tuple(SOLE_HEIGHTS))
    return foot_contacts(feet, clip.fps, ground=lambda xy: sample_heights(patch, xy, cell), **opts)


# --------------------------------------------------------------------------- the whole fit


def fit_segment(clip: MotionClip, heights: np.ndarray, cfg: FitConfig = FitConfig(), cell: float | None = None,
                sources: np.ndarray | None = None, contacts: np.ndarray | None = None) -> SegmentFit:
    """Fit the patches ``heights`` (N, S, S) to a segment: canonical frame, search, refinement."""
    from scenic_usd.data.patches import PATCH_CELL

    cell = PATCH_CELL if cell is None else cell
    pos = clip.global_positions()
    centre, yaw = canonical_frame(clip, pos)
    soles_w = sole_points(pos)
    if contacts is None:
        c = fit_contacts(soles_w, clip.fps, cfg.contact_speed)
        if cfg.clean_radius > 0:
            c = clean_contacts(soles_w, c, cfg.clean_radius, cfg.clean_tol)
    else:
        c = np.asarray(contacts, dtype=float)
    cb = c > 0.5
    z0 = float(soles_w[..., 2][cb].mean()) if cb.any() else float(soles_w[..., 2].min())
    seg = to_frame(clip, centre, yaw, z0)
    soles = sole_points(seg)
    t = soles.shape[0]
    xy = soles[..., :2].reshape(-1, 2)
    f = soles[..., 2].reshape(-1)
    contact = cb.reshape(-1)
    airborne = np.repeat(~cb.any(axis=1), 4)
    top, terms = search_patches(heights, xy, f, contact, airborne, cfg, cell)
    inside = terms["inside"]
    cin = contact & inside
    fits = []
    for r, pi in enumerate(top):
        base = np.asarray(heights[pi], dtype=np.float32) + np.float32(terms["offset"][r])
        before = contact_error_cm(base, xy[cin], f[cin], cell)
        if cfg.refine and cin.any():
            resid = f[cin] - sample_heights(base, xy[cin], cell)
            patch = refine_patch(base, xy[cin], resid, cell, cfg.rbf_smoothing, cfg.rbf_bin)
        else:
            patch = base
        after = contact_error_cm(patch, xy[cin], f[cin], cell)
        fits.append(TerrainFit(
            patch_index=int(pi), source=str(sources[pi]) if sources is not None else "",
            energy=float(terms["total"][r]),
            terms={k: float(terms[k][r]) for k in ("contact", "penetration", "jump")},
            offset=float(terms["offset"][r]), patch=patch, err_before_cm=before, err_after_cm=after))
    return SegmentFit(seg, soles, c, fits, centre, yaw, z0, float(inside.mean()) if len(inside) else 0.0,
                      {"frames": t, "contact_samples": int(contact.sum()), "airborne_frames": int((~cb.any(1)).sum())})
