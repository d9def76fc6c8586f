"""Sitting and lying: the interaction model's part of the rollout (SCENIC section 3.3).

A goal with ``action`` "sit" or "lie" and a target object hands the rollout from the
navigation model to the interaction model (``DenoiserConfig.object_dim`` > 0, trained by
``scenic-usd train --model interaction``). The goal is prepared once as an
:class:`InteractionTarget`: the object's seat (``scene.objects.find_seat``: seat surface, front,
approach point), its shape features (``model.objects``) and its signed distance field, all in
the object's frame (origin on the floor under the seat's centre, +x its front).

1. **Walk up**: the navigation model walks to the approach point in front of the seat, facing
   away from it (``approach_goal``: the goal the navigation model and the planner see).
2. **Script**: then the interaction model runs segments in the object's frame, with the object
   token computed from the last seed frame, through the phases of ``SCRIPTS``: sit down (until
   the body is seated, ``seated_frames``) then hold seated for ``HOLD_SEGMENTS`` (and up to
   ``EXTRA_HOLD_SEGMENTS`` more, until the goal is reached); for lying,
   lie down (until ``lying_frames``) and hold. When another goal follows, the script goes on
   to stand up (until ``standing_frames``) and the navigation model walks on. A phase that does
   not reach its condition within its segment budget moves on anyway. The goal counts as
   reached when the body was seated (lying) for ``SUCCESS_FRAMES`` frames in a row, the
   evaluation's success.
3. **Guidance** on each segment's final x0: the floor's physics and smoothness terms of the
   navigation model and the paper's collision term, the mean squared penetration of the body
   proxy's points into the object's SDF (``object_penetration``), weighted ``OBJECT_WEIGHT``;
   the Whittaker smoothing around it is much stronger than the navigation model's
   (``GuidanceConfig.interaction_smooth_lambda``): without it the seated and lying holds
   fidget, which the recogniser reads as walking.

Texts are the dataset's phrasings of the SAMP phases (``data.interaction.PHASE_TEXTS``, the
first of each, with the object's class name), so the model sees what it was trained on.
Numeric only: the stage side (the target prim's triangles) is ``stage.objects``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from scenic_usd.diffusion.samplers import make_sampler, sample
from scenic_usd.goal import Goal
from scenic_usd.model.bundle import ModelBundle
from scenic_usd.model.denoiser import Denoiser
from scenic_usd.model.features import Frame, pack_features, to_canonical
from scenic_usd.model.objects import ObjectShape, basis_points, object_features, object_shape, stack_shapes
from scenic_usd.model.runtime import text_guided
from scenic_usd.model.scene import HeightPatch
from scenic_usd.model.text import TextBlendState, blend_text_sequence

ACTIONS = ("sit", "lie")
# the first phrasing of each SAMP phase (data.interaction.PHASE_TEXTS; a test keeps them equal)
PHASE_TEXT = {
    "walk_up": "a person walks up to the {o}",
    "sit_down": "a person sits down on the {o}",
    "seated": "a person sits on the {o}",
    "stand_up": "a person stands up from the {o}",
    "lie_down": "a person lies down on the {o}",
    "lying": "a person lies on the {o}",
    "get_up": "a person gets up from lying on the {o}",
}
HOLD_SEGMENTS = 2  # 60 frames (2 s at 30 fps) seated or lying before the next goal
EXTRA_HOLD_SEGMENTS = 2  # a hold goes on for up to this many more until the goal is reached
APPROACH_TOLERANCE_M = 0.2
# the collision term's weight beside the floor's physics weight (3), per action, measured (model
# card): sitting 300 -> 1000 took the eval's penetration from 1.03 to 0.78 cm at the same success;
# lying at 100 or 300 pushed the body off the sofa on the acceptance test (no lying frame at all)
OBJECT_WEIGHT = {"sit": 1000.0, "lie": 30.0}
# Classifier-free text guidance per action (the model was trained with 10 % text dropout). Lying
# is 12 % of the interaction windows, and unguided the model sits on the sofa instead: on the
# acceptance test's sofa, 1 of 3 seeds lay down for 1 s at scale 1, all 3 at 2.5, 2 of 3 at 4
# (one fell off). Sitting stays unguided: at 2.5 one seed's contact gap grew to 3.9 cm (bar 3).
TEXT_GUIDANCE = {"sit": 1.0, "lie": 2.5}
SETTLED_FRAMES = 10  # a condition holds this many frames in a row: the phase is done
SUCCESS_FRAMES = 30  # seated / lying this many frames in a row (1 s): the goal is reached


@dataclass(frozen=True)
class Phase:
    text: str  # a PHASE_TEXT key
    until: str | None  # a condition (CONDITIONS) that ends the phase, None: a fixed hold
    segments: int  # the most segments it may take (a hold takes all of them)


GOAL_CONDITION = {"sit": "seated", "lie": "lying"}  # what success means for each action
SCRIPTS = {  # (phases of the action, phases that stand up again when another goal follows)
    "sit": ((Phase("sit_down", "seated", 3), Phase("seated", None, HOLD_SEGMENTS)),
            (Phase("stand_up", "standing", 3),)),
    "lie": ((Phase("lie_down", "lying", 5), Phase("lying", None, HOLD_SEGMENTS)),
            (Phase("get_up", "seated", 3), Phase("stand_up", "standing", 3))),
}


# ----------------------------------------------------------------------------- the target
@dataclass
class InteractionTarget:
    """A sit or lie goal's object, ready for the rollout; everything in the object's frame."""

    action: str
    seat: object  # scene.objects.Seat
    shape: ObjectShape
    sdf: object  # scene.objects.ObjectSDF, object frame
    label: str = "seat"  # the object's class name in the texts ("chair", "sofa")

    @classmethod
    def from_triangles(cls, triangles: np.ndarray, action: str, name: str, label: str = "",
                       heading_deg: float | None = None, from_xy=None, floor_z: float | None = None,
                       basis: np.ndarray | None = None, target: str = "") -> "InteractionTarget":
        """From the object's world triangles (T, 3, 3); ``name`` (the goal) and ``target`` (its
        prim) are what errors name."""
        from scenic_usd.scene.objects import find_seat

        seat = find_seat(triangles, action, name, heading_deg=heading_deg, from_xy=from_xy, floor_z=floor_z,
                         target=target)
        return cls.at_seat(triangles, seat, label, basis)

    @classmethod
    def from_frame(cls, triangles: np.ndarray, action: str, origin, yaw: float, top: float, half,
                   label: str = "", basis: np.ndarray | None = None) -> "InteractionTarget":
        """With the object frame known (a dataset window's fitted boxes: ``data.objects.interaction_frame``)
        instead of found from the geometry; ``top`` and ``half`` describe its seat (or lying) surface."""
        from scenic_usd.scene.objects import Seat

        seat = Seat(action, tuple(float(v) for v in origin), float(yaw), float(top), (float(half[0]), float(half[1])))
        return cls.at_seat(triangles, seat, label, basis)

    @classmethod
    def at_seat(cls, triangles: np.ndarray, seat, label: str = "", basis: np.ndarray | None = None) -> "InteractionTarget":
        """The object's world triangles seen from ``seat``'s frame: its shape features and SDF."""
        from scenic_usd.scene.objects import ObjectSDF

        local = seat.to_local(np.asarray(triangles, np.float64).reshape(-1, 3)).reshape(-1, 3, 3)
        shape = object_shape(local, basis if basis is not None else basis_points())
        default = "sofa" if seat.action == "lie" else "chair"
        return cls(seat.action, seat, shape, ObjectSDF.from_triangles(local), label or default)

    def frame(self, device=None) -> Frame:
        origin, yaw = self.seat.frame()
        return Frame(torch.tensor(np.asarray(origin, np.float32)[None], device=device),
                     torch.tensor([float(yaw)], dtype=torch.float32, device=device))

    def text(self, phase: str) -> str:
        return PHASE_TEXT[phase].format(o=self.label)

    def approach_goal(self, goal: Goal) -> Goal:
        """What the navigation model and the planner walk to: the approach point on the floor in
        front of the seat, facing away from it (the way one stands before sitting down)."""
        x, y = self.seat.approach
        return Goal((float(x), float(y), float(self.seat.origin[2])), math.degrees(self.seat.yaw),
                    self.text("walk_up"), tolerance_m=min(goal.tolerance_m, APPROACH_TOLERANCE_M),
                    max_step_m=goal.max_step_m, name=goal.name)

    def script(self, last_goal: bool) -> tuple[Phase, ...]:
        act, rise = SCRIPTS[self.action]
        return act if last_goal else act + rise


# ----------------------------------------------------------------------------- conditions
def _inside(seat, xy: np.ndarray, margin: float) -> np.ndarray:
    p = seat.to_local(np.concatenate([xy, np.zeros((len(xy), 1))], 1))
    hx, hy = seat.half
    return (np.abs(p[:, 0]) <= hx + margin) & (np.abs(p[:, 1]) <= hy + margin)


def seated_frames(joints: np.ndarray, seat) -> np.ndarray:
    """(F,) bool, joints (F, 22, 3) world: seated on the seat, as the evaluation counts it: the
    pelvis 5-22 cm above the seat top and over its footprint, the head above the pelvis."""
    top = seat.origin[2] + seat.top
    dz = joints[:, 0, 2] - top
    return (dz >= 0.05) & (dz <= 0.22) & _inside(seat, joints[:, 0, :2], 0.0) & (joints[:, 15, 2] > joints[:, 0, 2])


def lying_frames(joints: np.ndarray, seat) -> np.ndarray:
    """(F,) bool: lying on the surface: pelvis and head within 25 cm above it, over it (5 cm margin)."""
    top = seat.origin[2] + seat.top
    ok = np.ones(len(joints), bool)
    for j in (0, 15):
        dz = joints[:, j, 2] - top
        ok &= (dz >= -0.05) & (dz <= 0.25) & _inside(seat, joints[:, j, :2], 0.05)
    return ok


def standing_frames(joints: np.ndarray, seat, pelvis_height: float = 0.93) -> np.ndarray:
    """(F,) bool: up on the feet: the pelvis above 80 % of its standing height over the floor."""
    return (joints[:, 0, 2] - seat.origin[2] > 0.8 * pelvis_height) & (joints[:, 15, 2] > joints[:, 0, 2])


CONDITIONS = {"seated": seated_frames, "lying": lying_frames, "standing": standing_frames}


def settled(mask: np.ndarray, frames: int = SETTLED_FRAMES) -> bool:
    """True when ``mask`` holds on ``frames`` consecutive frames."""
    run = 0
    for m in mask:
        run = run + 1 if m else 0
        if run >= frames:
            return True
    return False


def object_penetration(points: torch.Tensor, sdf) -> torch.Tensor:
    """points (B, ..., 3) in the object frame -> (B,) mean squared depth inside the object."""
    d = sdf.query(points)
    return torch.relu(-d).pow(2).flatten(1).mean(1)


# ----------------------------------------------------------------------------- the model's side
@dataclass
class InteractionSegment:
    """One prepared window of the interaction model (or a batch of them, ``parts``)."""

    target: InteractionTarget
    phase: Phase
    frame: Frame
    patch: HeightPatch  # the floor
    seed_x: torch.Tensor  # (B, k, D)
    text: torch.Tensor  # (B, N, 64) in the interaction model's text space
    obj: torch.Tensor  # (B, 2048)
    text_name: str = ""
    parts: list["InteractionSegment"] = field(default_factory=list)

    @property
    def rows(self) -> list["InteractionSegment"]:
        return self.parts or [self]


def stack_interaction(segs: list[InteractionSegment]) -> InteractionSegment:
    """Segments as one batch. The batch's own target, phase and text name are its first row's:
    whatever differs by row (the object's SDF and weight, the text guidance) is read from
    ``rows``, as ``InteractionModel.denoise`` and ``guide`` do."""
    if len(segs) == 1:
        return segs[0]
    cat = lambda name: torch.cat([getattr(s, name) for s in segs])  # noqa: E731
    return InteractionSegment(segs[0].target, segs[0].phase, Frame.cat([s.frame for s in segs]),
                              HeightPatch.cat([s.patch for s in segs]),
                              cat("seed_x"), cat("text"), cat("obj"), segs[0].text_name, parts=list(segs))


class InteractionModel:
    """The interaction denoiser with its bundle, runtime and text space; the rollout's steps for it."""

    def __init__(self, model: Denoiser, bundle: ModelBundle, device="cpu", runtime: str | None = None):
        from scenic_usd.model.runtime import make_runtime

        if not bundle.config.is_interaction:
            raise ValueError("not an interaction model (its config has no object_dim)")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.model_fn = make_runtime(self.model, runtime or os.environ.get("SCENIC_RUNTIME", "auto"))
        self.bundle, self.cfg = bundle, bundle.config
        self.text = bundle.conditioner()
        self.schedule = bundle.make_schedule().to(self.device)
        self.normalizer = bundle.normalizer.to(self.device)
        self.basis = bundle.object_basis if bundle.object_basis is not None else basis_points()

    @classmethod
    def from_pretrained(cls, path, device="cpu", runtime: str | None = None) -> "InteractionModel":
        from scenic_usd.model.bundle import load_model

        model, bundle = load_model(path, device)
        return cls(model, bundle, device, runtime)

    def make_sampler(self, sampler: str = "ddpm", steps: int | None = None, eta: float = 0.0):
        return make_sampler(self.schedule, sampler, None if sampler == "ddpm" else steps, eta)

    def text_guidance(self, action: str, cfg) -> float:
        """The classifier-free text guidance scale of an ``action``'s segments: the rollout's
        ``interaction_cfg_scale``, else ``TEXT_GUIDANCE``'s for the action, else the model's own."""
        if cfg.interaction_cfg_scale is not None:
            return float(cfg.interaction_cfg_scale)
        return float(TEXT_GUIDANCE.get(action, self.bundle.cfg_scale))

    def prepare_segment(self, state, target: InteractionTarget, phase: Phase, cfg) -> InteractionSegment:
        """The window in the object's frame: seed features, per-frame text (ramped from the
        seed's last text) and the object token from the seed's last frame."""
        dev, k, n = self.device, self.cfg.n_seed, self.cfg.n_frames
        seed_pos, seed_rot, seed_con, _ = state.last(k, dev)
        frame = target.frame(dev)
        p_c, r_c = to_canonical(seed_pos[None], seed_rot[None], frame)
        seed_x = self.normalizer.normalize(pack_features(r_c, p_c, seed_con[None]))
        joints, _ = forward_kinematics(p_c[:, -1], rotation_6d_to_matrix(r_c[:, -1]))
        obj = object_features(stack_shapes([target.shape], dev), joints)
        name = target.text(phase.text)
        seed_texts = state.texts[-k:]
        seed_emb = torch.from_numpy(self.text.embed(seed_texts)).to(dev)
        new = torch.from_numpy(self.text.embed([name])).to(dev)
        ids = torch.tensor([[0 if t == name else 1 for t in seed_texts]], device=dev)
        blend = TextBlendState(seed_emb[-1:], seed_emb[-1:], seed_emb[-1:], torch.tensor([1e9], device=dev), ids[:, -1])
        fut, _ = blend_text_sequence(new[None].expand(1, n - k, -1), torch.zeros(1, n - k, dtype=torch.long, device=dev),
                                     cfg.blend_frames, blend)
        text = torch.cat([seed_emb[None], fut], 1)
        patch = HeightPatch.flat(float(target.seat.origin[2]), tuple(np.asarray(target.seat.origin[:2]))).to(dev)
        return InteractionSegment(target, phase, frame, patch, seed_x, text, obj, name)

    def decode_world(self, x0: torch.Tensor, frame: Frame, local: bool = False):
        """``model.pipeline.decode_world`` with this model's normaliser."""
        from scenic_usd.model.pipeline import decode_world

        return decode_world(x0, frame, self.normalizer, local)

    def denoise(self, seg: InteractionSegment, sampler, generators, cfg, contact_fn=None, on_step=None) -> torch.Tensor:
        """x0 (B, N, D): the reverse process, then the floor's and the object's guidance."""
        dev, k = self.device, self.cfg.n_seed
        b = len(seg.seed_x)
        # each row its own action's text guidance (a batch may hold sit and lie segments)
        call = text_guided(self.model_fn, [self.text_guidance(row.target.action, cfg) for row in seg.rows],
                           seg.seed_x, seg.text, obj=seg.obj)

        def model_fn(x_t, t, i):
            tt = torch.full((b,), t, device=dev, dtype=torch.long)
            x0 = call(x_t, tt, alpha_bar=self.schedule.alphas_cumprod[tt])
            if on_step is not None:
                on_step(i)
            return x0

        x0 = sample(model_fn, sampler, (b, self.cfg.n_frames, self.cfg.feature_dim), generators,
                    final_fn=lambda x: self.guide(seg, x, cfg.guidance, contact_fn))
        return torch.cat([seg.seed_x, x0[:, k:]], 1)

    def guide(self, seg: InteractionSegment, x0: torch.Tensor, gcfg, contact_fn=None) -> torch.Tensor:
        from scenic_usd.diffusion.guidance import guide_x0
        from scenic_usd.model.features import N_JOINTS
        from scenic_usd.model.pipeline import GuidanceDecoder, body_constants
        from scenic_usd.model.scene import FramedPatch

        if not gcfg.enabled:
            return x0
        gcfg = gcfg.for_interaction()  # this model's own steps and smoothing
        k = self.cfg.n_seed
        # the rows of a batch may be at different objects (samples at different goals): each its own
        groups = {}
        for i, row in enumerate(seg.rows):
            groups.setdefault(id(row.target), (row.target, []))[1].append(i)
        groups = [(t.sdf.to(x0.device), OBJECT_WEIGHT[t.action], torch.tensor(r, device=x0.device))
                  for t, r in groups.values()]

        def collision(x, points):  # the paper's collision objective, per window (B,), over the future frames
            out = x.new_zeros(len(points))  # points: posed once for every term, in the object's (the segment's) frame
            for sdf, weight, rows in groups:
                out = out.index_add(0, rows, weight * object_penetration(points[rows], sdf))
            return out

        # in the segment's frame, as the navigation pipeline guides (``ScenicPipeline.guide``)
        surface = FramedPatch(seg.patch, seg.frame)
        labels = None if contact_fn is None else (lambda joints, con: contact_fn(joints, con, surface))
        return guide_x0(x0, GuidanceDecoder(seg.frame, self.normalizer), surface.sample,
                        body_constants()["foot_heights"].to(x0.device), gcfg, n_fixed=k,
                        smooth_dims=N_JOINTS * 6 + 3, contact_fn=labels, extra_fn=collision)

    def new_frames(self, seg: InteractionSegment, x0: torch.Tensor):
        """The segment's new frames in the world: root (M, 3), rot6d (M, 22, 6), contacts (M, 4), joints (M, 22, 3)."""
        k = self.cfg.n_seed
        joints, _, con, pos_w, mats = self.decode_world(x0, seg.frame)
        return pos_w[0, k:], matrix_to_rotation_6d(mats[0, k:]), con[0, k:].clamp(0.0, 1.0), joints[0, k:]
