"""Test-time guidance of the final x0 (SCENIC section 3.4): physics and smoothness.

After the last denoising step, x0 is refined by gradient steps (Adam, ``steps`` = 12 of
``lr`` = 0.085 in normalised-feature units) on the *future* frames only, minimising

    loss = physics_weight (3) * (contact + penetration) + smooth_weight (50) * smoothness

with positions in metres and one frame as the time unit:

* contact: for every foot joint in contact (labels taken from x0 before the Adam steps and
  held fixed: the pipeline's ``contact_fn`` cleans the model's contact channel as the
  finished motion's labels are, ``body.footlock.clean_contacts``; else channel > 0.5), its velocity between consecutive frames should be
  zero and its height above the surface should be its standing height (heel 7 cm, toe 2 cm:
  ``foot_heights``); mean of squared velocity + squared height error over contact feet.
* penetration: body points (joints and proxy surface points) below the surface:
  mean of ``relu(h(x, y) - z)^2`` where the depth is at most ``max_depth`` (0.5 m; deeper points
  are taken to be under another storey, as ``SurfaceField.penetration_depth`` does). Only the
  points within ``active_margin`` (10 cm) above the surface in the smoothed x0 are posed at each
  step (``ActivePoints``: a walking body's soles, not its head): on the sample stages' 56
  segments the guided motion's terms were those of posing all 300 points to 5 digits, at 0.7 of
  the cost.
* smoothness: mean squared joint acceleration (second differences over frames, including the
  last seed frames so the junction is smooth).
* goal (only for a segment that arrives at a goal, ``goal_fn``): squared horizontal distance
  of the root from the goal plus ``1 - cos`` of the heading error, at the arrival frame
  (``goal_loss``), weighted by ``goal_weight`` (30). The network lands near its canonical
  goal, not on it (13.8 cm off on the test split without this term); the goal term puts the
  arrival frame on it, and the smoothness term spreads the correction over the frames before.

After every Adam step a light Whittaker smoothing of the pose channels (``project_lambda`` =
0.3, the smoother below) projects the iterate back towards smooth motion: a proximal step on
the smoothness term, which plain gradient steps on it reach only slowly (the joint jerk needed
40 steps to come down to 116 m/s^3; 20 steps alone left 144). With it (at 0.09 then), 20 steps
did the work of 40 at half the cost (24 test windows + the flat, stairs and rough samples, against 40 steps:
jerk 116 -> 106, ground truth 105; contact distance 1.38 -> 1.30 cm; penetration 5.21 -> 5.57
cm, ground truth 5.24; skate 0.69 -> 0.77 cm, motion matching 1.04), and guidance went from a
quarter of generation's time to an eighth; 12 larger steps with a stronger projection now do
the work of those 20 (``GuidanceConfig``).

Around the Adam steps, a Whittaker-Henderson smoother (``temporal_smooth``: the minimiser of
||x - x0||^2 + lambda ||second differences of x||^2 over the future frames, solved exactly) runs
on the pose channels (joint rotations and root position; the pipeline says which), before and
after: before, because the network's x0 carries frame-to-frame noise that 40 Adam steps cannot
remove (its joint jerk was 6x the ground truth's after guidance alone); after, because Adam's
fixed-size steps leave noise of their own. lambda = 3 (``smooth_lambda``) brought the jerk on
12 test windows from 1557 to 105 m/s^3 and the contact distance from 3.7 to 2.0 cm.

The surface is any differentiable ``height_fn(xy (B, ..., 2)) -> (B, ...)``: the pipeline passes
``FramedPatch.sample`` (bilinear over a raster of the ``SurfaceField``, read in the segment's
canonical frame), since the field itself is numpy. ``decode_fn(x0) -> (joints (B, N, 22, 3),
points (B, N, P, 3), contacts (B, N, 4))`` maps features to positions in the frame the surface
is read in; this module knows nothing of the feature layout.

How a step's gradient is computed (``_step_gradient``): the contact, penetration and smoothness
terms come with their gradients in closed form (``physics_terms``; the loss functions above are
their definitions, and a test holds one to the other), and the surface's slope with its heights
(``sample_with_slope``). A decoder that offers ``with_pullback`` (``model.pipeline.GuidanceDecoder``)
pulls those gradients back through the decoding by hand (the adjoints of the proxy points, the
forward kinematics and the 6D rotations), so a step builds no autograd graph; any other decoder
is differentiated by autograd. The goal and extra terms keep autograd (a few small ops). On the
sample stages' 56 captured segments the two ways agree to 6e-5 (normalised units), and a
guidance pass costs about 0.7x what autograd through every term did (98 -> 65-68 ms a segment).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from typing import Callable

import torch
import torch.nn.functional as F

from scenic_usd.body.skeleton import FOOT_JOINTS


@dataclass
class GuidanceConfig:
    physics_weight: float = 3.0
    smooth_weight: float = 50.0
    # 12 x 0.085 with a smoothing projection of 0.3 after each step (module doc): the effect of
    # 20 x 0.05 with 0.09 at 0.6 of the cost. A/B on 40 test windows x 3 and the flat and stairs
    # samples (2026-12-18): FID 17.1 / 16.5, contact 0.98 / 1.00 cm, skate 0.536 / 0.537 cm, jerk
    # 89 / 89, penetration 4.37 / 4.44 cm; stairs contact 1.82 / 2.21 cm. With the projection left
    # at 0.09, 12 steps had left the jerk at 104 and 8 at 166: the larger steps need the stronger
    # projection. (Before the projection, 40 x 0.04 had replaced 20 x 0.01: on a 5 x 15 cm stair
    # the median contact-foot gap fell from 4.8-7.1 cm to 2.6-3.5 cm.)
    steps: int = 12
    lr: float = 0.085
    smooth_lambda: float = 3.0  # Whittaker smoothing of the pose channels before and after (0: off)
    # The same for the sit / lie segments of the interaction model, whose raw x0 jitters most
    # where the truth is still (a seated hold): on 20 interaction test windows, lambda 3 / 20 /
    # 60 / 150 / 400 / 1000 gave FID 73.6 / 42.8 / 32.0 / 27.1 / 25.0 / 26.5, text accuracy 0.21 /
    # 0.56 / 0.66 / 0.75 / 0.81 / 0.82, object penetration 0.94 / 0.81 / 0.76 / 0.67 / 0.59 /
    # 0.55 cm, success 0.70 / 0.65 / 0.70 / 0.65 / 0.70 / 0.70. The navigation model gains
    # nothing from more (60 test windows, lambda 3 / 20 / 60: FID 17.2 / 15.2 / 16.2, text
    # accuracy 0.52 / 0.48 / 0.52) and its jerk falls below the ground truth's (88 -> 44 m/s^3).
    interaction_smooth_lambda: float = 400.0
    # The sit / lie segments keep the earlier 20 x 0.05 with a projection of 0.09: with 12 x 0.085
    # and 0.3 the sit acceptance test's third seed (tests/test_generate_sit.py) left a 3.5 cm
    # contact gap with the seat (its bar is 3).
    interaction_steps: int = 20
    interaction_lr: float = 0.05
    interaction_project_lambda: float = 0.09
    project_lambda: float = 0.3  # the same smoothing, lighter, after every Adam step (0: off)
    contact_threshold: float = 0.5
    max_depth: float = 0.5
    # the penetration term poses only the points this close above the surface (0: all of them)
    active_margin: float = 0.1
    goal_weight: float = 100.0
    enabled: bool = True

    def to_dict(self) -> dict:
        return asdict(self)

    def for_interaction(self) -> "GuidanceConfig":
        """The settings the interaction model's sit / lie segments run with: its own smoothing,
        steps, rate and projection (the ``interaction_*`` fields) in place of navigation's."""
        return replace(self, smooth_lambda=self.interaction_smooth_lambda, steps=self.interaction_steps,
                       lr=self.interaction_lr, project_lambda=self.interaction_project_lambda)


