import math
from dataclasses import replace

import torch

from scenic_usd.diffusion.guidance import GuidanceConfig, goal_loss, guidance_losses, guide_x0
from scenic_usd.model.features import Frame, N_FRAMES, N_JOINTS, N_SEED, Normalizer, heading_from_6d
from scenic_usd.model.pipeline import ScenicPipeline, body_constants, decode_world
from scenic_usd.model.scene import HeightPatch
from scenic_usd.model.seed import arms_down_seed

torch.set_num_threads(1)


class _Decoder:
    """The pipeline's decoding (features -> world joints, proxy points, contacts) without a model."""

    def __init__(self):
        self.normalizer = Normalizer.identity()

    def decode(self, x0, frame, point_index=None):
        return decode_world(x0, frame, self.normalizer, point_index=point_index)


def _sunk_standing_motion(depth=0.08):
    # a standing pose whose future frames sink `depth` below flat ground at z = 0, with jitter
    pos, rot6d = arms_down_seed(N_SEED, body_constants()["pelvis_height"])
    pos, rot6d = torch.from_numpy(pos), torch.from_numpy(rot6d)
    pos = pos[:1].repeat(N_FRAMES, 1)
    rot6d = rot6d[:1].repeat(N_FRAMES, 1, 1)
    g = torch.Generator().manual_seed(0)
    pos[N_SEED:, 2] -= depth
    pos[N_SEED:, :2] += 0.01 * torch.randn(N_FRAMES - N_SEED, 2, generator=g).cumsum(0)
    x = torch.cat([rot6d.flatten(-2), pos, torch.ones(N_FRAMES, 4)], -1)
    return x[None]


def test_guidance_reduces_the_physics_loss_of_a_penetrating_motion():
    x0 = _sunk_standing_motion()
    frame = Frame(torch.zeros(1, 3), torch.zeros(1))
    dec = _Decoder()
    decode = lambda x, point_index=None: dec.decode(x, frame, point_index)[:3]  # noqa: E731
    patch = HeightPatch.flat(0.0)
    feet = body_constants()["foot_heights"]
    cfg = GuidanceConfig()
    contact = torch.ones(1, N_FRAMES, 4)
    before = guidance_losses(x0, decode, patch.sample, feet, contact, cfg, first=N_SEED)
    assert before["penetration"] > 0 and before["contact"] > 0
    pose = N_JOINTS * 6 + 3  # the pipeline smooths the rotation and root channels
    out = guide_x0(x0, decode, patch.sample, feet, cfg, n_fixed=N_SEED, smooth_dims=pose)
    after = guidance_losses(out, decode, patch.sample, feet, contact, cfg, first=N_SEED)
    phys = lambda d: float(d["contact"] + d["penetration"])  # noqa: E731
    assert phys(after) < 0.1 * phys(before)
    # the smoothing after each Adam step is what lets 20 steps do the work of 40
    plain = guide_x0(x0, decode, patch.sample, feet, replace(cfg, project_lambda=0.0), n_fixed=N_SEED, smooth_dims=pose)
    worse = guidance_losses(plain, decode, patch.sample, feet, contact, cfg, first=N_SEED)
    assert float(after["total"]) < 0.5 * float(worse["total"])
    assert float(after["total"]) < float(before["total"])
    assert torch.equal(out[:, :N_SEED], x0[:, :N_SEED]), "seed frames must not move"
    assert torch.isfinite(out).all()
    # the fix is a lift, not a teleport: root heights move up by at most ~the depth
    dz = out[0, N_SEED:, 134] - x0[0, N_SEED:, 134]
    assert float(dz.mean()) > 0.02 and float(dz.abs().max()) < 0.3


def test_disabled_guidance_is_identity():
    x0 = _sunk_standing_motion()
    out = guide_x0(x0, lambda x: None, None, None, GuidanceConfig(enabled=False))
    assert out is x0
    assert math.isclose(GuidanceConfig().physics_weight, 3.0) and math.isclose(GuidanceConfig().smooth_weight, 50.0)


def test_temporal_smooth_keeps_lines_and_fixed_frames_and_removes_jitter():
    from scenic_usd.diffusion.guidance import temporal_smooth

    t = torch.arange(40, dtype=torch.float32)
    line = torch.stack([2.0 * t + 1.0, -t], -1)[None]  # (1, 40, 2): straight lines pass unchanged
    torch.testing.assert_close(temporal_smooth(line, 10, 3.0), line, atol=1e-4, rtol=0)
    g = torch.Generator().manual_seed(0)
    noisy = line + torch.randn(line.shape, generator=g)
    out = temporal_smooth(noisy, 10, 3.0, dims=1)
    torch.testing.assert_close(out[:, :10], noisy[:, :10])  # seed frames held
    torch.testing.assert_close(out[..., 1], noisy[..., 1])  # channels past dims untouched
    err_in = (noisy[0, 10:, 0] - line[0, 10:, 0]).pow(2).mean()
    err_out = (out[0, 10:, 0] - line[0, 10:, 0]).pow(2).mean()
    assert err_out < 0.5 * err_in
    assert temporal_smooth(noisy, 10, 0.0) is noisy


