"""Evaluation of sitting and lying: the interaction model against ground truth and a
nearest-neighbour baseline (issue 15 item 5; the "Interaction" table of ``scenic-usd eval``).

**Cases.** Test-split windows of the dataset that use an interaction object
(``InteractionWindows.of(MotionWindows(data, "test"))``: windows with a fitted ``seat`` or ``lie``
box). A window's action is its box's kind: ``seat`` -> sit, ``lie`` -> lie. ``select_cases``
picks ``n`` of them with ``protocol.select_windows`` (a seed; stratified between sit and lie,
proportional with at least 4 of each). Each case has

* the window's first ``N_SEED`` = 10 frames (its world frame: ``root_pos``, ``rot6d`` as
  ``local_rot`` matrices, contacts) as the seed motion, its terrain patch as the surface;
* the target: ``InteractionTarget.from_frame(box_triangles(interaction boxes), action,
  origin=(x, y, ground), yaw, top, half)`` with the window's object frame
  (``InteractionWindows.object_frame``: x, y, ground z, yaw); ``top`` = the seat (or lie) box's
  top above that ground, ``half`` = its half extents in the object frame (a seat box's own x is
  the object's +x; a lie box's own x is the body's long axis, the object frame's y, so its
  half extents are swapped); the object's name in the texts is the SAMP clip's
  (``data.interaction.samp_object``: "armchair", "high stool", ...);
* a ``Goal`` at the object's origin facing its front, with the first phase's text and the action.

**Stage cases** (``--interaction-stage``): a stage read by ``generate.read_scene`` (its goals,
character start, surface and ``SceneInputs.interactions``), generated as ``scenic-usd generate``
does (planned path, navigation to each sit / lie goal's approach point, then the interaction
model's script). Each sit / lie goal is scored on the frames of that goal (``goal_index``; the
first ``N_SEED`` frames of the rollout are its seed and excluded), against its own target.

**Methods** (columns):

* ``ground truth``: the window itself (40 frames), deterministic;
* ``scenic``: the interaction model, ``ScenicPipeline.rollouts([goal], seed_motion=...,
  interactions={0: target}, begin_interaction=True, seeds=...)``: the script of a last goal
  (``model.interaction.SCRIPTS``: down until seated / lying or its segment budget, then hold
  ``HOLD_SEGMENTS`` = 2 segments); repeat r of case c runs with seed ``seed + 1000 r + c``
  (as ``protocol.evaluate``); all repeats of a case in one batch;
* ``nearest neighbour`` (:class:`NearestNeighbour`): object-frame motion matching over the
  *training* interaction windows. Every window of the training split with a seat / lie box is
  one entry: its 40 frames in its object frame (``InteractionWindows.object_frame``), its 512
  BPS distances (``object_bps``) and its action. At each 30-frame step the entry of the case's
  action minimising

      W_OBJECT * mean_i (bps_entry_i - bps_case_i)^2  +  W_POSE * mean_(f, j) |p_entry(f, j) - p_now(f, j)|^2

  (metres^2; p: the 22 joint positions in the object frame of the entry's 10 seed frames and of
  the motion's current last 10 frames; ``W_OBJECT`` = ``W_POSE`` = 1: both terms are squared
  metres, so a centimetre of shape difference costs what a centimetre of pose difference does.
  On dataset_v2 the picks' object terms are 0.0000-0.04 and their pose terms 0.002-0.1, against
  medians over the candidates of 0.004-0.03 and 0.13-5: a seed far from the object (a walk-up)
  is matched mostly by where it stands, one next to it mostly by the object) is played: its 30 future
  frames, moved from its object frame into the case's, re-anchored so they continue from the
  current last frame as ``eval.motion_matching`` does (pelvis xy and heading rotated and moved
  onto it; the pose and the pelvis height offsets between the entry's last seed frame and the
  current frame decay over ``BLEND_FRAMES`` = 8 frames, smoothstep). It runs as many steps as
  the scenic run of the same case and repeat took (the same length: it is deterministic, so
  repeat r is the first ``frames_r`` frames of one run). This is the paper's "the training
  clip whose object is most similar, placed at the object", made to continue from the seed.

**Metrics** (rows), per run on the frames after the seed (stage goals: the goal's frames):

* penetration (cm): per frame the depth of the deepest body-proxy point (``default_proxy``, the
  points the navigation table uses) inside the object (``ObjectSDF`` of the target, negative
  inside), averaged over frames;
* contact gap (cm): on the frames that are seated (``seated_frames``; sit) or lying
  (``lying_frames``; lie), the height of the body proxy's lowest point over the seat's
  footprint (object frame, ``Seat.half``) minus the seat top; the mean of |gap| (no such frame:
  no value). The points are those the dataset fitted the seat's top to (``support_points``:
  the buttocks for sitting, the trunk for lying): the feet under a chair and the hands beside
  a sofa are over the footprint but below its top without touching it;
* success: seated (or lying) held for at least ``SUCCESS_FRAMES`` = 30 consecutive frames (1 s;
  ``model.interaction``, where a sit / lie goal counts as reached by the same rule)
  (``model.interaction.settled``). A ground-truth window has only 30 frames after its seed, so
  it succeeds only when all of them are seated (or lying): the ground-truth row is the share of
  test windows that show such a hold, not a ceiling;
* FID and text accuracy, with the recogniser ``eval`` already uses (its classes include sit
  and lie): each run's motion is cut into 40-frame windows ending at its last frame, stepping
  back 40 frames while a whole window fits (a shorter run: its last 40 frames,
  ``recogniser.fixed_length``; a stage goal: from its first interaction frame to its last
  frame). FID: all windows of a repeat against the features of all interaction test windows;
  text accuracy: the share of a run's windows whose recogniser class is the prompt's (sit /
  lie). FID's estimate grows as its sample shrinks, and ground truth has one window per case
  where the 150-frame runs have about four: compare its FID with the others' with that in mind;
* frames: the run's length after the seed.

Summary: the mean over cases x repeats with the half-width of a 95 % Student-t interval over
cases of the per-case means (the repeats of a case are not independent cases); FID, a set
metric, per repeat with the interval over repeats (``stats.mean_ci``; one repeat: no interval).
Stages are columns of their own ("<stage>: scenic"), one per stage, over its sit / lie goals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import default_proxy
from scenic_usd.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_6d_to_matrix
from scenic_usd.errors import InputError
from scenic_usd.eval.protocol import MethodResult, patch_surface, result_dict, select_windows
from scenic_usd.eval.recogniser import fixed_length
from scenic_usd.eval.stats import fid, mean_ci
from scenic_usd.goal import Goal
from scenic_usd.motion._rot import yaw_matrix

N_SEED = 10
WINDOW = 40  # recogniser windows
STEP = 30  # frames a nearest-neighbour step (and an interaction segment) adds
ACTION_OF_KIND = {"seat": "sit", "lie": "lie"}
FIRST_PHASE = {"sit": "sit_down", "lie": "lie_down"}
W_OBJECT = 1.0  # nearest neighbour: weight of the mean squared BPS difference (m^2)
W_POSE = 1.0  # ... and of the mean squared joint position difference over the 10 seed frames (m^2)
BLEND_FRAMES = 8  # ... frames over which a step's pose and height offsets decay (as motion matching)
METHODS = ("ground truth", "scenic", "nearest neighbour")
LIE_SUPPORT = (0, 3, 6, 9, 13, 14)  # pelvis, spine, collars: the trunk a lie box was fitted to (data.interaction)

COLUMNS = (  # key, heading, format, better (protocol.format_table)
    ("penetration_cm", "Penetration cm", "{:.2f}", "lower"),
    ("contact_gap_cm", "Contact gap cm", "{:.2f}", "lower"),
    ("success", "Success", "{:.2f}", "higher"),
    ("fid", "FID", "{:.2f}", "lower"),
    ("text_accuracy", "Text acc.", "{:.3f}", "higher"),
    ("frames", "Frames", "{:.0f}", "-"),
)
PER_RUN = ("penetration_cm", "contact_gap_cm", "success", "text_accuracy", "frames")


# --------------------------------------------------------------------------- cases


@dataclass
class InteractionCase:
    """One test window: a seed next to an object and the action to do on it."""

    name: str
    action: str  # sit or lie
    target: object  # model.interaction.InteractionTarget (world frame of the window)
    goal: Goal
    surface: object  # SurfaceField of the window's patch
    seed_motion: dict  # root_pos (10, 3), local_rot (10, 22, 3, 3), contacts (10, 4)
    truth: dict | None = None  # the window's 40 frames
    object_bps: np.ndarray | None = None  # (512,) the object's BPS distances (default basis): nearest neighbour
    index: int = -1  # the window in the InteractionWindows split


@dataclass
class StageCase:
    """A stage with sit / lie goals, generated as ``scenic-usd generate`` does."""

    name: str
    scene: object  # generate.SceneInputs
    planner: object = None  # scene.planner.NavGrid, or None: straight lines


def window_actions(windows) -> np.ndarray:
    """(W,) the action of each ``InteractionWindows`` window: "sit" with a seat box, else "lie"."""
    from scenic_usd.data.objects import unpack_boxes

    return np.array(["sit" if any(b.kind == "seat" for b in unpack_boxes(r)) else "lie" for r in windows.boxes])


def select_cases(windows, n: int, seed: int = 0) -> np.ndarray:
    """``n`` windows of ``windows`` (an ``InteractionWindows``), stratified between sit and lie, sorted."""
    actions = window_actions(windows)
    return select_windows((actions == "lie").astype(np.int64), n, seed)


def _object_label(windows, i: int) -> str:
    from scenic_usd.data.interaction import samp_object

    src = windows.sources[int(windows.source_ids[i])] if len(windows.sources) else ""
    return samp_object(src) if str(src).startswith("samp/") else ""


def _moved(target, origin, yaw: float):
    """``target`` (its shape and SDF are in the object frame) for the same object placed at
    ``origin`` facing ``yaw``: the seat moved with it, its approach point too."""
    return replace(target, seat=replace(target.seat, origin=tuple(float(v) for v in origin), yaw=float(yaw)))


def interaction_cases(windows, indices: Sequence[int], basis: np.ndarray | None = None) -> list[InteractionCase]:
    """Cases from windows of an ``InteractionWindows`` split (see the module docstring); ``basis``:
    the interaction model's BPS basis points (default ``model.objects.basis_points``)."""
    from scenic_usd.data.objects import INTERACTION_KINDS, box_triangles, unpack_boxes
    from scenic_usd.model.interaction import InteractionTarget

    cell = float(windows.patch_cell[0]) if len(windows) else 0.05
    made: dict[tuple, object] = {}  # (shape id, label) -> a target: the SDF is built once per object
    cases = []
    for i in (int(v) for v in indices):
        boxes = [b for b in unpack_boxes(windows.boxes[i]) if b.kind in INTERACTION_KINDS]
        x, y, ground, yaw = (float(v) for v in windows.object_frame[i])
        seat = [b for b in boxes if b.kind == "seat"]
        main = seat[0] if seat else next(b for b in boxes if b.kind == "lie")
        action = ACTION_OF_KIND[main.kind]
        half = main.half[:2] if action == "sit" else (main.half[1], main.half[0])
        label = _object_label(windows, i)
        key = (int(windows.shape_ids[i]), label)
        if key in made:
            target = _moved(made[key], (x, y, ground), yaw)
        else:
            target = made[key] = InteractionTarget.from_frame(box_triangles(boxes), action, (x, y, ground), yaw,
                                                             main.top - ground, half, label=label, basis=basis)
        root = windows.root_pos[i].astype(np.float32)
        rot = rotation_6d_to_matrix(torch.as_tensor(windows.rot6d[i], dtype=torch.float32)).numpy()
        truth = {"root_pos": root, "local_rot": rot, "contacts": windows.contacts[i].astype(np.float32)}
        goal = Goal((x, y, ground), math.degrees(yaw), target.text(FIRST_PHASE[action]), action=action,
                    name=f"interaction window {i}")
        cases.append(InteractionCase(f"interaction window {i}", action, target, goal,
                                     patch_surface(windows.patch[i].astype(np.float32), cell),
                                     {k: v[:N_SEED] for k, v in truth.items()}, truth,
                                     windows.object_bps[windows.shape_ids[i]], i))
    return cases