# Every loss is per window, (B,): a batch of samples is guided as if each ran alone (the
# total is their sum, so no window's terms are weighed by another's).


def foot_contact_loss(feet: torch.Tensor, contact: torch.Tensor, height_fn, foot_heights: torch.Tensor) -> torch.Tensor:
    """feet (B, N, 4, 3) world positions, contact (B, N, 4) 0/1 weights, foot_heights (4,) -> (B,)."""
    w = contact.to(feet)
    vel = (feet[:, 1:] - feet[:, :-1]).pow(2).sum(-1)  # (B, N-1, 4)
    wv = w[:, 1:] * w[:, :-1]
    ground = height_fn(feet[..., :2])
    dz = feet[..., 2] - ground - foot_heights.to(feet)
    denom = w.flatten(1).sum(1).clamp(min=1.0)
    return ((wv * vel).flatten(1).sum(1) + (w * dz.pow(2)).flatten(1).sum(1)) / denom


def penetration_loss(points: torch.Tensor, height_fn, max_depth: float = 0.5, active: "ActivePoints | None" = None
                     ) -> torch.Tensor:
    """points (B, ..., 3) -> (B,) mean squared depth below the surface (0 beyond ``max_depth``).
    With ``active``, points are that set's (B, M, 3) and the mean is over all ``active.count``
    points of the window (the others are taken to be above the surface)."""
    depth = height_fn(points[..., :2]) - points[..., 2]
    ok = (depth > 0) & (depth <= max_depth)
    sq = torch.where(ok, depth, torch.zeros_like(depth)).pow(2)
    if active is None:
        return sq.flatten(1).mean(1)
    return (sq * active.mask).sum(1) / active.count