def test_the_goal_term_puts_the_arrival_frame_on_the_goal():
    # a walk-like root path along +X that stops 15 cm short of the goal and 0.3 rad off its heading
    x0 = _sunk_standing_motion(depth=0.0)
    x0[0, :, 132] = torch.cat([torch.zeros(N_SEED), torch.linspace(0.03, 1.0, N_FRAMES - N_SEED)])
    x0[0, :, 133] = 0.0
    target_xy, target_h = torch.tensor([[1.15, 0.0]]), torch.tensor([0.3])
    frame = Frame(torch.zeros(1, 3), torch.zeros(1))
    dec = _Decoder()
    decode = lambda x, point_index=None: dec.decode(x, frame, point_index)[:3]  # noqa: E731
    last = N_FRAMES - 1

    def goal_fn(x):
        return goal_loss(x[:, last, 132:134], heading_from_6d(x[:, last, :6]), target_xy, target_h)

    patch = HeightPatch.flat(0.0)
    feet = body_constants()["foot_heights"]
    pose = N_JOINTS * 6 + 3  # smoothed as the pipeline smooths them
    out = guide_x0(x0, decode, patch.sample, feet, GuidanceConfig(), n_fixed=N_SEED, goal_fn=goal_fn, smooth_dims=pose)
    free = guide_x0(x0, decode, patch.sample, feet, GuidanceConfig(), n_fixed=N_SEED, smooth_dims=pose)
    miss = lambda x: float((x[0, last, 132:134] - target_xy[0]).norm())  # noqa: E731
    assert miss(free) > 0.1, "without the goal term the end stays short"
    assert miss(out) < 0.05  # the final smoothing leaves a few cm; the pipeline warps them away (test_generate_quality)
    assert abs(float(heading_from_6d(out[0, last, :6])) - 0.3) < 0.1  # from 0.3 off; the warp takes the rest
    # the correction is spread over the frames before, not a jump at the last one
    step = (out[0, N_SEED:, 132:134].diff(dim=0)).norm(dim=-1)
    assert float(step.max()) < 2.5 * float(step.mean())


def test_a_foot_the_labels_call_free_is_not_pulled_to_the_ground():
    """The model's contact channel says "contact" on every frame of a body hovering 15 cm up
    (generated channels flicker like that in swing): thresholded as it is, the contact term
    pulls the body down; cleaned by the pipeline (a foot far above the ground is not in
    contact), it leaves it where it is."""
    x0 = _sunk_standing_motion(depth=-0.15)
    frame = Frame(torch.zeros(1, 3), torch.zeros(1))
    dec = _Decoder()
    decode = lambda x, point_index=None: dec.decode(x, frame, point_index)[:3]  # noqa: E731
    patch = HeightPatch.flat(0.0)
    feet = body_constants()["foot_heights"]

    class _Pipe:  # what ScenicPipeline.contact_labels reads
        bundle = type("B", (), {"fps": 30})()

    labels = lambda j, c: ScenicPipeline.contact_labels(_Pipe(), j, c, patch)  # noqa: E731
    joints, _, con = decode(x0)
    assert float(con.min()) == 1.0 and float(labels(joints, con)[:, N_SEED:].sum()) == 0.0  # the seed stands
    raw = guide_x0(x0, decode, patch.sample, feet, GuidanceConfig(), n_fixed=N_SEED)
    clean = guide_x0(x0, decode, patch.sample, feet, GuidanceConfig(), n_fixed=N_SEED, contact_fn=labels)
    drop = lambda out: float((x0[0, N_SEED:, 134] - out[0, N_SEED:, 134]).mean())  # noqa: E731 - root z
    assert drop(raw) > 0.10  # pulled almost all the way down (13.9 cm)
    assert abs(drop(clean)) < 0.02  # 1.2 cm: the smoothness term at the junction with the seed


