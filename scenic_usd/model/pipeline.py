"""Autoregressive rollout over a goal list: arbitrarily long motion from 40-frame windows.

The rollout is a loop over *segments*: 40-frame windows whose first ``k`` = 10 frames are the
last frames so far (the seed) and whose 30 others are new. ``ScenicPipeline.__call__`` keeps
what carries over between segments in a small :class:`RolloutState` and runs named steps on it:

1. ``start_state``: the first seed. The model's standing seed (the medoid standing window of
   its training data, ``scenic_usd.model.seed``) placed on the start, facing the start
   heading; or the last 10 frames of a seed motion given by the caller.
2. ``plan_subgoal``: where the segment aims. Along the path planned from where the character
   stands (``planner``, a ``scene.planner.NavGrid``: re-planned every segment), or along the
   straight line to the goal: one reach ahead (how far training windows with the nearest known
   text travel in 30 frames, ``ModelBundle.reach_for``, or ``RolloutConfig.reach_m``), facing
   the direction of travel, at the ground height there. When the goal itself is within reach
   (plus its tolerance) the segment is the goal's *final approach*: the sub-goal is the goal
   with its heading.
3. ``prepare_segment``: the window is canonicalised to the sub-goal (goal-centric model: a
   final approach then ends on the goal, as every training window ends on its canonical
   frame) or to its first frame with the sub-goal as the goal token (ablation); seed features,
   the per-frame text (ramped from the previous prompt over ``blend_frames``) and a
   ``HeightPatch`` (128 x 128 at 5 cm) of the surface around the segment.
4. ``denoise``: the sampler (DDPM over all the schedule's steps, or DDIM) with scene tokens
   re-sampled along each step's x0 root path (``scenic_usd.model.scene``); optional
   classifier-free guidance on text (``cfg_scale`` != 1: x0 = x0_u + s (x0_c - x0_u)); then the
   physics and smoothness guidance on the final x0 (``scenic_usd.diffusion.guidance``), with a
   goal term at the *arrival frame* of a final approach (the future frame nearest the goal).
5. ``accept_frames``: the 30 new frames are decoded to the world. If some come within the
   goal's ``tolerance_m`` (horizontal; for the last goal also ``heading_tolerance_deg``), the
   segment is cut at the arrival frame, the one closest to the goal (not the first inside the
   radius, which would leave every goal a tolerance away), and the next goal becomes active;
   only a final approach arrives, so a goal is never met in passing a tolerance away;
   after the last goal the rollout ends. Otherwise all 30 frames are kept. It also ends after
   ``max_segments``.
6. ``finish``: the contact clean-up (``scenic_usd.body.footlock``: labels with hysteresis and
   no state shorter than 6 frames, feet pinned by two-bone IK while in contact) on the whole
   motion, then the arrays.

Everything random comes from one ``torch.Generator`` seeded with ``seed``: the same inputs and
seed give the same motion. The number of denoising steps has one owner, :meth:`make_sampler`:
DDPM takes every step of the model's schedule, DDIM ``steps`` of them (default 20).

Speed: batch-1 sampling is latency-bound; callers on shared machines should run it with
``torch.set_num_threads(1)`` (with more torch threads than free cores, OpenMP spin-waiting can
make it 100x slower). ``benchmarks/bench_generate.py`` measures frames/s against the
denoiser-only bound.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
import torch

from scenic_usd.body import smpl_neutral
from scenic_usd.body.kinematics import forward_kinematics, forward_kinematics_with_pullback
from scenic_usd.body.proxy import (BodyProxy, point_slots, pose_points, pose_points_at, pose_points_at_with_pullback,
                                  surface_points)
from scenic_usd.body.skeleton import FOOT_JOINTS
from scenic_usd.body.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix, rotation_6d_to_matrix_with_pullback
from scenic_usd.diffusion.guidance import GuidanceConfig, goal_loss, guide_x0
from scenic_usd.diffusion.samplers import make_sampler, sample
from scenic_usd.errors import InputError
from scenic_usd.goal import Goal
from scenic_usd.model.bundle import ModelBundle, load_model
from scenic_usd.model.denoiser import Denoiser
from scenic_usd.model.features import (
    Frame,
    N_JOINTS,
    from_canonical,
    goal_vector,
    heading_from_6d,
    pack_features,
    rotate_6d_z,
    to_canonical,
    unpack_features,
    wrap_angle,
)
from scenic_usd.model.runtime import text_guided
from scenic_usd.model.scene import STEP_UP, FramedPatch, HeightPatch, SceneReader, root_path, straight_path
from scenic_usd.model.seed import arms_down_seed, place_seed
from scenic_usd.model.text import BLEND_FRAMES, TextBlendState, TextConditioner, blend_text_sequence
from scenic_usd.scene.surface import ground_height


@lru_cache(maxsize=1)
def body_constants() -> dict:
    """Standing pelvis height, foot joint heights above the sole, and coarse proxy points."""
    proxy = BodyProxy.build(segments=8)
    pts, idx = surface_points(smpl_neutral.GEOMS, spacing=0.08, seed=0)
    return {
        "pelvis_height": float(proxy.joints_rest[0, 2]),
        "foot_heights": torch.tensor(proxy.joints_rest[list(FOOT_JOINTS), 2], dtype=torch.float32),
        "points_local": torch.tensor(pts, dtype=torch.float32),
        "points_joint": torch.tensor(idx, dtype=torch.long),
    }


@dataclass
class RolloutConfig:
    sampler: str = "ddpm"  # "ddpm" (every step of the model's schedule) or "ddim"
    steps: int | None = None  # DDIM steps (default 20); DDPM: None or the schedule's own number
    eta: float = 0.0  # DDIM stochasticity
    max_segments: int = 40
    reach_m: float | None = None  # sub-goal spacing; None: from the bundle, per text
    heading_tolerance_deg: float = 45.0
    cfg_scale: float | None = None  # classifier-free text guidance; None: the model's own default (1: off)
    interaction_cfg_scale: float | None = None  # the same for the sit / lie model; None: its own default
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    foot_cleanup: bool = True  # contact hysteresis + foot pinning on the finished motion
    blend_frames: int = BLEND_FRAMES
    include_seed: bool = True  # the output starts with the 10 seed frames
    seed: int = 0


@dataclass
class ProgressEvent:
    segment: int  # 0-based segment being generated
    max_segments: int
    step: int  # denoising steps done in this segment (1..steps)
    steps: int
    frames: int  # frames generated so far (before this segment; of the first sample still running)
    goal_index: int
    samples: int = 1  # samples still running (``rollouts``: the batch of this segment)


@dataclass
class GenerationResult:
    """World motion, metres, Z up, at ``fps``."""

    root_pos: np.ndarray  # (T, 3) pelvis positions
    local_rot: np.ndarray  # (T, 22, 3, 3) local joint rotations
    contacts: np.ndarray  # (T, 4) 0/1: left heel, right heel, left toe, right toe
    texts: list[str]  # (T,) the prompt driving each frame
    goal_index: np.ndarray  # (T,) index of the goal active at each frame
    reached: list[bool]  # per goal
    segments: int
    n_seed: int  # leading frames that are the seed (0 when include_seed=False)
    fps: int = 30
    steps: int = 0  # denoising steps per segment

    @property
    def num_frames(self) -> int:
        return len(self.root_pos)


@dataclass
class RolloutState:
    """What carries over from one segment to the next: the frames so far (world; one chunk per
    accepted piece), the text ramp, the ground under the character and the goal progress."""

    pos: list[torch.Tensor]  # (F, 3) root positions
    rot: list[torch.Tensor]  # (F, 22, 6) local rotations, the root's in the world
    con: list[torch.Tensor]  # (F, 4) contact labels
    temb: list[torch.Tensor]  # (F, 64) the text vector each frame was made with
    goal_index: list[np.ndarray]  # (F,) the goal active at each frame
    texts: list[str]  # per frame
    blend: TextBlendState
    ground: float
    reached: list[bool]
    active: int = 0  # index of the goal being walked to
    segments: int = 0
    phase: int = -1  # a sit / lie goal's script phase (model.interaction), -1: walking (the navigation model)
    phase_segments: int = 0  # segments spent in that phase
    held: int = 0  # frames in a row the sit / lie goal's condition has held (seated, lying)
    text_ids: dict[str, int] = field(default_factory=dict)

    def text_id(self, text: str) -> int:
        return self.text_ids.setdefault(text, len(self.text_ids))

    @property
    def frames(self) -> int:
        return len(self.texts)

    def last(self, k: int, device) -> tuple[torch.Tensor, ...]:
        """The last ``k`` frames: root positions, rotations, contacts and text vectors."""
        return tuple(torch.cat(h)[-k:].to(device) for h in (self.pos, self.rot, self.con, self.temb))

    def append(self, pos, rot, con, temb, goal: int, text: str) -> None:
        n = len(pos)
        self.pos.append(pos.cpu())
        self.rot.append(rot.cpu())
        self.con.append(con.cpu())
        self.temb.append(temb.cpu())
        self.goal_index.append(np.full(n, goal, np.int64))
        self.texts.extend([text] * n)


@dataclass
class SubGoal:
    """Where one segment aims: world xy, support height, heading (radians)."""

    xy: torch.Tensor  # (2,)
    z: float
    heading: float
    final: bool  # the goal itself: this segment may arrive


@dataclass
class Segment:
    """One prepared window: its canonical frame and every conditioning input."""

    goal: Goal
    sub: SubGoal
    frame: Frame  # the window's canonical frame
    target: torch.Tensor  # (1, 5) the sub-goal (x, y, z, cos, sin) in ``frame``
    goal_vec: torch.Tensor | None  # the goal token (first-frame ablation), else None
    patch: HeightPatch
    seed_x: torch.Tensor  # (1, k, D) normalised seed features
    text: torch.Tensor  # (1, N, 64) per-frame text vectors
    text_ids: torch.Tensor  # (1, N - k) the new frames' text id
    emb: torch.Tensor  # (1, 64) the goal's text vector
    path: list[torch.Tensor]  # [root (1, N, 3), heading (1, N)] in ``frame``: the seed's, then a first guess
    # (a straight line to the sub-goal) where the scene tokens are read until the first x0 replaces it
    arrival: int | None = None  # the frame the guidance put on the goal (final approach only)
    parts: list["Segment"] = field(default_factory=list)  # a batch: the segments stacked in it (else empty)

    @property
    def rows(self) -> list["Segment"]:
        """The segments of this batch, one per row (a single segment is its own row)."""
        return self.parts or [self]


def stack_segments(segs: Sequence[Segment]) -> Segment:
    """Segments of several samples as one batch (B, ...): every tensor input stacked along the
    batch, the frames and height patches too; the segments themselves in ``parts``."""
    if len(segs) == 1:
        return segs[0]
    cat = lambda name: torch.cat([getattr(s, name) for s in segs])  # noqa: E731
    frame = Frame.cat([s.frame for s in segs])
    patch = HeightPatch.cat([s.patch for s in segs])
    goal_vec = None if segs[0].goal_vec is None else cat("goal_vec")
    path = [torch.cat([s.path[0] for s in segs]), torch.cat([s.path[1] for s in segs])]
    return Segment(segs[0].goal, segs[0].sub, frame, cat("target"), goal_vec, patch, cat("seed_x"), cat("text"),
                   cat("text_ids"), cat("emb"), path, parts=list(segs))


def warp_to_goal(pos: torch.Tensor, rot6d: torch.Tensor, goal_xy: torch.Tensor, goal_heading: float):
    """Root positions (M, 3) and rotations (M, 22, 6) of an arriving segment, bent so its last
    frame stands exactly on ``goal_xy`` facing ``goal_heading``: the remaining offset and yaw are
    added with a smoothstep weight from 0 at the first frame to 1 at the last (motion warping,
    Witkin and Popovic 1995). The guidance's goal term leaves a few millimetres and up to a
    few tenths of a radian (its Adam steps are bounded); only an arrival within the goal's
    tolerances is warped, so the correction stays that small."""
    m = len(pos)
    u = torch.linspace(0.0, 1.0, m + 1, device=pos.device)[1:]
    w = u * u * (3 - 2 * u)  # smoothstep: no jump at the segment's start
    dxy = goal_xy.to(pos) - pos[-1, :2]
    dh = wrap_angle(torch.tensor(goal_heading, device=pos.device) - heading_from_6d(rot6d[-1, 0]))
    # turn each frame about its own root by w * dh, then shift it by w * dxy: the last frame
    # pivots in place (its position is kept) and lands on the goal
    pivot = pos[-1, :2]
    rel = pos[:, :2] - pivot
    c, s_ = torch.cos(w * dh), torch.sin(w * dh)
    xy = pivot + torch.stack([c * rel[:, 0] - s_ * rel[:, 1], s_ * rel[:, 0] + c * rel[:, 1]], -1) + w[:, None] * dxy
    root = rotate_6d_z(rot6d[:, 0], w * dh)
    return torch.cat([xy, pos[:, 2:]], -1), torch.cat([root[:, None], rot6d[:, 1:]], 1)


def decode_pose(x0: torch.Tensor, frame: Frame, normalizer, local: bool = False):
    """Normalised features (B, N, D) -> root positions (B, N, 3), local rotation matrices (B, N, 22,
    3, 3) and contacts (B, N, 4): in the world, or in ``frame`` when ``local``. The pose alone,
    without the joints and points ``decode_world`` poses from it (what a segment's accepted frames
    keep)."""
    rot6d, pos, con = unpack_features(normalizer.denormalize(x0))
    if not local:
        pos, rot6d = from_canonical(pos, rot6d, frame)
    return pos, rotation_6d_to_matrix(rot6d), con


def decode_world(x0: torch.Tensor, frame: Frame, normalizer, local: bool = False, point_index=None):
    """Normalised features (B, N, D) -> joints (B, N, 22, 3), proxy points (B, N, P, 3), contacts,
    root positions and local rotation matrices: in the world, or in ``frame`` when ``local``.
    ``point_index`` (B, M): only those points of each window's flattened (N x P) grid, (B, M, 3)
    (``body.proxy.pose_points_at``; the guidance's active set)."""
    pos, mats, con = decode_pose(x0, frame, normalizer, local)
    joints, grot = forward_kinematics(pos, mats)
    bc = body_constants()
    local_pts, owner = bc["points_local"].to(x0), bc["points_joint"].to(x0.device)
    if point_index is None:
        pts = pose_points(local_pts, owner, grot, joints)
    else:
        pts = pose_points_at(local_pts, owner, grot, joints, point_index)
    return joints, pts, con, pos, mats


class GuidanceDecoder:
    """The final-step guidance's decoding: normalised features (B, N, D) -> joints (B, N, 22, 3),
    proxy points and contacts in the segment's canonical frame (``decode_world(local=True)``),
    as a ``decode_fn``; and ``with_pullback(x, point_index)``, the same with the decoding's
    gradient written out, ``pullback(g_joints, g_points) -> g_x``: the adjoints of the proxy
    points, forward kinematics and the 6D rotations, so a guidance step builds no autograd
    graph (``diffusion.guidance``). ``point_index`` None: all points, (B, N, P, 3)."""

    def __init__(self, frame: Frame, normalizer):
        self.frame, self.normalizer = frame, normalizer
        self._slots = None  # (point_index, body.proxy.point_slots of it)

    def __call__(self, x0: torch.Tensor, point_index=None):
        return decode_world(x0, self.frame, self.normalizer, True, point_index)[:3]

    def with_pullback(self, x0: torch.Tensor, point_index=None):
        b, n = x0.shape[:2]
        rot6d, pos, con = unpack_features(self.normalizer.denormalize(x0))
        mats, rot_pullback = rotation_6d_to_matrix_with_pullback(rot6d)
        joints, grot, fk_pullback = forward_kinematics_with_pullback(pos, mats)
        bc = body_constants()
        local_pts = bc["points_local"].to(x0)
        index = point_index
        if index is None:
            index = torch.arange(n * len(local_pts), device=x0.device).expand(b, -1)
        if self._slots is None or self._slots[0] is not point_index:  # one choice of points a guidance pass
            self._slots = (point_index, point_slots(local_pts, bc["points_joint"], index, grot.shape[:3], grot))
        pts, pts_pullback = pose_points_at_with_pullback(local_pts, bc["points_joint"], grot, joints, index,
                                                         self._slots[1])
        if point_index is None:
            pts = pts.reshape(b, n, len(local_pts), 3)
        std = self.normalizer.std.to(x0)

        def pullback(g_joints: torch.Tensor, g_points: torch.Tensor) -> torch.Tensor:
            g_rot, g_pos = pts_pullback(g_points)
            g_root, g_local = fk_pullback(g_joints + g_pos, g_rot)
            g6 = rot_pullback(g_local)
            return torch.cat([g6.flatten(-2), g_root, torch.zeros_like(con)], -1) * std

        return joints, pts, con, pullback


FOOT_PROBE_M = 0.1  # the ground below a foot joint is looked for from this far above it
CONTACT_MIN_RUN = 6  # frames: the shortest contact state the clean-up keeps (see ScenicPipeline.cleanup)
CONTACT_BLEND = 6  # frames of blend in and out of a foot pin
CONTACT_SMOOTH = 5  # frames over which the model's contact channel is averaged before it is labelled
# how the contact channel becomes labels, for the guidance's contact term and the clean-up alike
CONTACT_LABELS = {"min_run": CONTACT_MIN_RUN, "smooth_frames": CONTACT_SMOOTH}


def foot_ground_fn(surface):
    """points (N, 3) -> the walkable height below each (the surface's ``height_below`` probed just
    above the joint, so stairs and storeys answer for the foot's own level; where there is none,
    the joint's own height, which vetoes nothing). None without a surface (the clean-up then
    estimates one ground for the clip)."""
    if surface is None:
        return None

    def ground(points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        h = np.asarray(surface.height_below(pts + [0.0, 0.0, FOOT_PROBE_M]), np.float64)
        return np.where(np.isfinite(h), h, pts[:, 2])

    return ground


def _planned_subgoal(planner, cur, goal, reach: float):
    """((x, y, support z, heading) one reach along the planned path, path length left from the
    character to the goal, the path), or None (no planner, or no path from where the character
    stands now, e.g. it cut a corner into an obstacle's margin: that segment then aims straight)."""
    if planner is None:
        return None
    from scenic_usd.scene.planner import PLAN_SNAP_M, PlanningError, plan_path

    xy = cur[:2].detach().cpu().numpy().astype(np.float64)
    try:
        path = plan_path(planner, xy, goal.position, max_step=goal.max_step_m,
                         goal_heading=math.radians(goal.heading_deg),
                         goal_name=goal.name, snap=PLAN_SNAP_M)
    except PlanningError:
        return None
    return path.next_subgoal(xy, reach), path.length - path.project(xy), path


class ScenicPipeline:
    """model + bundle + sampler wiring; call it with goals to get a :class:`GenerationResult`."""

    def __init__(self, model: Denoiser, bundle: ModelBundle, text: TextConditioner | None = None,
                 device: str | torch.device = "cpu", runtime: str | None = None, interaction=None):
        from scenic_usd.model.runtime import make_runtime

        self.interaction = interaction  # model.interaction.InteractionModel for sit / lie goals, or None

        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        # how the denoiser runs (model.runtime): None is $SCENIC_RUNTIME, else "auto" (onnxruntime
        # on the CPU where it is installed and matches eager, else eager)
        self.model_fn = make_runtime(self.model, runtime or os.environ.get("SCENIC_RUNTIME", "auto"))
        self.bundle = bundle
        self.text = text if text is not None else bundle.conditioner()
        self.schedule = bundle.make_schedule().to(self.device)
        self.normalizer = bundle.normalizer.to(self.device)
        self.cfg = bundle.config

    @classmethod
    def from_pretrained(cls, path, device="cpu", text: TextConditioner | None = None,
                        runtime: str | None = None) -> "ScenicPipeline":
        model, bundle = load_model(path, device)
        return cls(model, bundle, text, device, runtime)

    def make_sampler(self, sampler: str = "ddpm", steps: int | None = None, eta: float = 0.0):
        """The sampler over this model's schedule: the one owner of the number of steps."""
        if sampler == "ddpm" and steps not in (None, self.schedule.num_steps):
            raise InputError("--steps", f"ddpm takes all {self.schedule.num_steps} steps of this model's schedule; "
                                        "pass --sampler ddim for fewer")
        return make_sampler(self.schedule, sampler, steps, eta)

    def denoising_steps(self, sampler: str = "ddpm", steps: int | None = None) -> int:
        return len(self.make_sampler(sampler, steps).timesteps)

    def cfg_scale(self, cfg: RolloutConfig | None = None) -> float:
        """The text guidance scale a rollout uses: its own, else the model's default."""
        s = None if cfg is None else cfg.cfg_scale
        return float(self.bundle.cfg_scale if s is None else s)

    # ------------------------------------------------------------------ helpers
    def standing_seed(self, start, heading_deg: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(root (k, 3), rot6d (k, 22, 6), contacts (k, 4)): the model's standing seed (or, for a
        model without one, the arms-down rest pose) on the ground point ``start``."""
        k = self.cfg.n_seed
        seed = self.bundle.stand_seed
        if seed is None or len(seed[0]) != k:
            seed = arms_down_seed(k, body_constants()["pelvis_height"])
        pos, rot = place_seed(seed[0], seed[1], start, heading_deg)
        return pos, rot, torch.ones(k, 4)

    # ------------------------------------------------------------------ rollout steps
    def start_state(self, goals: list[Goal], surface, start, start_heading_deg: float, seed_motion: dict | None,
                    cfg: RolloutConfig) -> RolloutState:
        k, dev = self.cfg.n_seed, self.device
        pelvis_h = body_constants()["pelvis_height"]
        if seed_motion is not None:
            rp = torch.as_tensor(np.asarray(seed_motion["root_pos"]), dtype=torch.float32)
            lr = torch.as_tensor(np.asarray(seed_motion["local_rot"]), dtype=torch.float32)
            if rp.ndim != 2 or len(rp) < k or lr.shape != (len(rp), N_JOINTS, 3, 3):
                raise InputError("seed_motion", f"needs root_pos (F, 3) and local_rot (F, 22, 3, 3) with F >= {k}")
            con = seed_motion.get("contacts")
            con = torch.ones(len(rp), 4) if con is None else torch.as_tensor(np.asarray(con), dtype=torch.float32)
            pos, rot6d, con = rp[-k:], matrix_to_rotation_6d(lr[-k:]), con[-k:]
            ground = ground_height(surface, pos[-1].numpy(), float(pos[-1, 2]) - pelvis_h)
        else:
            ground = float(start[2])
            pos, rot6d, con = self.standing_seed(start, start_heading_deg)
        first = goals[0].text
        emb = torch.from_numpy(self.text.embed([first])).to(dev)
        state = RolloutState([], [], [], [], [], [], blend=TextBlendState(), ground=ground,
                             reached=[False] * len(goals))
        state.blend = TextBlendState(emb, emb, emb, torch.tensor([float(cfg.blend_frames)], device=dev),
                                     torch.tensor([state.text_id(first)], device=dev))
        state.append(pos, rot6d, con, emb.expand(k, -1), 0, first)
        return state

    def plan_subgoal(self, state: RolloutState, goal: Goal, surface, planner, reach: float) -> SubGoal:
        """The final approach (the goal itself) when the goal is within reach of this segment,
        else one reach along the planned path or the straight line. "Within reach" allows the
        goal's tolerance on top: a sub-goal a few centimetres short of the goal would leave the
        goal to be met in passing, as far off as the tolerance."""
        dev = self.device
        cur = state.pos[-1][-1].to(dev)
        gxy = torch.tensor(goal.position[:2], dtype=torch.float32, device=dev)
        at_goal = SubGoal(gxy, float(goal.position[2]), math.radians(goal.heading_deg), final=True)
        planned = _planned_subgoal(planner, cur, goal, reach)
        if planned is not None:  # along the path around obstacles (scene.planner), re-planned here
            row, left, path = planned
            if left <= reach + goal.tolerance_m:
                # the final approach walks straight at the goal: round a bend still ahead first
                # (a goal beyond a table corner was reached through the corner, 12 cm deep)
                corner = path.next_corner(cur[:2].detach().cpu().numpy().astype(np.float64))
                if corner is None:
                    return at_goal
                row = corner
            return SubGoal(torch.tensor(row[:2], dtype=torch.float32, device=dev), float(row[2]), float(row[3]),
                           final=False)
        dvec = gxy - cur[:2]
        dist = float(dvec.norm())
        if dist <= reach + goal.tolerance_m:
            return at_goal
        xy = cur[:2] + dvec / dist * reach
        guess = state.ground + reach / dist * (goal.position[2] - state.ground)
        z = ground_height(surface, (float(xy[0]), float(xy[1]), max(state.ground, goal.position[2]) + STEP_UP), guess)
        return SubGoal(xy, z, math.atan2(float(dvec[1]), float(dvec[0])), final=False)

    def prepare_segment(self, state: RolloutState, goal: Goal, sub: SubGoal, surface, cfg: RolloutConfig) -> Segment:
        dev, k, n = self.device, self.cfg.n_seed, self.cfg.n_frames
        seed_pos, seed_rot, seed_con, seed_temb = state.last(k, dev)
        goal_frame = Frame(torch.cat([sub.xy, torch.tensor([sub.z], device=dev)])[None], torch.tensor([sub.heading], device=dev))
        if self.cfg.canonicalization:
            frame, goal_vec = goal_frame, None
        else:
            g0 = ground_height(surface, seed_pos[0].cpu().numpy(), state.ground)
            frame = Frame(torch.cat([seed_pos[0, :2], torch.tensor([g0], device=dev)])[None],
                          heading_from_6d(seed_rot[0, 0])[None])
            goal_vec = goal_vector(goal_frame, frame)
        mid = (0.5 * (seed_pos[-1, :2] + sub.xy)).cpu().numpy()
        ground = max(state.ground, sub.z)
        patch = (HeightPatch.from_surface(surface, mid, ground) if surface is not None
                 else HeightPatch.flat(state.ground, tuple(mid))).to(dev)
        p_c, r_c = to_canonical(seed_pos[None], seed_rot[None], frame)
        seed_x = self.normalizer.normalize(pack_features(r_c, p_c, seed_con[None]))
        emb = torch.from_numpy(self.text.embed([goal.text])).to(dev)
        ids = torch.full((1, n - k), state.text_id(goal.text), device=dev)
        fut_emb, _ = blend_text_sequence(emb[None].expand(1, n - k, -1), ids, cfg.blend_frames, state.blend)
        text = torch.cat([seed_temb[None], fut_emb], 1)
        # the scene path starts as the straight line to the sub-goal; each step's x0 replaces it
        target = goal_vector(goal_frame, frame)
        pelvis = target[:, :3] + torch.tensor([0.0, 0.0, body_constants()["pelvis_height"]], device=dev)
        seed_heading = heading_from_6d(r_c[..., 0, :])
        path = list(straight_path(p_c, seed_heading, pelvis, torch.atan2(target[:, 4], target[:, 3]), n))
        return Segment(goal, sub, frame, target, goal_vec, patch, seed_x, text, ids, emb, path)

    def denoise(self, seg: Segment, sampler, generator, cfg: RolloutConfig,
                on_step: Callable[[int], None] | None = None) -> torch.Tensor:
        """x0 (B, N, D) of the segment (B = 1) or batch of segments (``stack_segments``; one
        generator per row): the reverse process, then the final-step guidance."""
        dev, k = self.device, self.cfg.n_seed
        b = len(seg.seed_x)
        call = text_guided(self.model_fn, self.cfg_scale(cfg), seg.seed_x, seg.text, goal=seg.goal_vec)
        reader = SceneReader(seg.frame, seg.patch, seg.seed_x.dtype) if self.cfg.scene_embedding else None
        # the seed's tokens are read once; the future's from the straight path, then from each step's x0
        scene = None if reader is None else reader(*seg.path)
        steps = {}  # t -> the (B,) step and its alpha bar, made once a step of the schedule
        last = len(sampler.timesteps) - 1

        def model_fn(x_t, t, i):
            if t not in steps:
                tt = torch.full((b,), t, device=dev, dtype=torch.long)
                steps[t] = (tt, self.schedule.alphas_cumprod[tt])
            tt, ab = steps[t]
            x0 = call(x_t, tt, scene=scene, alpha_bar=ab)
            if reader is not None and i < last:  # the last x0's tokens would not be used
                scene[:, k:] = reader(*root_path(x0[:, k:], self.normalizer))
            if on_step is not None:
                on_step(i)
            return x0

        x0 = sample(model_fn, sampler, (b, self.cfg.n_frames, self.cfg.feature_dim), generator,
                    final_fn=lambda x: self.guide(seg, x, cfg.guidance))
        return torch.cat([seg.seed_x, x0[:, k:]], 1)

    def guide(self, seg: Segment, x0: torch.Tensor, gcfg: GuidanceConfig) -> torch.Tensor:
        """The final-step physics and smoothness guidance; a final approach adds the goal term
        at its arrival frame (the future frame whose root is nearest the goal in x0). Each row
        of a batch is guided as if alone (per-window losses)."""
        if not gcfg.enabled:
            return x0
        k = self.cfg.n_seed
        rows = seg.rows
        final = [i for i, r in enumerate(rows) if r.sub.final]
        goal_fn = None
        if final:
            with torch.no_grad():
                rp, _ = root_path(x0, self.normalizer)
                for i in final:
                    rows[i].arrival = k + int((rp[i, k:, :2] - seg.target[i, :2]).norm(dim=-1).argmin())
            idx = torch.tensor(final, device=x0.device)
            at = torch.tensor([rows[i].arrival for i in final], device=x0.device)
            target_h = torch.atan2(seg.target[idx, 4], seg.target[idx, 3])

            def goal_fn(x):
                rp_, hd_ = root_path(x, self.normalizer)
                g = goal_loss(rp_[idx, at, :2], hd_[idx, at], seg.target[idx, :2], target_h)
                return x.new_zeros(len(x)).index_add(0, idx, g)

        # in the segment's canonical frame, the surface read through it (``FramedPatch``): the
        # terms are those of the world motion, without moving every joint there and back
        surface = FramedPatch(seg.patch, seg.frame)
        # smooth the rotation and root channels, never the contact ones
        return guide_x0(x0, GuidanceDecoder(seg.frame, self.normalizer), surface.sample, body_constants()["foot_heights"].to(x0.device), gcfg, n_fixed=k,
                        smooth_dims=N_JOINTS * 6 + 3, goal_fn=goal_fn,
                        contact_fn=lambda joints, con: self.contact_labels(joints, con, surface))

    def contact_labels(self, joints: torch.Tensor, con: torch.Tensor, patch: HeightPatch | FramedPatch) -> torch.Tensor:
        """(B, N, 4) 0/1 labels for the guidance's contact term: the model's contact channel
        cleaned as the finished motion's is (``cleanup``: averaged over frames, hysteresis, no
        run under ``CONTACT_MIN_RUN``, a foot far above the surface or fast is not in contact).
        The raw channel flickers from frame to frame (its values at the last, nearly noiseless
        step are largely the chain's leftover noise); thresholded as it is, it put swing feet in
        contact on random frames, and the contact term then pulled them and the whole body
        down: 3 cm lower, toes scraping the floor at full swing speed (DART's skate 1.4 -> 2.2 cm
        on the flat sample)."""
        from scenic_usd.body.footlock import clean_contacts

        out = []
        for b in range(len(joints)):
            feet = joints[b][:, list(FOOT_JOINTS)].double().cpu().numpy()

            def ground(points, row=patch[b]):
                xy = torch.as_tensor(points[:, :2], dtype=torch.float32, device=joints.device)
                return row.sample(xy[None])[0].double().cpu().numpy()

            out.append(clean_contacts(con[b].double().cpu().numpy(), feet=feet, fps=float(self.bundle.fps),
                                      height_fn=ground, **CONTACT_LABELS))
        return torch.as_tensor(np.stack(out), dtype=con.dtype, device=con.device)

    def accept_frames(self, state: RolloutState, seg: Segment, x0: torch.Tensor, last_goal: bool,
                      cfg: RolloutConfig) -> bool:
        """Append the segment's new frames (up to its arrival frame, if it arrived); True when
        the active goal was reached."""
        k = self.cfg.n_seed
        pos_w, mats, con = decode_pose(x0, seg.frame, self.normalizer)
        # contacts stay probabilities until the clean-up labels them (hysteresis needs them)
        new_pos, new_rot, new_con = pos_w[0, k:], matrix_to_rotation_6d(mats[0, k:]), con[0, k:].clamp(0.0, 1.0)
        g = seg.goal
        gxy = torch.tensor(g.position[:2], dtype=torch.float32, device=new_pos.device)
        dxy = (new_pos[:, :2] - gxy).norm(dim=-1)
        ok = (dxy <= g.tolerance_m) & seg.sub.final  # only a final approach arrives (see plan_subgoal)
        if last_goal:
            hd = heading_from_6d(new_rot[:, 0])
            ok &= wrap_angle(hd - math.radians(g.heading_deg)).abs() <= math.radians(cfg.heading_tolerance_deg)
        arrived = bool(ok.any())
        if not arrived:
            keep = len(new_pos)
        elif seg.arrival is not None and bool(ok[seg.arrival - k]):  # the frame guided onto the goal
            keep = seg.arrival - k + 1
        else:  # the closest approach
            keep = int(torch.where(ok, dxy, torch.full_like(dxy, math.inf)).argmin()) + 1
        if arrived:  # the residual left by the guidance, spread over the segment (motion warping)
            new_pos, new_rot = warp_to_goal(new_pos[:keep], new_rot[:keep], gxy, math.radians(g.heading_deg))
        temb, state.blend = blend_text_sequence(seg.emb[None].expand(1, keep, -1), seg.text_ids[:, :keep],
                                                cfg.blend_frames, state.blend)
        state.append(new_pos[:keep], new_rot[:keep], new_con[:keep], temb[0], state.active, g.text)
        return arrived

    def finish(self, state: RolloutState, surface, cfg: RolloutConfig, steps: int) -> GenerationResult:
        k = self.cfg.n_seed
        pos = torch.cat(state.pos).numpy().astype(np.float32)
        rot = rotation_6d_to_matrix(torch.cat(state.rot)).numpy().astype(np.float32)
        con = torch.cat(state.con).numpy().astype(np.float32)
        if cfg.foot_cleanup:
            pos, rot, con = self.cleanup(pos, rot, con, surface)
        else:
            con = (con > 0.5).astype(np.float32)
        s = 0 if cfg.include_seed else k
        return GenerationResult(
            root_pos=pos[s:], local_rot=rot[s:], contacts=con[s:].astype(np.float32),
            texts=state.texts[s:], goal_index=np.concatenate(state.goal_index)[s:], reached=state.reached,
            segments=state.segments, n_seed=k if s == 0 else 0, fps=self.bundle.fps, steps=steps,
        )

    def cleanup(self, pos: np.ndarray, rot: np.ndarray, con: np.ndarray, surface=None):
        """Contact labels with hysteresis and no run under 3 frames, feet pinned by two-bone IK
        while in contact (``scenic_usd.body.footlock``): (root, local rotations, 0/1 labels). The
        surface informs the labels (a foot high above it is not in contact); the pins keep the
        clip's heights, since the guidance has already put the contact feet on the surface (pins
        snapped to it left a stair foot out of the leg's reach, sliding 1.7 cm a frame)."""
        from scenic_usd.body.footlock import cleanup_motion

        # Runs of at least 6 frames (a fifth of a second: shorter than any stance or swing at
        # 30 fps) with 6-frame blends: with footlock's 3 and 4 the model's flickering contact
        # channel made pins engage and release every few frames (on the rough sample the feet's
        # jerk went 164 -> 446 m/s^3, the body's 119 -> 192; with 6 and 6: 159).
        pos, rot, con = cleanup_motion(pos, rot, con, height_fn=foot_ground_fn(surface), fps=float(self.bundle.fps),
                                       snap_pins=False, blend_frames=CONTACT_BLEND, **CONTACT_LABELS)
        return pos.astype(np.float32), rot.astype(np.float32), con.astype(np.float32)

    # ------------------------------------------------------------------ rollout
    def __call__(self, goals: Sequence[Goal], *args, **kwargs) -> GenerationResult:
        """One sample (seed: ``config.seed``, or the ``seed=`` override): ``rollouts`` with that one
        seed; the arguments are ``rollouts``'s."""
        cfg = kwargs.pop("config", None) or RolloutConfig()
        fields_ = set(RolloutConfig.__dataclass_fields__)
        cfg = replace(cfg, **{k: kwargs.pop(k) for k in list(kwargs) if k in fields_})
        return self.rollouts(goals, *args, config=cfg, seeds=[cfg.seed], **kwargs)[0]

    @torch.no_grad()
    def rollouts(
        self,
        goals: Sequence[Goal],
        surface=None,
        start: Sequence[float] = (0.0, 0.0, 0.0),
        start_heading_deg: float = 0.0,
        seed_motion: dict | None = None,
        config: RolloutConfig | None = None,
        progress: Callable[[ProgressEvent], None] | None = None,
        planner=None,
        seeds: Sequence[int] = (0,),
        interactions: dict | None = None,
        begin_interaction: bool = False,
        **overrides,
    ) -> list[GenerationResult]:
        """Generate motion visiting ``goals`` in order (the steps of the module docstring), one
        sample per seed, together: each segment of every sample still running goes through the
        denoiser and the guidance in one batch, each with its own noise stream
        (``torch.Generator(seed)``), so a sample is the one ``__call__`` with its seed gives,
        whatever else runs beside it (to float rounding); a sample that has reached its last goal
        drops out of the batch.

        surface: a ``SurfaceField`` (or anything with ``height_below``), or None for flat
        ground at the start's height. start: ground position (x, y, z) of the character;
        seed_motion: optional dict with ``root_pos`` (F, 3) and ``local_rot`` (F, 22, 3, 3)
        (and ``contacts`` (F, 4)), F >= 10, replacing the standing start. planner: a
        ``scene.planner.NavGrid``: each segment's sub-goal is then one reach along a path planned
        from where the character is (None: along the straight line to the goal). ``overrides``
        set ``RolloutConfig`` fields (``config.seed`` is not used: ``seeds`` are). ``interactions``:
        {goal index: ``model.interaction.InteractionTarget``} for sit / lie goals (the
        navigation model walks to each one's approach point, then ``self.interaction`` plays
        its script); ``begin_interaction``: the first goal's script starts at once, from the seed
        (no walk to its approach point: the evaluation's dataset windows start next to the object)."""
        cfg = replace(config or RolloutConfig(), **overrides)
        goals, interactions = list(goals), dict(interactions or {})
        if not goals:
            raise InputError("goals", "at least one goal is needed")
        if not seeds:
            raise InputError("seeds", "at least one seed is needed")
        if interactions and self.interaction is None:
            raise InputError(goals[min(interactions)].name, "a sit / lie goal needs the interaction model")
        sampler = self.make_sampler(cfg.sampler, cfg.steps, cfg.eta)
        isampler = self.interaction.make_sampler(cfg.sampler, cfg.steps, cfg.eta) if interactions else None
        nsteps = len(sampler.timesteps)
        gens = [torch.Generator(device="cpu").manual_seed(int(s)) for s in seeds]
        states = [self.start_state(goals, surface, start, start_heading_deg, seed_motion, cfg) for _ in seeds]
        if begin_interaction and 0 in interactions:
            for state in states:
                state.phase = 0
        running = list(range(len(seeds)))
        for seg_i in range(cfg.max_segments):
            if not running:
                break
            walk, act = [], []  # (sample, segment) for the navigation and the interaction model
            for b in running:
                state = states[b]
                state.segments = seg_i + 1
                target = interactions.get(state.active)
                if target is not None and state.phase >= 0:
                    phase = target.script(state.active == len(goals) - 1)[state.phase]
                    act.append((b, self.interaction.prepare_segment(state, target, phase, cfg)))
                    continue
                goal = goals[state.active] if target is None else target.approach_goal(goals[state.active])
                state.ground = ground_height(surface, state.pos[-1][-1].numpy(), state.ground)
                reach = cfg.reach_m if cfg.reach_m is not None else \
                    self.bundle.reach_for(self.text.embed([goal.text])[0])
                sub = self.plan_subgoal(state, goal, surface, planner, reach)
                walk.append((b, self.prepare_segment(state, goal, sub, surface, cfg)))
            on_step = None
            if progress is not None:
                lead = states[running[0]]
                frames, gi, live = lead.frames, lead.active, len(running)
                on_step = lambda i: progress(ProgressEvent(seg_i, cfg.max_segments, i + 1, nsteps, frames, gi, live))  # noqa: E731
            done = set()
            if walk:
                x0 = self.denoise(stack_segments([s for _, s in walk]), sampler, [gens[b] for b, _ in walk], cfg, on_step)
                for row, (b, seg) in enumerate(walk):
                    state = states[b]
                    last_goal = state.active == len(goals) - 1
                    if not self.accept_frames(state, seg, x0[row:row + 1], last_goal or state.active in interactions,
                                              cfg):
                        continue
                    if state.active in interactions:  # at the approach point: the interaction model takes over
                        state.phase, state.phase_segments, state.held = 0, 0, 0
                        continue
                    state.reached[state.active] = True
                    if last_goal:
                        done.add(b)
                    else:
                        state.active += 1
            if act:
                from scenic_usd.model.interaction import stack_interaction

                x0 = self.interaction.denoise(stack_interaction([s for _, s in act]), isampler, [gens[b] for b, _ in act],
                                              cfg, self.contact_labels, None if walk else on_step)
                for row, (b, seg) in enumerate(act):
                    state = states[b]
                    if not self.accept_interaction(state, seg, x0[row:row + 1], len(goals), cfg):
                        continue
                    if state.active == len(goals) - 1:
                        done.add(b)
                    else:
                        state.active, state.phase = state.active + 1, -1
            running = [b for b in running if b not in done]
        return [self.finish(state, surface, cfg, nsteps) for state in states]

    def accept_interaction(self, state: RolloutState, seg, x0: torch.Tensor, n_goals: int, cfg: RolloutConfig) -> bool:
        """Append an interaction segment's 30 frames and move its script on (``model.interaction``):
        a phase ends when its condition has held for ``SETTLED_FRAMES`` frames or its segments are
        spent; the goal counts as reached once the body has been seated (lying) for
        ``SUCCESS_FRAMES`` frames in a row. True when the script is over. The frames' stored text
        vectors are the navigation model's, so its text ramp goes on from them when it takes over
        again."""
        from scenic_usd.model.interaction import CONDITIONS, EXTRA_HOLD_SEGMENTS, GOAL_CONDITION, SUCCESS_FRAMES, \
            settled

        pos, rot, con, joints = self.interaction.new_frames(seg, x0)
        emb = torch.from_numpy(self.text.embed([seg.text_name])).to(self.device)
        ids = torch.full((1, len(pos)), state.text_id(seg.text_name), device=self.device)
        temb, state.blend = blend_text_sequence(emb[None].expand(1, len(pos), -1), ids, cfg.blend_frames, state.blend)
        state.append(pos, rot, con, temb[0], state.active, seg.text_name)
        state.phase_segments += 1
        phase, seat, world = seg.phase, seg.target.seat, joints.detach().cpu().numpy()
        for m in CONDITIONS[GOAL_CONDITION[seg.target.action]](world, seat):
            state.held = state.held + 1 if m else 0
            state.reached[state.active] |= state.held >= SUCCESS_FRAMES
        if phase.until is None:  # a hold: its segments, and on until the goal is reached (a few more at most)
            over = state.phase_segments >= phase.segments and (
                state.reached[state.active] or state.phase_segments >= phase.segments + EXTRA_HOLD_SEGMENTS)
        else:
            over = settled(CONDITIONS[phase.until](world, seat)) or state.phase_segments >= phase.segments
        if over:
            state.phase, state.phase_segments = state.phase + 1, 0
        return state.phase >= len(seg.target.script(state.active == n_goals - 1))