def smoothness_loss(joints: torch.Tensor) -> torch.Tensor:
    """joints (B, N, J, 3) -> (B,) mean squared second difference over frames."""
    if joints.shape[1] < 3:
        return joints.new_zeros(joints.shape[0])
    acc = joints[:, 2:] - 2 * joints[:, 1:-1] + joints[:, :-2]
    return acc.pow(2).sum(-1).flatten(1).mean(1)


def goal_loss(root_xy: torch.Tensor, heading: torch.Tensor, target_xy: torch.Tensor, target_heading,
              heading_weight: float = 4.0) -> torch.Tensor:
    """root_xy (B, 2), heading (B,) at the arrival frame -> (B,) |xy - target|^2 (metres^2)
    + heading_weight (1 - cos(heading error)); 1 - cos is smooth through +-pi and ~ err^2 / 2
    near 0, so the weight 4 prices 0.05 rad like 7 cm (with 1, goals were met to 3 mm but
    headings only to 0.3 rad)."""
    d = (root_xy - target_xy.to(root_xy)).pow(2).sum(-1)
    return d + heading_weight * (1.0 - torch.cos(heading - torch.as_tensor(target_heading).to(heading)))


@dataclass
class ActivePoints:
    """The body points the penetration term looks at: ``index`` (B, M) into each window's
    flattened (frames x points) grid, ``mask`` (B, M) 1 where an index is real (rows are padded to
    the longest), ``count`` the points per window in all (frames ``first:`` x points)."""

    index: torch.Tensor
    mask: torch.Tensor
    count: int

    @classmethod
    def near_surface(cls, points: torch.Tensor, height_fn, first: int, margin: float, max_depth: float
                     ) -> "ActivePoints":
        """The points (B, N, P, 3) of frames ``first:`` that are less than ``margin`` above the
        surface (and not under another storey): a walking body's soles, not its head. Points
        higher up do not reach the surface in the guidance's small steps (its test and the
        sample stages' segments check that the guided result is that of all points)."""
        b, n, p, _ = points.shape
        depth = height_fn(points[..., :2]) - points[..., 2]
        near = (depth > -margin) & (depth <= max_depth + margin)
        near[:, :first] = False
        flat = near.flatten(1)
        counts = flat.sum(1)
        m = max(int(counts.max()), 1)
        # each row's active indices first, in order, padded with index 0 (masked out); by nonzero,
        # not a sort of every flag (10x the cost)
        rows, cols = flat.nonzero(as_tuple=True)
        slot = torch.arange(len(rows), device=points.device) - (counts.cumsum(0) - counts)[rows]
        index = torch.zeros(b, m, dtype=torch.long, device=points.device)
        index[rows, slot] = cols
        mask = (torch.arange(m, device=points.device)[None] < counts[:, None]).to(points.dtype)
        return cls(index, mask, (n - first) * p)