def test_sit_and_lie_segments_are_smoothed_with_their_own_lambda(monkeypatch):
    """The interaction model's segments get ``interaction_smooth_lambda`` (its still holds
    fidget under the navigation model's light smoothing: see GuidanceConfig), the navigation
    model's keep ``smooth_lambda``."""
    from types import SimpleNamespace

    import scenic_usd.diffusion.guidance as G
    from scenic_usd.model.interaction import InteractionModel

    seen = []
    monkeypatch.setattr(G, "guide_x0", lambda x0, dec, height, feet, cfg, **kw: seen.append(cfg) or x0)
    me = SimpleNamespace(cfg=SimpleNamespace(n_seed=10), normalizer=Normalizer.identity())
    target = SimpleNamespace(sdf=torch.zeros(1), action="sit")
    seg = SimpleNamespace(target=target, patch=HeightPatch.flat(0.0), frame=Frame(torch.zeros(1, 3), torch.zeros(1)),
                          rows=[SimpleNamespace(target=target)])
    cfg = G.GuidanceConfig()
    InteractionModel.guide(me, seg, torch.zeros(1, 40, 139), cfg)
    assert seen[0].smooth_lambda == cfg.interaction_smooth_lambda == 400.0
    assert (seen[0].steps, seen[0].lr, seen[0].project_lambda) == (20, 0.05, 0.09)  # its own steps too
    assert cfg.smooth_lambda == 3.0  # the caller's config is not changed


def test_adam_is_torch_adam_step_by_step():
    from scenic_usd.diffusion.guidance import Adam

    g = torch.Generator().manual_seed(1)
    ours = torch.randn(3, 7, generator=g)
    theirs = ours.clone().requires_grad_(True)
    opt, ref = Adam(ours, lr=0.05), torch.optim.Adam([theirs], lr=0.05)
    for _ in range(25):
        grad = torch.randn(3, 7, generator=g) * 10 ** torch.randint(-6, 2, (3, 7), generator=g)
        opt.step(grad)
        theirs.grad = grad.clone()
        ref.step()
        torch.testing.assert_close(ours, theirs.detach(), atol=1e-6, rtol=0)


def test_the_penetration_term_on_the_points_near_the_surface_is_the_whole_term():
    """The active set (points < active_margin above the surface) gives the objective that all
    points give, on a body sunk into a step: its terms after guidance match either way."""
    from scenic_usd.diffusion.guidance import ActivePoints

    x0 = _sunk_standing_motion(depth=0.05)
    frame = Frame(torch.zeros(1, 3), torch.zeros(1))
    dec = _Decoder()
    decode = lambda x, point_index=None: dec.decode(x, frame, point_index)[:3]  # noqa: E731
    heights = torch.zeros(1, 32, 32)
    heights[:, :, 16:] = 0.06  # a 6 cm step under the right half of the body
    patch = HeightPatch(heights, 0.05)
    feet = body_constants()["foot_heights"]
    with torch.no_grad():
        _, points, _ = decode(x0)
    active = ActivePoints.near_surface(points, patch.sample, N_SEED, 0.1, 0.5)
    depth = patch.sample(points[..., :2]) - points[..., 2]
    near = (depth > -0.1)[:, N_SEED:]
    assert int(active.mask.sum()) == int(near.sum()) and 0 < int(near.sum()) < near.numel() // 2
    assert active.count == (N_FRAMES - N_SEED) * points.shape[2]
    # the penetration on the active points is the penetration on all of them
    contact = torch.ones(1, N_FRAMES, 4)
    full = guidance_losses(x0, decode, patch.sample, feet, contact, GuidanceConfig(), first=N_SEED)
    part = guidance_losses(x0, decode, patch.sample, feet, contact, GuidanceConfig(), first=N_SEED, active=active)
    torch.testing.assert_close(part["penetration"], full["penetration"], rtol=1e-5, atol=0)
    pose = N_JOINTS * 6 + 3
    outs = [guide_x0(x0, decode, patch.sample, feet, GuidanceConfig(active_margin=m), n_fixed=N_SEED, smooth_dims=pose)
            for m in (0.0, 0.1)]
    after = [guidance_losses(o, decode, patch.sample, feet, contact, GuidanceConfig(), first=N_SEED) for o in outs]
    for key in ("contact", "penetration", "smoothness"):
        torch.testing.assert_close(after[1][key], after[0][key], rtol=0.05, atol=1e-7)


def test_one_windows_active_set_is_its_row_of_a_batchs():
    """A window alone (indices as they are) and in a padded batch (sorted, masked) looks at the same points."""
    from scenic_usd.diffusion.guidance import ActivePoints

    torch.manual_seed(0)
    points = torch.rand(2, N_FRAMES, 50, 3) * torch.tensor([1.0, 1.0, 0.4])
    heights = torch.zeros(1, 32, 32)
    heights[:, :, 16:] = 0.06
    patch = HeightPatch(heights, 0.05).expand(2)
    both = ActivePoints.near_surface(points, patch.sample, N_SEED, 0.1, 0.5)
    for b in range(2):
        one = ActivePoints.near_surface(points[b:b + 1], patch[b].sample, N_SEED, 0.1, 0.5)
        n = int(both.mask[b].sum())
        assert one.index.shape == (1, n) and bool((one.mask == 1).all()) and one.count == both.count
        assert torch.equal(one.index[0], both.index[b, :n])