def stage_case(path) -> StageCase:
    """A stage (path) as ``generate`` reads it, with its planned route; refused when it has no
    sit / lie goal."""
    from pathlib import Path

    from scenic_usd.generate import plan_route, read_scene
    from scenic_usd.stage.contract import open_stage

    scene = read_scene(open_stage(path))
    if not scene.interactions:
        raise InputError(path, "the stage has no sit or lie goal (goals add ... --action sit --target PRIM)")
    planner, _ = plan_route(scene.navigation_goals(), scene.start, scene.surface)
    return StageCase(Path(path).stem, scene, planner)


# --------------------------------------------------------------------------- metrics


def body_points(root_pos: np.ndarray, local_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World joints (T, 22, 3) and body-proxy surface points (T, P, 3) of a motion."""
    joints, grot = forward_kinematics(torch.as_tensor(np.asarray(root_pos, np.float32)),
                                      torch.as_tensor(np.asarray(local_rot, np.float32)))
    return joints.numpy().astype(np.float64), default_proxy().pose_points(grot, joints).numpy().astype(np.float64)


def penetration_cm(points_local: np.ndarray, sdf) -> float:
    """Mean over frames of the deepest body point's depth inside the object, cm; points (T, P, 3)
    in the object frame, ``sdf`` the ``ObjectSDF`` (negative inside)."""
    if len(points_local) == 0:
        return float("nan")
    d = sdf.distance(points_local.reshape(-1, 3)).reshape(points_local.shape[:2])
    return float(np.maximum(-d, 0.0).max(1).mean() * 100.0)


@lru_cache(maxsize=1)
def support_points() -> dict[str, np.ndarray]:
    """(P,) bool over ``default_proxy()``'s points, per action: the points that rest on the seat,
    as the dataset's boxes were fitted to them (``data.interaction``): sitting, the buttocks
    (``buttock_points``: the pelvis and the top of the thighs); lying, the trunk (those and
    the pelvis, spine and collar points). Not the shins, feet and arms: they hang below a seat's
    top beside or under it (feet tucked under a chair) without touching it."""
    from scenic_usd.data.interaction import buttock_points

    buttock = buttock_points()
    return {"sit": buttock, "lie": buttock | np.isin(default_proxy().point_joint, LIE_SUPPORT)}


def contact_gap_cm(points_local: np.ndarray, mask: np.ndarray, seat, support: np.ndarray | None = None) -> float:
    """Mean |lowest support point over the seat's footprint - seat top| on the ``mask`` frames, cm;
    points (T, P, 3) in the object frame, ``support`` (P,) bool the points that count (default:
    all); NaN without such a frame (or with no support point over the footprint)."""
    p = points_local[np.asarray(mask, bool)]
    if support is not None:
        p = p[:, np.asarray(support, bool)]
    if len(p) == 0:
        return float("nan")
    hx, hy = seat.half
    over = (np.abs(p[..., 0]) <= hx) & (np.abs(p[..., 1]) <= hy)
    low = np.where(over, p[..., 2], np.inf).min(1)
    gap = (low - seat.top)[np.isfinite(low)]
    return float(np.abs(gap).mean() * 100.0) if len(gap) else float("nan")


def recogniser_windows(joints: np.ndarray, start: int = 0) -> np.ndarray:
    """(n, 40, 22, 3): 40-frame windows of ``joints[start:]`` ending at the last frame, stepping
    back 40 while a whole one fits; shorter: the last 40 frames of ``joints`` (padded by
    ``fixed_length`` when the motion itself is shorter)."""
    end, out = len(joints), []
    while end - WINDOW >= start:
        out.append(joints[end - WINDOW:end])
        end -= WINDOW
    if not out:
        out.append(fixed_length(joints))
    return np.stack(out[::-1]).astype(np.float32)


def score_frames(joints: np.ndarray, points: np.ndarray, frames: np.ndarray, target, action: str,
                 window_from: int) -> dict:
    """The per-run metrics on ``frames`` (indices into the motion's joints (T, 22, 3) and proxy
    points (T, P, 3), world); recogniser windows from frame ``window_from`` on."""
    from scenic_usd.model.interaction import CONDITIONS, GOAL_CONDITION, SUCCESS_FRAMES, settled

    seat = target.seat
    local = seat.to_local(points[frames])
    ok = CONDITIONS[GOAL_CONDITION[action]](joints[frames], seat)
    return {
        "penetration_cm": penetration_cm(local, target.sdf),
        "contact_gap_cm": contact_gap_cm(local, ok, seat, support_points()[action]),
        "success": float(settled(ok, SUCCESS_FRAMES)),
        "frames": int(len(frames)),
        "windows": recogniser_windows(joints[:frames[-1] + 1] if len(frames) else joints, window_from),
        "action": action,
    }


def score_motion(motion: dict, case: InteractionCase) -> dict:
    """The per-run metrics of a window case's motion (dict with root_pos, local_rot, n_seed)."""
    k = int(motion.get("n_seed", N_SEED))
    joints, points = body_points(motion["root_pos"], motion["local_rot"])
    return score_frames(joints, points, np.arange(k, len(joints)), case.target, case.action, 0)


def score_stage(motion: dict, case: StageCase) -> list[dict]:
    """The per-run metrics of each sit / lie goal of a stage rollout, on that goal's frames (the
    recogniser windows from its first interaction frame: the first with a text of its script)."""
    from scenic_usd.model.interaction import PHASE_TEXT

    k = int(motion.get("n_seed", N_SEED))
    joints, points = body_points(motion["root_pos"], motion["local_rot"])
    gi = np.asarray(motion["goal_index"])
    texts = list(motion.get("texts", []))
    out = []
    for i, target in sorted(case.scene.interactions.items()):
        frames = np.flatnonzero(gi == i)
        frames = frames[frames >= k]
        acting = {target.text(p) for p in PHASE_TEXT if p != "walk_up"}
        on = [f for f in frames if f < len(texts) and texts[f] in acting]
        start = on[0] if on else (frames[0] if len(frames) else 0)
        if len(frames) == 0:
            out.append({"penetration_cm": float("nan"), "contact_gap_cm": float("nan"), "success": 0.0, "frames": 0,
                        "windows": np.zeros((0, WINDOW, 22, 3), np.float32), "action": target.action})
            continue
        out.append(score_frames(joints, points, frames, target, target.action, int(start)))
    return out


# --------------------------------------------------------------------------- nearest neighbour


def _yaw(rot: np.ndarray) -> np.ndarray:
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def to_object_frame(root_pos: np.ndarray, local_rot: np.ndarray, origin, yaw: float):
    """World root (T, 3) and local rotations (T, 22, 3, 3) into an object frame (origin, yaw)."""
    r = yaw_matrix(-yaw)
    pos = (np.asarray(root_pos, np.float64) - np.asarray(origin, np.float64)) @ r.T
    rot = np.array(local_rot, np.float64)
    rot[..., 0, :, :] = r @ rot[..., 0, :, :]
    return pos, rot


def from_object_frame(root_pos: np.ndarray, local_rot: np.ndarray, origin, yaw: float):
    r = yaw_matrix(yaw)
    pos = np.asarray(root_pos, np.float64) @ r.T + np.asarray(origin, np.float64)
    rot = np.array(local_rot, np.float64)
    rot[..., 0, :, :] = r @ rot[..., 0, :, :]
    return pos, rot


def _joints(root_pos: np.ndarray, local_rot: np.ndarray) -> np.ndarray:
    j, _ = forward_kinematics(torch.as_tensor(np.asarray(root_pos, np.float32)),
                              torch.as_tensor(np.asarray(local_rot, np.float32)))
    return j.numpy()


class NearestNeighbour:
    """Object-frame motion matching over training interaction windows (see the module docstring)."""

    def __init__(self, root_pos, local_rot, contacts, actions, bps, w_object: float = W_OBJECT,
                 w_pose: float = W_POSE, blend_frames: int = BLEND_FRAMES):
        """Entries in their object frames: root (W, 40, 3), local rotations (W, 40, 22, 3, 3),
        contacts (W, 40, 4), actions (W,), BPS distances (W, 512)."""
        self.root_pos = np.asarray(root_pos, np.float64)
        self.local_rot = np.asarray(local_rot, np.float64)
        if self.root_pos.ndim != 3 or self.root_pos.shape[1] < N_SEED + STEP:
            raise InputError("nearest neighbour", f"entries need {N_SEED + STEP} frames, got {self.root_pos.shape}")
        self.contacts = np.asarray(contacts, np.float32)
        self.actions = np.asarray(actions)
        self.bps = np.asarray(bps, np.float64)
        self.seed_joints = _joints(self.root_pos[:, :N_SEED], self.local_rot[:, :N_SEED]).reshape(len(self.root_pos), -1)
        self.w_object, self.w_pose, self.blend_frames = float(w_object), float(w_pose), int(blend_frames)

    @classmethod
    def from_windows(cls, windows, **kw) -> "NearestNeighbour":
        """From an ``InteractionWindows`` split (the training windows)."""
        pos, rot = [], []
        mats = rotation_6d_to_matrix(torch.as_tensor(windows.rot6d, dtype=torch.float32)).numpy()
        for w in range(len(windows)):
            x, y, g, yaw = (float(v) for v in windows.object_frame[w])
            p, r = to_object_frame(windows.root_pos[w], mats[w], (x, y, g), yaw)
            pos.append(p)
            rot.append(r)
        return cls(np.stack(pos), np.stack(rot), windows.contacts, window_actions(windows),
                   windows.object_bps[windows.shape_ids], **kw)

    def __len__(self) -> int:
        return len(self.root_pos)

    def search(self, seed_joints: np.ndarray, bps: np.ndarray, action: str) -> int:
        """The entry of ``action`` nearest the last 10 frames' joints (10, 22, 3) in the object
        frame and the object's BPS distances (512,)."""
        cand = np.flatnonzero(self.actions == action)
        if len(cand) == 0:
            raise InputError("nearest neighbour", f"no training window to {action} on")
        q = np.asarray(seed_joints, np.float64).reshape(1, -1)
        pose = ((self.seed_joints[cand] - q) ** 2).reshape(len(cand), N_SEED * 22, 3).sum(-1).mean(1)
        obj = ((self.bps[cand] - np.asarray(bps, np.float64)) ** 2).mean(1)
        return int(cand[np.argmin(self.w_object * obj + self.w_pose * pose)])

    def play(self, w: int, cur_pos: np.ndarray, cur_rot: np.ndarray):
        """Entry ``w``'s 30 future frames continuing from the current frame (root (3,), local
        rotations (22, 3, 3), object frame): re-headed and moved onto it, with the pose and
        height offsets at its last seed frame decaying over ``blend_frames`` (as
        ``MotionMatcher._play``)."""
        f = N_SEED - 1
        idx = np.arange(f, f + STEP + 1)  # frame f is the alignment frame, not played
        dh = float(_yaw(cur_rot[0]) - _yaw(self.local_rot[w, f, 0]))
        rz = yaw_matrix(dh)
        rel = self.root_pos[w, idx, :2] - self.root_pos[w, f, :2]
        xy = rel @ rz[:2, :2].T + cur_pos[:2]
        z = self.root_pos[w, idx, 2]
        rot = self.local_rot[w, idx].copy()
        rot[:, 0] = rz @ rot[:, 0]
        aa = matrix_to_axis_angle(torch.as_tensor(cur_rot @ np.swapaxes(rot[0], -1, -2)))
        z_off = float(cur_pos[2] - z[0])
        out_p, out_r = [], []
        for i in range(1, STEP + 1):
            a = max(0.0, 1.0 - i / self.blend_frames)
            a = a * a * (3 - 2 * a)  # smoothstep decay
            out_r.append(axis_angle_to_matrix(aa * a).numpy() @ rot[i])
            out_p.append([xy[i, 0], xy[i, 1], z[i] + a * z_off])
        return np.array(out_p), np.stack(out_r), self.contacts[w, idx[1:]]

    def run(self, case: InteractionCase, frames: int) -> dict:
        """``frames`` frames after the case's seed (rounded up to whole steps), seed included."""
        origin, yaw = case.target.seat.frame()
        pos, rot = to_object_frame(case.seed_motion["root_pos"], case.seed_motion["local_rot"], origin, yaw)
        con = np.asarray(case.seed_motion.get("contacts", np.ones((len(pos), 4))), np.float32)
        P, R, C = [pos[-N_SEED:]], [rot[-N_SEED:]], [con[-N_SEED:]]
        picks = []
        for _ in range(max(1, math.ceil(frames / STEP))):
            p_all, r_all = np.concatenate(P)[-N_SEED:], np.concatenate(R)[-N_SEED:]
            w = self.search(_joints(p_all, r_all), case.object_bps, case.action)
            picks.append(w)
            p, r, c = self.play(w, p_all[-1], r_all[-1])
            P.append(p)
            R.append(r)
            C.append(c)
        pos_w, rot_w = from_object_frame(np.concatenate(P), np.concatenate(R), origin, yaw)
        n = N_SEED + frames
        return {"root_pos": pos_w[:n].astype(np.float32), "local_rot": rot_w[:n].astype(np.float32),
                "contacts": np.concatenate(C)[:n].astype(np.float32), "goal_index": np.zeros(n, np.int64),
                "reached": [True], "n_seed": N_SEED, "entries": picks}


# --------------------------------------------------------------------------- running


def _result_dict(res) -> dict:
    return {**result_dict(res), "texts": list(res.texts)}  # the texts say which frames hold which phase


def run_window_case(case: InteractionCase, pipe, seeds: Sequence[int], nn: NearestNeighbour | None,
                    config=None) -> dict[str, list[dict]]:
    """{method: [score per run]} for one window case: ground truth once, scenic once per seed
    (one batch), the nearest neighbour once per scenic run, as long as that run."""
    out = {"ground truth": [score_motion({**case.truth, "n_seed": N_SEED}, case)]}
    runs = pipe.rollouts([case.goal], surface=case.surface, seed_motion=case.seed_motion, config=config,
                         interactions={0: case.target}, begin_interaction=True, seeds=list(seeds))
    runs = [_result_dict(r) for r in runs]
    out["scenic"] = [score_motion(r, case) for r in runs]
    if nn is not None:
        lengths = [len(r["root_pos"]) - int(r["n_seed"]) for r in runs]
        longest = nn.run(case, max(lengths))
        out["nearest neighbour"] = [score_motion({k: (v[:N_SEED + n] if k in ("root_pos", "local_rot") else v)
                                                  for k, v in longest.items()}, case) for n in lengths]
    return out


def run_stage_case(case: StageCase, pipe, seeds: Sequence[int], config=None) -> list[list[dict]]:
    """[per seed: [score per sit / lie goal]] of one stage, all seeds in one batch."""
    s = case.scene
    runs = pipe.rollouts(s.goals, surface=s.surface, start=s.start.position, start_heading_deg=s.start.heading_deg,
                         config=config, planner=case.planner, seeds=list(seeds), interactions=s.interactions)
    return [score_stage(_result_dict(r), case) for r in runs]


_JOBS = None  # (window cases, stage cases, pipe, nn, config, repeats, seed) while ``evaluate`` runs (fork)


def _run_job(job: tuple[str, int]):
    cases, stages, pipe, nn, config, repeats, seed = _JOBS
    kind, c = job
    seeds = [seed + 1000 * r + c for r in range(repeats)]
    if kind == "window":
        return run_window_case(cases[c], pipe, seeds, nn, config)
    return run_stage_case(stages[c], pipe, seeds, config)


def summarise(name: str, runs: list[list[dict]], recogniser, classes: Sequence[str],
              reference_features: np.ndarray | None) -> MethodResult:
    """``runs[case][repeat]`` scores -> a ``protocol.MethodResult`` (see the module docstring)."""
    res = MethodResult(name)
    n_rep = max((len(r) for r in runs), default=0)
    # recogniser features of every run's windows, in one batch
    flat = [s for case in runs for s in case]
    if recogniser is not None and flat:
        sizes = [len(s["windows"]) for s in flat]
        allw = np.concatenate([s["windows"] for s in flat]) if sum(sizes) else np.zeros((0, WINDOW, 22, 3))
        feats, pred = recogniser.embed(allw) if len(allw) else (np.zeros((0, 1)), np.zeros(0, np.int64))
        at = np.cumsum([0] + sizes)
        for s, a, b in zip(flat, at[:-1], at[1:]):
            want = list(classes).index(s["action"]) if s["action"] in classes else -1
            s["features"] = feats[a:b]
            s["text_accuracy"] = float(np.mean(pred[a:b] == want)) if b > a else float("nan")
    per_case = {m: np.array([[case[r][m] if r < len(case) and m in case[r] else np.nan for r in range(n_rep)]
                             for case in runs], np.float64).reshape(len(runs), n_rep) for m in PER_RUN}
    for r in range(n_rep):
        row = {}
        for m in PER_RUN:
            v = per_case[m][:, r]
            row[m] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        if recogniser is not None and reference_features is not None:
            f = [case[r]["features"] for case in runs if r < len(case) and len(case[r].get("features", ()))]
            f = np.concatenate(f) if f else np.zeros((0, 1))
            row["fid"] = fid(f, reference_features) if len(f) >= 2 else float("nan")
        res.repeats.append(row)
    for m in PER_RUN:
        if m == "text_accuracy" and recogniser is None:
            continue
        v = per_case[m]
        rows = [row[np.isfinite(row)] for row in v]
        case_means = np.array([row.mean() for row in rows if len(row)])
        ci = mean_ci(case_means)[1]
        res.summary[m] = (float(np.nanmean(v)) if len(case_means) else float("nan"), ci)
    if res.repeats and "fid" in res.repeats[0]:
        res.summary["fid"] = mean_ci([row["fid"] for row in res.repeats])
    res.per_case = per_case
    return res


def evaluate(cases: Sequence[InteractionCase], stages: Sequence[StageCase], pipe, nn: NearestNeighbour | None,
             repeats: int = 3, seed: int = 0, recogniser=None, reference_features: np.ndarray | None = None,
             config=None, progress: Callable[[str], None] | None = None, workers: int = 1) -> list[MethodResult]:
    """Every method on every case (see the module docstring): one ``MethodResult`` per method,
    then one per stage. ``workers`` > 1 runs the cases in forked processes (one torch thread
    each); the seeds depend only on (repeat, case), so the numbers do not depend on it."""
    from scenic_usd.parallel import imap

    global _JOBS
    jobs = [("window", c) for c in range(len(cases))] + [("stage", c) for c in range(len(stages))]
    got = []
    _JOBS = (list(cases), list(stages), pipe, nn, config, repeats, seed)
    try:
        for job, out in zip(jobs, imap(_run_job, jobs, workers, start="fork", torch_threads=1), strict=True):
            got.append(out)
            if progress:
                progress(cases[job[1]].name if job[0] == "window" else stages[job[1]].name)
    finally:
        _JOBS = None
    classes = list(recogniser.cfg.classes) if recogniser is not None else []
    results = []
    window_out = got[:len(cases)]
    if cases:
        names = [m for m in METHODS if m in window_out[0]]
        for m in names:
            results.append(summarise(m, [o[m] for o in window_out], recogniser, classes, reference_features))
    for st, out in zip(stages, got[len(cases):]):
        # out[repeat][goal] -> runs[goal][repeat]
        per_goal = [[out[r][g] for r in range(len(out))] for g in range(len(out[0]) if out else 0)]
        results.append(summarise(f"{st.name}: scenic", per_goal, recogniser, classes, None))
    return results


def reference_features(recogniser, windows) -> np.ndarray:
    """Recogniser features of all windows of an ``InteractionWindows`` split (FID's reference)."""
    from scenic_usd.eval.recogniser import window_joints

    f, _ = recogniser.embed(window_joints(windows.root_pos, windows.rot6d))
    return f


def format_table(results: Sequence[MethodResult], title: str = "", markdown: bool = True) -> str:
    """Rows = metrics, columns = methods (``protocol.format_table`` with this table's columns)."""
    from scenic_usd.eval.protocol import format_table as table

    return table(results, markdown=markdown, title=title, columns=COLUMNS, by_metric=True)


__all__ = ["InteractionCase", "StageCase", "NearestNeighbour", "select_cases", "interaction_cases", "stage_case",
           "score_motion", "score_stage", "penetration_cm", "contact_gap_cm", "recogniser_windows", "evaluate",
           "summarise", "reference_features", "format_table", "window_actions", "COLUMNS", "METHODS"]