def _height_and_slope(height_fn, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Heights (B, M) and their gradient (B, M, 2) at xy (B, M, 2). A ``HeightPatch.sample`` (any
    bound ``sample`` whose object has ``sample_with_slope``) gives both in closed form; any other
    height function is differentiated by one backward through it (each point's height depends
    on its own xy only)."""
    closed = getattr(getattr(height_fn, "__self__", None), "sample_with_slope", None)
    if closed is not None:
        return closed(xy.detach())
    with torch.enable_grad():
        q = xy.detach().requires_grad_(True)
        h = height_fn(q)
        (slope,) = torch.autograd.grad(h.sum(), q, allow_unused=True)
    return h.detach(), (torch.zeros_like(q) if slope is None else slope)


@lru_cache(maxsize=4)
def _foot_index(device) -> torch.Tensor:
    return torch.tensor(FOOT_JOINTS, device=device)


def physics_terms(joints, points, contact, foot_heights, height_fn, max_depth: float, first: int,
                  active: "ActivePoints | None"):
    """The contact, penetration and smoothness terms (``foot_contact_loss``,
    ``penetration_loss``, ``smoothness_loss``: the definitions) and their gradients, in closed
    form: they are sums of squares of differences and of heights, whose derivatives are a few
    elementwise products (and the surface's slope).

    joints (B, N, J, 3) from two frames before ``first`` (the smoothness term's reach), points
    (B, M, 3) (``active``'s) or (B, N, P, 3). Returns ((contact, penetration, smoothness), each
    (B,), (d contact / d joints, d penetration / d points, d smoothness / d joints)), the
    gradients shaped as joints and points."""
    b = joints.shape[0]
    feet_index = _foot_index(joints.device)
    feet = joints[:, first:].index_select(2, feet_index)  # (B, n, 4, 3)
    pts = points if active is not None else points[:, first:].reshape(b, -1, 3)
    h, slope = _height_and_slope(height_fn, torch.cat([feet.reshape(b, -1, 3), pts], 1)[..., :2])
    nf = feet.shape[1] * feet.shape[2]
    # contact: velocity of feet in contact on consecutive frames, and their height error
    w = contact[:, first:].to(feet)
    step = torch.diff(feet, dim=1)
    wv = w[:, 1:] * w[:, :-1]
    dz = feet[..., 2] - h[:, :nf].reshape(w.shape) - foot_heights.to(feet)
    wdz = w * dz
    denom = w.flatten(1).sum(1).clamp(min=1.0)
    wstep = wv[..., None] * step
    c = ((wstep * step).flatten(1).sum(1) + (wdz * dz).flatten(1).sum(1)) / denom
    # d/d feet: -2 D1^T (wv step) for the velocities (D1: the frame difference), 2 w dz (-slope, 1)
    g_feet = -2 * torch.diff(F.pad(wstep, (0, 0, 0, 0, 1, 1)), dim=1)
    g_feet = g_feet + 2 * torch.cat([-wdz[..., None] * slope[:, :nf].reshape(w.shape + (2,)), wdz[..., None]], -1)
    g_contact = torch.zeros_like(joints)
    g_contact[:, first:].index_add_(2, feet_index, g_feet / denom[:, None, None, None])
    # penetration: depth below the surface, up to max_depth (deeper: another storey)
    depth = h[:, nf:] - pts[..., 2]
    d = depth * ((depth > 0) & (depth <= max_depth))
    weight = active.mask / active.count if active is not None else 1.0 / d.shape[1]
    wd = d * weight
    p = (wd * d).sum(1)
    g_pen = 2 * torch.cat([wd[..., None] * slope[:, nf:], -wd[..., None]], -1)
    if active is None:  # all points: the frames before ``first`` get none
        g_pen = torch.cat([torch.zeros_like(points[:, :first]), g_pen.reshape(points[:, first:].shape)], 1)
    # smoothness: squared second differences of all joints over frames; d/d joints 2 D2^T acc
    lo = max(first - 2, 0)
    if joints.shape[1] - lo >= 3:
        acc = torch.diff(joints[:, lo:], n=2, dim=1)
        count = acc.shape[1] * acc.shape[2]
        sm = acc.pow(2).flatten(1).sum(1) / count
        g_smooth = torch.diff(F.pad(acc * (2.0 / count), (0, 0, 0, 0, 2 + lo, 2)), n=2, dim=1)
    else:
        sm, g_smooth = joints.new_zeros(b), torch.zeros_like(joints)
    return (c, p, sm), (g_contact, g_pen, g_smooth)


class _PhysicsTerms(torch.autograd.Function):
    """``physics_terms`` for autograd: its gradients, already computed, scaled by the upstream
    ones (a backward through the terms' ~40 slices and gathers cost more than the terms)."""

    @staticmethod
    def forward(ctx, joints, points, contact, foot_heights, height_fn, max_depth: float, first: int, active):
        terms, grads = physics_terms(joints, points, contact, foot_heights, height_fn, max_depth, first, active)
        ctx.save_for_backward(*grads)
        return terms

    @staticmethod
    def backward(ctx, gc, gp, gs):
        g_contact, g_pen, g_smooth = ctx.saved_tensors
        per = lambda g, t: g.reshape((-1,) + (1,) * (t.dim() - 1)) * t  # noqa: E731
        return per(gc, g_contact) + per(gs, g_smooth), per(gp, g_pen), None, None, None, None, None, None


def guidance_losses(x0, decode_fn, height_fn, foot_heights, contact, cfg: GuidanceConfig, first: int = 0,
                    goal_fn: Callable | None = None, active: ActivePoints | None = None) -> dict:
    """The losses on x0, each (B,) per window, and their weighted ``total`` summed over the
    batch; ``first`` = first frame included in the contact/penetration terms; ``goal_fn(x0)`` ->
    the goal term per window (e.g. ``goal_loss`` at the arrival frame; 0 for a window that does
    not arrive), or None. ``active``: penetration on those points only (``decode_fn(x,
    point_index)`` poses just them); the returned ``points`` are then those. The smoothness term
    reaches two frames before ``first`` (x0 should start there, as ``guide_x0``'s does)."""
    if active is None:
        joints, points, _ = decode_fn(x0)
    else:
        joints, points, _ = decode_fn(x0, active.index)
    c, p, s = _PhysicsTerms.apply(joints, points, contact, foot_heights, height_fn, cfg.max_depth, first, active)
    g = goal_fn(x0) if goal_fn is not None else x0.new_zeros(x0.shape[0])
    total = (cfg.physics_weight * (c + p) + cfg.smooth_weight * s + cfg.goal_weight * g).sum()
    return {"contact": c, "penetration": p, "smoothness": s, "goal": g, "total": total, "points": points}


class Adam:
    """Adam on one tensor, in place: the same arithmetic as ``torch.optim.Adam``'s single-tensor
    path (default betas, eps, no weight decay; the test checks it step by step). Its own because
    the first ``torch.optim.Optimizer`` a process builds imports ``torch._dynamo``: 2 s, once per
    ``generate`` process, for the few lines below."""

    def __init__(self, param: torch.Tensor, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        self.param, self.lr, self.betas, self.eps = param, lr, betas, eps
        self.m, self.v, self.t = torch.zeros_like(param), torch.zeros_like(param), 0

    @torch.no_grad()
    def step(self, grad: torch.Tensor) -> None:
        b1, b2 = self.betas
        self.t += 1
        self.m.lerp_(grad, 1 - b1)
        self.v.mul_(b2).addcmul_(grad, grad, value=1 - b2)
        denom = (self.v.sqrt() / (1 - b2 ** self.t) ** 0.5).add_(self.eps)
        self.param.addcdiv_(self.m, denom, value=-self.lr / (1 - b1 ** self.t))


@lru_cache(maxsize=16)
def _smoother(n: int, n_fixed: int, lam: float, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    # solved in float64 once, applied in the input's precision (the projection runs every Adam step)
    d = torch.diff(torch.eye(n, dtype=torch.float64), n=2, dim=0)
    q = lam * d.T @ d
    a = torch.eye(n, dtype=torch.float64) + q
    return torch.linalg.inv(a[n_fixed:, n_fixed:]).to(dtype), q[n_fixed:, :n_fixed].to(dtype)


def temporal_smooth(x: torch.Tensor, n_fixed: int, lam: float, dims: int | None = None) -> torch.Tensor:
    """Whittaker-Henderson smoothing over frames of x (B, N, D): frames ``n_fixed:`` of channels
    ``:dims`` become argmin ||y - x||^2 + lam ||D2 y||^2 with frames ``:n_fixed`` held as they are
    (so the junction with the seed is smooth too). Linear and exact for straight lines; lam = 0
    returns x. Other channels and the fixed frames are copied."""
    project = _projector(x[:, :n_fixed], x.shape[1] - n_fixed, lam, x.shape[2] if dims is None else dims)
    if project is None:  # nothing to smooth (lam 0, no free frames, under 3 frames)
        return x
    out = x.clone()
    project(out[:, n_fixed:])
    return out


def guide_x0(
    x0: torch.Tensor,
    decode_fn: Callable,
    height_fn: Callable,
    foot_heights: torch.Tensor,
    cfg: GuidanceConfig | None = None,
    n_fixed: int = 0,
    smooth_dims: int | None = None,
    goal_fn: Callable | None = None,
    contact_fn: Callable | None = None,
    extra_fn: Callable | None = None,
) -> torch.Tensor:
    """Refine x0 (B, N, D) by ``cfg.steps`` Adam steps on frames ``n_fixed:`` (the rest fixed),
    with ``temporal_smooth`` of channels ``:smooth_dims`` before and after (none when
    ``smooth_dims`` is None); ``goal_fn`` adds the goal term (see ``guidance_losses``);
    ``extra_fn(x, points) -> (B,)`` any further per-window term, weighted by the caller, given
    the world proxy points (B, N - n_fixed, P, 3) of the free frames posed for the other terms (the
    interaction model's collision with its object).

    The penetration term poses only the points less than ``cfg.active_margin`` above the surface
    in the smoothed x0 (``ActivePoints``; all of them when ``extra_fn`` needs them all):
    ``decode_fn(x, point_index)`` must then pose just those (``model.pipeline.decode_world``).

    The contact labels are read once from the smoothed x0 and held fixed:
    ``contact_fn(joints, contacts) -> (B, N, 4)`` 0/1 labels from its decoded joints and contact
    channel (the pipeline cleans them as the finished motion's are), else ``contacts >
    threshold``. Returns a new tensor (no grad).
    """
    cfg = cfg or GuidanceConfig()
    if not cfg.enabled or cfg.steps <= 0:
        return x0
    smooth = (lambda x: temporal_smooth(x, n_fixed, cfg.smooth_lambda, smooth_dims)) if smooth_dims else (lambda x: x)  # noqa: E731
    x0 = smooth(x0)
    lo = max(n_fixed - 2, 0)
    with torch.no_grad():
        joints, points, con = decode_fn(x0)
        contact = (contact_fn(joints, con) if contact_fn is not None else con > cfg.contact_threshold).to(x0)
        active = None
        if cfg.active_margin > 0 and extra_fn is None:
            active = ActivePoints.near_surface(points[:, lo:], height_fn, n_fixed - lo, cfg.active_margin,
                                               cfg.max_depth)
    fixed = x0[:, :n_fixed].detach()
    free = x0[:, n_fixed:].detach().clone()
    opt = Adam(free, lr=cfg.lr)
    # the proximal step on smoothness after each Adam step (module doc)
    project = _projector(fixed, free.shape[1], cfg.project_lambda, smooth_dims) if smooth_dims else None
    for _ in range(cfg.steps):
        # decode only from two frames before the free ones (the smoothness term's reach): the
        # seed frames before them add nothing but cost
        grad = _step_gradient(torch.cat([fixed, free], 1), lo, n_fixed, decode_fn, height_fn, foot_heights,
                              contact[:, lo:], cfg, active, goal_fn, extra_fn)
        opt.step(grad)
        if project is not None:
            project(free)
    return smooth(torch.cat([fixed, free], 1))


def _projector(fixed: torch.Tensor, n_free: int, lam: float, dims: int):
    """The smoother of ``temporal_smooth`` for free frames after ``fixed`` (B, n_fixed, D):
    ``project(free)`` writes it into free's channels ``:dims`` in place. The fixed frames' share is
    made once, so the guidance's projection after each Adam step is a product and a subtraction."""
    n_fixed = fixed.shape[1]
    n = n_fixed + n_free
    if lam <= 0 or n_free < 1 or n < 3:
        return None
    inv, q_fixed = (m.to(fixed.device) for m in _smoother(n, n_fixed, float(lam), fixed.dtype))
    pull = q_fixed @ fixed[..., :dims]  # (B, n_free, dims)

    def project(free: torch.Tensor) -> None:
        free[..., :dims] = inv @ (free[..., :dims] - pull)

    return project


def _step_gradient(x, lo, n_fixed, decode_fn, height_fn, foot_heights, contact, cfg, active, goal_fn, extra_fn):
    """d loss / d x[:, n_fixed:] for one guidance step. With a decoder that offers
    ``with_pullback`` (``model.pipeline.GuidanceDecoder``) the whole gradient is written out:
    the terms' closed forms pulled back through the decoding by hand, no autograd graph (a
    step's ~400 small ops were mostly autograd's bookkeeping); the goal and extra terms, small,
    keep autograd. Any other decoder: autograd through ``guidance_losses``."""
    first = n_fixed - lo
    with_pullback = getattr(decode_fn, "with_pullback", None)
    if with_pullback is None:
        with torch.enable_grad():
            free = x[:, n_fixed:].detach().requires_grad_(True)
            xg = torch.cat([x[:, :n_fixed], free], 1)
            terms = guidance_losses(xg[:, lo:], decode_fn, height_fn, foot_heights, contact, cfg, first=first,
                                    active=active)
            loss = terms["total"]
            if goal_fn is not None:
                loss = loss + cfg.goal_weight * goal_fn(xg).sum()
            if extra_fn is not None:
                loss = loss + extra_fn(xg, terms["points"][:, first:]).sum()
            (grad,) = torch.autograd.grad(loss, free)
        return grad
    joints, points, _, pullback = with_pullback(x[:, lo:], None if active is None else active.index)
    _, (g_contact, g_pen, g_smooth) = physics_terms(joints, points, contact, foot_heights, height_fn,
                                                    cfg.max_depth, first, active)
    g_joints = cfg.physics_weight * g_contact + cfg.smooth_weight * g_smooth
    g_points = cfg.physics_weight * g_pen
    g_free = None
    if goal_fn is not None or extra_fn is not None:
        with torch.enable_grad():
            free = x[:, n_fixed:].detach().requires_grad_(True)
            xg = torch.cat([x[:, :n_fixed], free], 1)
            leaves, loss = [free], xg.new_zeros(())
            if goal_fn is not None:
                loss = loss + cfg.goal_weight * goal_fn(xg).sum()
            if extra_fn is not None:
                leaves.append(points.detach().requires_grad_(True))
                loss = loss + extra_fn(xg, leaves[1][:, first:]).sum()
            grads = torch.autograd.grad(loss, leaves, allow_unused=True)
        g_free = grads[0]
        if extra_fn is not None and grads[1] is not None:
            g_points = g_points + grads[1]
    grad = pullback(g_joints, g_points)[:, first:]
    return grad if g_free is None else grad + g_free
