"""Motion matching (Clavet 2016, Holden et al. 2020): the games industry's standard controller,
built on the same training windows as the model, as the baseline of the evaluation.

Database: every training window (40 frames on its own terrain patch) contributes an entry at
each frame f = 0..9, the frames with 30 frames of future. An entry's feature vector, in the
frame of the character at f (pelvis on the origin, facing +X), is

* pose (15): both ankles' positions (height above the ground under the pelvis) and
  velocities, and the pelvis velocity;
* trajectory (12): pelvis xy 10, 20 and 30 frames ahead and the facing direction there;
* terrain (3): ground height under those three future positions, relative to the ground now.

Each dimension is standardised over the database and each group weighted (``weights``). Entries
are tagged with their class (the majority label of the 30 frames after f), and a search only
looks at entries of the prompt's class: tag filtering, as games do for styles.

Runtime: every ``search_every`` frames the character's own pose features and the *desired*
future (a straight path towards the active goal at the class's typical speed, turning to the
goal's heading on arrival, with the scene's heights under it) form the query; the nearest entry
is played from f + 1 on, re-headed and moved onto the character, with the pelvis kept at the
entry's height above its own ground over the scene's ground (terrain following). At each jump
the offset between the pose being left and the new entry's pose decays over ``blend_frames``
(inertialisation, here as a decaying rotation offset per joint). Goal reaching follows the
diffusion rollout's rules, so both are scored on equal terms. No foot IK: like the diffusion
model without guidance, the feet land where the clip put them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_6d_to_matrix
from scenic_usd.body.skeleton import FOOT_JOINTS
from scenic_usd.errors import InputError
from scenic_usd.goal import Goal
from scenic_usd.data.fitting import sample_own_heights
from scenic_usd.eval.recogniser import window_labels
from scenic_usd.model.features import heading_from_matrix, wrap_angle
from scenic_usd.model.pipeline import GenerationResult, body_constants
from scenic_usd.scene.surface import ground_height

FUTURE = (10, 20, 30)
ANKLES = FOOT_JOINTS[:2]  # the heels
N_SEED = 10


@dataclass
class MotionMatchingConfig:
    search_every: int = 10  # frames played between searches
    blend_frames: int = 8  # frames over which a jump's pose offset decays
    weights: dict = field(default_factory=lambda: {"pose": 1.0, "trajectory": 1.5, "terrain": 1.0})
    max_segments: int = 40  # at most 30 x this many frames, as the diffusion rollout
    heading_tolerance_deg: float = 45.0
    arrive_m: float = 0.5  # the desired heading turns to the goal's within this distance


def _to_local(xy, origin_xy, heading):
    """Rotate world xy offsets (..., 2) into the frame at origin facing ``heading`` (broadcast)."""
    c, s = np.cos(-heading), np.sin(-heading)
    d = xy - origin_xy
    return np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], -1)


def pose_features(joints: np.ndarray, ground: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(..., 2, 22, 3) joints of the frame before and the frame itself, ground under the pelvis
    (...), heading (...) -> (..., 15) pose features (m, m/s at 30 fps)."""
    cur, prev = joints[..., 1, :, :], joints[..., 0, :, :]
    root = cur[..., 0, :]
    out = []
    for j in ANKLES:
        p = _to_local(cur[..., j, :2], root[..., :2], heading)
        out += [p, (cur[..., j, 2] - ground)[..., None]]
    for j in ANKLES + (0,):
        v = (cur[..., j, :] - prev[..., j, :]) * 30.0
        out += [_to_local(v[..., :2], 0.0, heading), v[..., 2:3]]
    return np.concatenate(out, -1)