def test_closed_form_terms_match_their_definitions_and_autograd():
    """``_PhysicsTerms`` (values and gradients written out) against autograd through the loss
    definitions, on a batch of two windows over a stepped surface, with all points and with the
    active set, in float64."""
    from scenic_usd.body.skeleton import FOOT_JOINTS
    from scenic_usd.diffusion.guidance import (ActivePoints, _PhysicsTerms, foot_contact_loss, penetration_loss,
                                               smoothness_loss)

    g = torch.Generator().manual_seed(1)
    b, n, p, first = 2, 14, 30, 3
    heights = torch.zeros(2, 32, 32, dtype=torch.float64)
    heights[:, :, 16:] = 0.06
    patch = HeightPatch(heights, 0.05)
    patch.heights = patch.heights.double()
    joints = (0.3 * torch.randn(b, n, N_JOINTS, 3, generator=g, dtype=torch.float64)).cumsum(1) * 0.1
    joints[..., 2] = joints[..., 2].abs() * 0.2
    points = 0.4 * torch.rand(b, n, p, 3, generator=g, dtype=torch.float64) - 0.2
    points[..., 2] = 0.1 * torch.randn(b, n, p, generator=g, dtype=torch.float64)
    contact = (torch.rand(b, n, 4, generator=g) > 0.4).double()
    feet_h = body_constants()["foot_heights"].double()
    upstream = torch.tensor([3.0, 2.0, 50.0], dtype=torch.float64)
    with torch.no_grad():
        active = ActivePoints.near_surface(points, patch.sample, first, 0.1, 0.5)
    picked = lambda pts: pts.flatten(1, 2).gather(1, active.index[..., None].expand(-1, -1, 3))  # noqa: E731
    for act in (None, active):
        grads = []
        for closed in (True, False):
            j, pts = joints.clone().requires_grad_(True), points.clone().requires_grad_(True)
            given = pts if act is None else picked(pts)
            if closed:
                terms = _PhysicsTerms.apply(j, given, contact, feet_h, patch.sample, 0.5, first, act)
            else:
                terms = (foot_contact_loss(j[:, first:, list(FOOT_JOINTS)], contact[:, first:], patch.sample, feet_h),
                         penetration_loss(given if act is not None else given[:, first:], patch.sample, 0.5, act),
                         smoothness_loss(j[:, first - 2:]))
            sum(w * t.sum() for w, t in zip(upstream, terms)).backward()
            grads.append((torch.stack(terms), j.grad, pts.grad))
        assert float(grads[1][0][1].detach().sum()) > 0  # some points are below the surface
        for got, want in zip(*grads):
            torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-9)  # the slope: closed form vs grid_sample


def test_hand_written_step_is_the_autograd_step():
    """A decoder with ``with_pullback`` (``GuidanceDecoder``) runs the guidance's gradient by hand;
    the same decoder as a plain function goes through autograd. Both, with a goal and an extra
    term on the points, guide a motion over a step to the same result, with the active set and
    with all points."""
    from scenic_usd.model.pipeline import GuidanceDecoder
    from scenic_usd.model.scene import FramedPatch

    x0 = _sunk_standing_motion(0.05).double()
    frame = Frame(torch.tensor([[0.3, -0.2, 0.1]], dtype=torch.float64), torch.tensor([0.7], dtype=torch.float64))
    heights = torch.zeros(1, 32, 32)
    heights[:, :, 16:] = 0.06
    surface = FramedPatch(HeightPatch(heights, 0.05), frame)
    decoder = GuidanceDecoder(frame, Normalizer.identity())
    plain = lambda x, point_index=None: decoder(x, point_index)  # noqa: E731
    feet = body_constants()["foot_heights"]
    goal = lambda x: (x[:, -1, N_JOINTS * 6:N_JOINTS * 6 + 2] - 0.1).pow(2).sum(-1)  # noqa: E731
    extra = lambda x, pts: pts[..., 2].clamp(max=0.2).pow(2).flatten(1).mean(1)  # noqa: E731
    pose = N_JOINTS * 6 + 3
    for margin, extra_fn in ((0.1, None), (0.0, extra)):
        cfg = GuidanceConfig(active_margin=margin)
        outs = [guide_x0(x0, d, surface.sample, feet, cfg, n_fixed=N_SEED, smooth_dims=pose, goal_fn=goal,
                         extra_fn=extra_fn) for d in (decoder, plain)]
        assert float((outs[0] - x0).abs().max()) > 1e-2  # it did guide
        torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=1e-6)
