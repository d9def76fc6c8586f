"""Autoregressive rollout over a goal list: arbitrarily long motion from 40-frame windows.

Loop (one *segment* per iteration)
----------------------------------
1. The last ``k`` = 10 frames so far are the seed. The first seed is a standing rest pose
   (identity joint rotations, pelvis at the start's ground + the proxy's standing pelvis
   height, facing the start heading, all four feet in contact), or the last 10 of given frames.
2. The *sub-goal*: the active goal if its horizontal distance from the root is at most the
   reach (how far training windows with the nearest known text travel in 30 frames:
   ``ModelBundle.reach_for``; or ``RolloutConfig.reach_m``), with the goal's heading;
   otherwise the point one reach towards it, facing the direction of travel, at the
   ground height found there (``SurfaceField.height_below`` up to 1 m above the current
   ground, else interpolated). The window is canonicalised to this sub-goal (goal-centric
   model) or to its first frame with the sub-goal as the goal token (ablation).
3. A ``HeightPatch`` (128 x 128 at 5 cm) of the surface is rasterised around the segment;
   scene tokens are re-sampled from it along the current x0 estimate's root path at every
   denoising step (see ``scenic_usd.model.scene``).
4. The sampler (DDPM over 100 steps, or DDIM) produces x0; the physics/smoothness guidance
   refines the final x0; frames 10..39 (30 new frames) are decoded to the world.
5. The first new frame within the goal's ``tolerance_m`` (horizontal) ends the segment there
   and activates the next goal. For the last goal the heading must also be within
   ``heading_tolerance_deg``; then the rollout stops. It also stops after ``max_segments``.

Text: each new frame takes the active goal's text; its 64-d vector ramps linearly over
``BLEND_FRAMES`` frames from the previous text's vector (state carried across segments).
Optional classifier-free guidance on text (``cfg_scale`` != 1; needs a model trained with
text dropout): x0 = x0_uncond + s (x0_cond - x0_uncond).

Everything random comes from one ``torch.Generator`` seeded with ``seed``: the same inputs and
seed give the same motion.

Speed: batch-1 sampling is latency-bound; callers on shared machines should run it with
``torch.set_num_threads(1)``. About 40 frames/s with DDPM (100 steps) and 100 frames/s with
DDIM (20 steps) on one core, guidance included; with more torch threads than free cores,
OpenMP spin-waiting can make it 100x slower.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
import torch

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.proxy import BodyProxy, pose_points, surface_points
from scenic_usd.body import smpl_neutral
from scenic_usd.body.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from scenic_usd.diffusion.guidance import GuidanceConfig, guide_x0
from scenic_usd.diffusion.samplers import make_sampler, sample
from scenic_usd.errors import InputError
from scenic_usd.goal import Goal
from scenic_usd.model.bundle import ModelBundle, load_model
from scenic_usd.model.denoiser import Denoiser
from scenic_usd.model.features import (
    CONTACT_JOINTS,
    Frame,
    N_JOINTS,
    from_canonical,
    goal_vector,
    heading_from_6d,
    pack_features,
    to_canonical,
    unpack_features,
    wrap_angle,
)
from scenic_usd.model.scene import STEP_UP, HeightPatch, root_path, scene_features, straight_path
from scenic_usd.model.text import BLEND_FRAMES, TextBlendState, TextConditioner, blend_text_sequence
from scenic_usd.scene.surface import ground_height


@lru_cache(maxsize=1)
def body_constants() -> dict:
    """Standing pelvis height, foot joint heights above the sole, and coarse proxy points."""
    proxy = BodyProxy.build(segments=8)
    pts, idx = surface_points(smpl_neutral.GEOMS, spacing=0.08, seed=0)
    return {
        "pelvis_height": float(proxy.joints_rest[0, 2]),
        "foot_heights": torch.tensor(proxy.joints_rest[list(CONTACT_JOINTS), 2], dtype=torch.float32),
        "points_local": torch.tensor(pts, dtype=torch.float32),
        "points_joint": torch.tensor(idx, dtype=torch.long),
    }


def _planned_subgoal(planner, cur, goal, reach: float):
    """(x, y, support z, heading) one reach along the planned path, or None (no planner, or no
    path from where the character stands now, e.g. it cut a corner into an obstacle's margin:
    that segment then aims straight at the goal)."""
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
    return path.next_subgoal(xy, reach)


@dataclass
class RolloutConfig:
    sampler: str = "ddpm"  # "ddpm" (all schedule steps) or "ddim"
    steps: int | None = None  # DDIM steps (default 20); ignored by DDPM
    eta: float = 0.0  # DDIM stochasticity
    max_segments: int = 40
    reach_m: float | None = None  # sub-goal spacing; None: from the bundle, per text
    heading_tolerance_deg: float = 45.0
    cfg_scale: float = 1.0
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    blend_frames: int = BLEND_FRAMES
    include_seed: bool = True  # the output starts with the 10 seed frames
    seed: int = 0


@dataclass
class ProgressEvent:
    segment: int  # 0-based segment being generated
    max_segments: int
    step: int  # denoising steps done in this segment (1..steps)
    steps: int
    frames: int  # frames generated so far (before this segment)
    goal_index: int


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

    @property
    def num_frames(self) -> int:
        return len(self.root_pos)


class ScenicPipeline:
    """model + bundle + sampler wiring; call it with goals to get a :class:`GenerationResult`."""

    def __init__(self, model: Denoiser, bundle: ModelBundle, text: TextConditioner | None = None,
                 device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.bundle = bundle
        self.text = text if text is not None else bundle.conditioner()
        self.schedule = bundle.make_schedule().to(self.device)
        self.normalizer = bundle.normalizer.to(self.device)
        self.cfg = bundle.config

    @classmethod
    def from_pretrained(cls, path, device="cpu", text: TextConditioner | None = None) -> "ScenicPipeline":
        model, bundle = load_model(path, device)
        return cls(model, bundle, text, device)

    # ------------------------------------------------------------------ helpers
    def rest_seed(self, start, heading_deg: float):
        k = self.cfg.n_seed
        h = math.radians(heading_deg)
        c, s = math.cos(h), math.sin(h)
        rot = torch.eye(3).repeat(k, N_JOINTS, 1, 1)
        rot[:, 0] = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pos = torch.tensor(start, dtype=torch.float32).reshape(1, 3).repeat(k, 1)
        pos[:, 2] += body_constants()["pelvis_height"]
        return pos, matrix_to_rotation_6d(rot), torch.ones(k, 4)

    def _decode_world(self, x0: torch.Tensor, frame: Frame):
        """Normalised features -> world joints (B, N, 22, 3), proxy points, contacts, root, 6D."""
        rot6d, pos, con = unpack_features(self.normalizer.denormalize(x0))
        pos, rot6d = from_canonical(pos, rot6d, frame)
        mats = rotation_6d_to_matrix(rot6d)
        joints, grot = forward_kinematics(pos, mats)
        bc = body_constants()
        pts = pose_points(bc["points_local"].to(x0), bc["points_joint"].to(x0.device), grot, joints)
        return joints, pts, con, pos, mats

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def __call__(
        self,
        goals: Sequence[Goal],
        surface=None,
        start: Sequence[float] = (0.0, 0.0, 0.0),
        start_heading_deg: float = 0.0,
        seed_motion: dict | None = None,
        config: RolloutConfig | None = None,
        progress: Callable[[ProgressEvent], None] | None = None,
        planner=None,
        **overrides,
    ) -> GenerationResult:
        """Generate motion visiting ``goals`` in order.

        surface: a ``SurfaceField`` (or anything with ``height_below``), or None for flat
        ground at the start's height. start: ground position (x, y, z) of the character;
        seed_motion: optional dict with ``root_pos`` (F, 3) and ``local_rot`` (F, 22, 3, 3)
        (and ``contacts`` (F, 4)), F >= 10, replacing the standing start. planner: a
        ``scene.planner.NavGrid``: each segment's sub-goal is then one reach along a path planned
        from where the character is (None: along the straight line to the goal). ``overrides``
        set ``RolloutConfig`` fields.
        """
        cfg = replace(config or RolloutConfig(), **overrides)
        goals = list(goals)
        if not goals:
            raise InputError("goals", "at least one goal is needed")
        dev, k, n = self.device, self.cfg.n_seed, self.cfg.n_frames
        gen = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
        sampler = make_sampler(self.schedule, cfg.sampler, cfg.steps, cfg.eta)
        nsteps = len(sampler.timesteps)
        bc = body_constants()
        pelvis_h = bc["pelvis_height"]

        # -- history (world): lists of per-frame tensors
        if seed_motion is not None:
            rp = torch.as_tensor(np.asarray(seed_motion["root_pos"]), dtype=torch.float32)
            lr = torch.as_tensor(np.asarray(seed_motion["local_rot"]), dtype=torch.float32)
            if rp.ndim != 2 or len(rp) < k or lr.shape != (len(rp), N_JOINTS, 3, 3):
                raise InputError("seed_motion", f"needs root_pos (F, 3) and local_rot (F, 22, 3, 3) with F >= {k}")
            con = seed_motion.get("contacts")
            con = torch.ones(len(rp), 4) if con is None else torch.as_tensor(np.asarray(con), dtype=torch.float32)
            pos, rot6d, con = rp[-k:], matrix_to_rotation_6d(lr[-k:]), con[-k:]
            ground0 = ground_height(surface, pos[-1].numpy(), float(pos[-1, 2]) - pelvis_h)
        else:
            ground0 = float(start[2])
            pos, rot6d, con = self.rest_seed(start, start_heading_deg)
        H_pos, H_rot, H_con = [pos], [rot6d], [con]
        H_goal = [np.zeros(k, np.int64)]
        H_text = [[goals[0].text] * k]
        text_ids: dict[str, int] = {}
        tid = lambda t: text_ids.setdefault(t, len(text_ids))  # noqa: E731
        first_emb = torch.from_numpy(self.text.embed([goals[0].text])).to(dev)
        H_temb = [first_emb.expand(k, -1)]
        blend = TextBlendState(first_emb, first_emb, first_emb, torch.tensor([float(cfg.blend_frames)], device=dev),
                               torch.tensor([tid(goals[0].text)], device=dev))
        ground = ground0
        gi = 0
        reached = [False] * len(goals)
        n_frames_out = k
        segments = 0

        for seg in range(cfg.max_segments):
            segments = seg + 1
            g = goals[gi]
            seed_pos = torch.cat(H_pos)[-k:].to(dev)
            seed_rot = torch.cat(H_rot)[-k:].to(dev)
            seed_con = torch.cat(H_con)[-k:].to(dev)
            cur = seed_pos[-1]
            ground = ground_height(surface, cur.cpu().numpy(), ground)
            # -- sub-goal
            gxy = torch.tensor(g.position[:2], dtype=torch.float32, device=dev)
            new_emb = torch.from_numpy(self.text.embed([g.text])).to(dev)
            reach = cfg.reach_m if cfg.reach_m is not None else self.bundle.reach_for(new_emb[0].cpu().numpy())
            dvec = gxy - cur[:2]
            dist = float(dvec.norm())
            planned = _planned_subgoal(planner, cur, g, reach)
            if planned is not None:  # along the path around obstacles (scene.planner), re-planned here
                sub_xy = torch.tensor(planned[:2], dtype=torch.float32, device=dev)
                sub_h, sub_z = float(planned[3]), float(planned[2])
                if np.allclose(planned[:2], g.position[:2], atol=1e-4):  # the final approach: the goal itself
                    sub_z = float(g.position[2])
            elif dist > reach:
                sub_xy = cur[:2] + dvec / dist * reach
                sub_h = math.atan2(float(dvec[1]), float(dvec[0]))
                a = reach / dist
                guess = ground + a * (g.position[2] - ground)
                sub_z = ground_height(surface, (float(sub_xy[0]), float(sub_xy[1]), max(ground, g.position[2]) + STEP_UP),
                                     guess)
            else:
                sub_xy, sub_h, sub_z = gxy, math.radians(g.heading_deg), float(g.position[2])
            goal_frame = Frame(torch.cat([sub_xy, torch.tensor([sub_z], device=dev)])[None], torch.tensor([sub_h], device=dev))
            if self.cfg.canonicalization:
                frame = goal_frame
                goal_vec = None
            else:
                g0 = ground_height(surface, seed_pos[0].cpu().numpy(), ground)
                frame = Frame(torch.cat([seed_pos[0, :2], torch.tensor([g0], device=dev)])[None],
                              heading_from_6d(seed_rot[0, 0])[None])
                goal_vec = goal_vector(goal_frame, frame)
            mid = (0.5 * (cur[:2] + sub_xy)).cpu().numpy()
            patch = HeightPatch.from_surface(surface, mid, max(ground, sub_z)).to(dev) if surface is not None \
                else HeightPatch.flat(ground0, tuple(mid)).to(dev)

            # -- seed features, text
            p_c, r_c = to_canonical(seed_pos[None], seed_rot[None], frame)
            seed_x = self.normalizer.normalize(pack_features(r_c, p_c, seed_con[None]))
            ids = torch.full((1, n - k), tid(g.text), device=dev)
            fut_emb, _ = blend_text_sequence(new_emb[None].expand(1, n - k, -1), ids, cfg.blend_frames, blend)
            text = torch.cat([torch.cat(H_temb)[-k:][None].to(dev), fut_emb], 1)

            # -- scene path: straight-line guess first, then each step's x0 estimate
            seed_heading = heading_from_6d(r_c[..., 0, :])
            gv = goal_vector(goal_frame, frame)
            tgt = gv[:, :3] + torch.tensor([0.0, 0.0, pelvis_h], device=dev)
            path = list(straight_path(p_c, seed_heading, tgt, torch.atan2(gv[:, 4], gv[:, 3]), n))
            cfg_on = cfg.cfg_scale != 1.0
            drop = torch.tensor([False, True], device=dev) if cfg_on else None

            def model_fn(x_t, t, i, seg=seg):
                tt = torch.full((1,), t, device=dev, dtype=torch.long)
                ab = self.schedule.alphas_cumprod[tt]
                scene = scene_features(path[0], path[1], frame, patch) if self.cfg.scene_embedding else None
                if cfg_on:
                    rep = lambda v: None if v is None else torch.cat([v, v])  # noqa: E731
                    x0c, x0u = self.model(rep(x_t), tt.expand(2), rep(seed_x), rep(text), rep(scene), rep(goal_vec),
                                          text_drop=drop, alpha_bar=ab.expand(2)).chunk(2)
                    x0 = x0u + cfg.cfg_scale * (x0c - x0u)
                    x0 = torch.cat([seed_x, x0[:, k:]], 1)
                else:
                    x0 = self.model(x_t, tt, seed_x, text, scene, goal_vec, alpha_bar=ab)
                rp_, hd_ = root_path(x0, self.normalizer)
                path[0] = torch.cat([p_c, rp_[:, k:]], 1)
                path[1] = torch.cat([seed_heading, hd_[:, k:]], 1)
                if progress is not None:
                    progress(ProgressEvent(seg, cfg.max_segments, i + 1, nsteps, n_frames_out, gi))
                return x0

            def final_fn(x0):
                if not cfg.guidance.enabled:
                    return x0
                dec = lambda x: self._decode_world(x, frame)[:3]  # noqa: E731
                # smooth the rotation and root channels, never the contact ones
                return guide_x0(x0, dec, patch.sample, bc["foot_heights"].to(dev), cfg.guidance, n_fixed=k,
                                smooth_dims=N_JOINTS * 6 + 3)

            x0 = sample(model_fn, sampler, (1, n, self.cfg.feature_dim), gen, final_fn=final_fn)
            x0 = torch.cat([seed_x, x0[:, k:]], 1)
            _, _, con_new, pos_w, mats = self._decode_world(x0, frame)
            new_pos, new_rot = pos_w[0, k:], matrix_to_rotation_6d(mats[0, k:])
            new_con = (con_new[0, k:] > 0.5).float()
            # -- goal reached?
            m = n - k
            dxy = (new_pos[:, :2] - gxy).norm(dim=-1)
            ok = dxy <= g.tolerance_m
            last = gi == len(goals) - 1
            if last:
                hd = heading_from_6d(new_rot[:, 0])
                ok &= wrap_angle(hd - math.radians(g.heading_deg)).abs() <= math.radians(cfg.heading_tolerance_deg)
            hit = torch.nonzero(ok).flatten()
            keep = int(hit[0]) + 1 if len(hit) else m
            H_pos.append(new_pos[:keep].cpu())
            H_rot.append(new_rot[:keep].cpu())
            H_con.append(new_con[:keep].cpu())
            H_goal.append(np.full(keep, gi, np.int64))
            H_text.append([g.text] * keep)
            kept_emb, blend = blend_text_sequence(new_emb[None].expand(1, keep, -1), ids[:, :keep], cfg.blend_frames, blend)
            H_temb.append(kept_emb[0])
            n_frames_out += keep
            if len(hit):
                reached[gi] = True
                if last:
                    break
                gi += 1

        pos = torch.cat(H_pos).numpy()
        rot = rotation_6d_to_matrix(torch.cat(H_rot)).numpy()
        con = torch.cat(H_con).numpy()
        goal_idx = np.concatenate(H_goal)
        texts = [t for chunk in H_text for t in chunk]
        s = 0 if cfg.include_seed else k
        return GenerationResult(
            root_pos=pos[s:].astype(np.float32), local_rot=rot[s:].astype(np.float32), contacts=con[s:].astype(np.float32),
            texts=texts[s:], goal_index=goal_idx[s:], reached=reached, segments=segments,
            n_seed=k if s == 0 else 0, fps=self.bundle.fps,
        )