class MotionMatcher:
    """Build once from training windows; call like ``ScenicPipeline`` to get a rollout."""

    def __init__(self, root_pos, rot6d, contacts, label_ids, patch, cell: float, classes: Sequence[str],
                 texts: Sequence[str] = (), text_ids=None, config: MotionMatchingConfig | None = None,
                 text_to_class: Callable[[str], str | None] | None = None):
        self.cfg = config or MotionMatchingConfig()
        self.classes = list(classes)
        root_pos = np.asarray(root_pos, np.float32)
        w, n = root_pos.shape[:2]
        if n < max(FUTURE) + 1:
            raise InputError("motion matching", f"windows need at least {max(FUTURE) + 1} frames, got {n}")
        mats = rotation_6d_to_matrix(torch.as_tensor(np.asarray(rot6d), dtype=torch.float32))
        joints, _ = forward_kinematics(torch.as_tensor(root_pos), mats)
        self.local_rot = mats.numpy()
        self.root_pos = root_pos
        self.contacts = np.asarray(contacts, np.float32)
        self.joints = joints.numpy()
        self.heading = heading_from_matrix(self.local_rot[:, :, 0])
        self.ground = sample_own_heights(patch, root_pos[..., :2], cell)  # (W, N) under the pelvis
        nf = n - max(FUTURE)
        wi, fi = np.meshgrid(np.arange(w), np.arange(nf), indexing="ij")
        self.entry_w, self.entry_f = wi.ravel(), fi.ravel()
        feats = self._entry_features(np.asarray(patch), cell)
        self.mean, self.std = feats.mean(0), feats.std(0) + 1e-3
        self.features = ((feats - self.mean) / self.std * self._dim_weights()).astype(np.float32)
        # tags: the majority class of the 30 frames after each entry
        lab = np.asarray(label_ids)
        self.entry_class = np.array([np.bincount(lab[a, b + 1:b + 31], minlength=len(self.classes)).argmax()
                                     for a, b in zip(self.entry_w, self.entry_f)], np.int64)
        travel = np.linalg.norm(root_pos[:, -1, :2] - root_pos[:, N_SEED - 1, :2], axis=-1) / (n - N_SEED)
        win_class = window_labels(lab, len(self.classes))
        self.speed = {c: float(np.median(travel[win_class == i])) for i, c in enumerate(self.classes)
                      if (win_class == i).any()}
        self.text_class = {}
        if text_ids is not None and len(texts):
            tid = np.asarray(text_ids)
            for t, c in zip(tid.ravel(), lab.ravel()):
                self.text_class.setdefault(texts[int(t)], self.classes[int(c)])
        self.text_to_class = text_to_class

    @classmethod
    def from_windows(cls, data, config: MotionMatchingConfig | None = None, **kw) -> "MotionMatcher":
        """From a ``MotionWindows`` split (the training windows)."""
        return cls(data.root_pos, data.rot6d, data.contacts, data.label_ids, data.patch, float(data.patch_cell[0]),
                   data.classes, data.texts, data.text_ids, config, **kw)

    # ------------------------------------------------------------------ features
    def _dim_weights(self) -> np.ndarray:
        w = self.cfg.weights
        return np.concatenate([np.full(15, w["pose"]), np.full(12, w["trajectory"]), np.full(3, w["terrain"])])

    def _entry_features(self, patch, cell) -> np.ndarray:
        a, f = self.entry_w, self.entry_f
        prev = np.maximum(f - 1, 0)
        pj = np.stack([self.joints[a, prev], self.joints[a, f]], 1)
        h = self.heading[a, f]
        pose = pose_features(pj, self.ground[a, f], h)
        fut = np.stack([f + k for k in FUTURE], 1)  # (E, 3)
        xy = self.root_pos[a[:, None], fut, :2]
        traj = _to_local(xy, self.root_pos[a, f, None, :2], h[:, None])
        dh = self.heading[a[:, None], fut] - h[:, None]
        dirs = np.stack([np.cos(dh), np.sin(dh)], -1)
        ground_fut = self.ground[a[:, None], fut] - self.ground[a, f][:, None]
        return np.concatenate([pose, traj.reshape(len(a), -1), dirs.reshape(len(a), -1), ground_fut], 1)

    def class_of(self, text: str) -> str | None:
        c = self.text_class.get(text)
        if c is None and self.text_to_class is not None:
            c = self.text_to_class(text)
        return c if c in self.speed else None

    # ------------------------------------------------------------------ rollout
    def __call__(self, goals: Sequence[Goal], surface=None, start=(0.0, 0.0, 0.0), start_heading_deg: float = 0.0,
                 seed_motion: dict | None = None, seed: int = 0, max_segments: int | None = None,
                 **_ignored) -> GenerationResult:
        """Play the database towards ``goals``; called like ``ScenicPipeline`` (deterministic:
        ``seed`` and the sampler options are accepted and ignored)."""
        goals = list(goals)
        if not goals:
            raise InputError("goals", "at least one goal is needed")
        cfg = self.cfg
        pelvis_h = body_constants()["pelvis_height"]
        flat_z = float(start[2])
        ground_at = lambda xy, z_hint: ground_height(surface, (xy[0], xy[1], z_hint), flat_z)  # noqa: E731
        if seed_motion is not None:
            pos = np.asarray(seed_motion["root_pos"], np.float32)[-N_SEED:]
            rot = np.asarray(seed_motion["local_rot"], np.float32)[-N_SEED:]
            con = np.asarray(seed_motion.get("contacts", np.ones((len(pos), 4))), np.float32)[-N_SEED:]
        else:
            h = math.radians(start_heading_deg)
            c, s = math.cos(h), math.sin(h)
            rot = np.tile(np.eye(3, dtype=np.float32), (N_SEED, 22, 1, 1))
            rot[:, 0] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
            pos = np.tile(np.array([start[0], start[1], start[2] + pelvis_h], np.float32), (N_SEED, 1))
            con = np.ones((N_SEED, 4), np.float32)
        P, R, C = list(pos), list(rot), list(con)
        G = [0] * len(P)
        T = [goals[0].text] * len(P)
        gi, reached, searches = 0, [False] * len(goals), 0
        max_frames = (max_segments or cfg.max_segments) * 30
        done = False
        while not done and len(P) - N_SEED < max_frames:
            g = goals[gi]
            last_goal = gi == len(goals) - 1
            cls = self.class_of(g.text) or "walk"
            w, f = self._search(np.stack(P[-2:]), np.stack(R[-2:]), g, last_goal, cls, ground_at)
            searches += 1
            new_p, new_r, new_c = self._play(w, f, P[-1], R[-1], ground_at)
            for p, r, c in zip(new_p, new_r, new_c):
                P.append(p)
                R.append(r)
                C.append(c)
                G.append(gi)
                T.append(g.text)
                d = float(np.hypot(p[0] - g.position[0], p[1] - g.position[1]))
                ok = d <= g.tolerance_m
                if ok and last_goal:
                    hd = float(heading_from_matrix(r[0]))
                    ok = abs(float(wrap_angle(hd - math.radians(g.heading_deg)))) <= math.radians(cfg.heading_tolerance_deg)
                if ok:
                    reached[gi] = True
                    if last_goal:
                        done = True
                        break
                    gi += 1
                    break
        return GenerationResult(root_pos=np.stack(P).astype(np.float32), local_rot=np.stack(R).astype(np.float32),
                                contacts=np.stack(C).astype(np.float32), texts=T, goal_index=np.array(G, np.int64),
                                reached=reached, segments=searches, n_seed=N_SEED)

    def _desired(self, root_xy, heading, goal: Goal, last_goal: bool, speed: float):
        """Desired pelvis xy and heading at each FUTURE offset (world)."""
        gxy = np.asarray(goal.position[:2], np.float64)
        d = gxy - root_xy
        dist = float(np.linalg.norm(d))
        travel = math.atan2(d[1], d[0]) if dist > 1e-6 else heading
        xy, hd = [], []
        for k in FUTURE:
            step = min(speed * k, dist)
            xy.append(root_xy + (d / dist * step if dist > 1e-6 else 0.0))
            remaining = dist - step
            if last_goal and remaining < self.cfg.arrive_m:
                hd.append(math.radians(goal.heading_deg))
            else:
                hd.append(travel)
        return np.array(xy), np.array(hd)

    def _search(self, pos2, rot2, goal, last_goal, cls, ground_at) -> tuple[int, int]:
        joints, _ = forward_kinematics(torch.as_tensor(pos2), torch.as_tensor(rot2))
        joints = joints.numpy()
        root = pos2[-1].astype(np.float64)
        heading = float(heading_from_matrix(rot2[-1, 0]))
        g0 = ground_at(root[:2], root[2])
        pose = pose_features(joints[None], np.array([g0]), np.array([heading]))[0]
        xy, hd = self._desired(root[:2], heading, goal, last_goal, self.speed[cls])
        traj = _to_local(xy, root[:2], heading).ravel()
        dirs = np.stack([np.cos(hd - heading), np.sin(hd - heading)], -1).ravel()
        terrain = np.array([ground_at(p, g0 + 0.5) - g0 for p in xy])
        q = np.concatenate([pose, traj, dirs, terrain])
        q = ((q - self.mean) / self.std * self._dim_weights()).astype(np.float32)
        cand = np.flatnonzero(self.entry_class == self.classes.index(cls))
        best = cand[np.argmin(((self.features[cand] - q) ** 2).sum(1))]
        return int(self.entry_w[best]), int(self.entry_f[best])

    def _play(self, w, f, cur_pos, cur_rot, ground_at):
        """Frames f+1 .. f+search_every of entry (w, f), placed on the character, with the
        jump's pose offset decaying over ``blend_frames``."""
        n = self.cfg.search_every
        idx = np.arange(f, f + n + 1)  # frame f is the alignment frame, not played
        h_db = self.heading[w, f]
        h_cur = float(heading_from_matrix(cur_rot[0]))
        dh = h_cur - h_db
        c, s = math.cos(dh), math.sin(dh)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
        rel = self.root_pos[w, idx, :2] - self.root_pos[w, f, :2]
        xy = rel @ rz[:2, :2].T + cur_pos[:2]
        above = self.root_pos[w, idx, 2] - self.ground[w, idx]  # pelvis height over its own ground
        rot = self.local_rot[w, idx].copy()
        rot[:, 0] = rz @ rot[:, 0]
        z = np.array([ground_at(p, cur_pos[2] - above[0] + 0.5) for p in xy]) + above
        # inertialisation: offsets from the new entry's frame f to the pose being left
        off = torch.as_tensor(cur_rot) @ torch.as_tensor(rot[0]).transpose(-1, -2)
        aa = matrix_to_axis_angle(off)
        z_off = float(cur_pos[2] - z[0])
        out_p, out_r = [], []
        for i in range(1, n + 1):
            a = max(0.0, 1.0 - i / self.cfg.blend_frames)
            a = a * a * (3 - 2 * a)  # smoothstep decay
            r = axis_angle_to_matrix(aa * a) @ torch.as_tensor(rot[i])
            out_r.append(r.numpy().astype(np.float32))
            out_p.append(np.array([xy[i, 0], xy[i, 1], z[i] + a * z_off], np.float32))
        return out_p, out_r, list(self.contacts[w, idx[1:]])


def nearest_phrase_class(embed: Callable[[list[str]], np.ndarray]) -> Callable[[str], str]:
    """Prompt -> the class of the nearest of the dataset's phrasings (``motion.labels.PHRASES``)
    in a text space (``embed``: texts -> (n, d), e.g. a model's ``TextConditioner.embed``), for
    prompts the database has never seen ("walk upstairs like a zombie")."""
    from scenic_usd.motion.labels import PHRASES

    names = [(c, p) for c, ps in PHRASES.items() for p in ps]
    table: list[np.ndarray] = []  # embedded on first use: it may load a sentence encoder

    def classify(text: str) -> str:
        if not table:
            table.append(np.asarray(embed([p for _, p in names]), np.float64))
        e = np.asarray(embed([text]), np.float64)[0]
        return names[int(np.argmin(np.linalg.norm(table[0] - e, axis=1)))][0]

    return classify
