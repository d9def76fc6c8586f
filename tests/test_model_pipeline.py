import numpy as np
import pytest
import torch

from scenic_usd.goal import Goal
from scenic_usd.model import ModelBundle, ScenicPipeline
from scenic_usd.model.denoiser import Denoiser, DenoiserConfig
from scenic_usd.model.features import Normalizer
from scenic_usd.model.text import RAW_DIM, TextEmbeddingCache, TextPCA
from scenic_usd.scene.surface import SurfaceField

torch.set_num_threads(1)


def _fake_encoder(texts):
    return np.stack([np.full(RAW_DIM, float(len(t))) + np.arange(RAW_DIM) * 0.01 * len(t) for t in texts]).astype(np.float32)


def _pipeline(stand_seed=None, schedule=None, **cfg):
    torch.manual_seed(0)
    config = DenoiserConfig(width=64, layers=2, heads=4, **cfg)
    pca = TextPCA.fit(_fake_encoder(["walk", "run fast", "crouch down now"]))
    bundle = ModelBundle(config, Normalizer.identity(), pca, stand_seed=stand_seed)
    if schedule is not None:
        bundle.schedule = schedule
    return ScenicPipeline(Denoiser(config), bundle, bundle.conditioner(TextEmbeddingCache(_fake_encoder)))


def _identity_frames(local_rot):
    return np.all(np.abs(local_rot - np.eye(3)) < 1e-6, axis=(1, 2, 3))


GOALS = [Goal((30.0, 0.0, 0.0), 0.0, "walk"), Goal((30.0, 30.0, 0.0), 90.0, "run fast")]


def test_rollout_over_two_goals_on_flat_ground():
    pipe = _pipeline()
    events = []
    r = pipe(GOALS, sampler="ddim", steps=5, max_segments=3, progress=events.append, seed=1)
    assert r.num_frames == 10 + 3 * 30 and r.n_seed == 10
    assert r.root_pos.shape == (100, 3) and r.local_rot.shape == (100, 22, 3, 3) and r.contacts.shape == (100, 4)
    assert len(r.texts) == 100 and r.goal_index.shape == (100,)
    assert np.isfinite(r.root_pos).all() and np.isfinite(r.local_rot).all()
    assert np.allclose(r.local_rot @ np.swapaxes(r.local_rot, -1, -2), np.eye(3), atol=1e-4)
    assert set(np.unique(r.contacts)) <= {0.0, 1.0}
    assert r.texts[0] == "walk" and r.reached == [False, False] and r.segments == 3
    # a model without a standing seed starts from the arms-down rest pose at the start, never a T-pose
    assert np.allclose(r.root_pos[:10, :2], 0) and not _identity_frames(r.local_rot).any()
    assert len(events) == 3 * 5 and events[-1].segment == 2 and events[-1].step == 5
    # deterministic for a seed
    again = pipe(GOALS, sampler="ddim", steps=5, max_segments=3, seed=1)
    assert np.array_equal(again.root_pos, r.root_pos)
    other = pipe(GOALS, sampler="ddim", steps=5, max_segments=3, seed=2)
    assert not np.array_equal(other.root_pos, r.root_pos)


def test_ddpm_rollout_on_a_surface_with_cfg_and_ablations():
    cell = 0.05
    h = np.zeros((200, 200), np.float32)
    h[:, 120:] = 0.2  # a step at x = 1.0
    field = SurfaceField((-5.0, -5.0), cell, h)
    pipe = _pipeline()
    r = pipe(GOALS[:1], surface=field, start=(-1.0, 0.0, 0.0), max_segments=1, cfg_scale=2.0, include_seed=False)
    assert r.num_frames == 30 and np.isfinite(r.root_pos).all() and r.n_seed == 0
    for cfg in ({"canonicalization": False}, {"scene_embedding": False}, {"skip_connection": False}):
        r = _pipeline(**cfg)(GOALS, sampler="ddim", steps=3, max_segments=2)
        assert r.num_frames == 70 and np.isfinite(r.root_pos).all()


def test_seed_motion_and_errors():
    pipe = _pipeline()
    seed = {"root_pos": np.tile([[1.0, 2.0, 0.93]], (12, 1)), "local_rot": np.tile(np.eye(3), (12, 22, 1, 1))}
    r = pipe(GOALS, seed_motion=seed, sampler="ddim", steps=2, max_segments=1)
    assert r.num_frames == 40 and np.allclose(r.root_pos[:10], seed["root_pos"][:10], atol=1e-6)
    with pytest.raises(ValueError):
        pipe([], max_segments=1)


def test_the_first_seed_is_the_models_standing_seed_placed_on_the_start():
    k = 10
    pos = np.zeros((k, 3), np.float32)
    pos[:, 0] = np.linspace(-0.05, 0.0, k)  # ends over the seed frame's origin
    pos[:, 2] = 0.9
    rot = np.zeros((k, 22, 6), np.float32)
    rot[..., 0], rot[..., 4] = 1.0, 1.0  # identity 6D ...
    rot[:, 18] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # ... but the left elbow turned 90 deg about X
    pipe = _pipeline(stand_seed=(pos, rot))
    r = pipe(GOALS[:1], start=(2.0, 1.0, 0.5), start_heading_deg=90.0, sampler="ddim", steps=2, max_segments=1)
    # placed: last seed frame over the start, the pelvis 0.9 above it, the path turned to +Y
    assert np.allclose(r.root_pos[k - 1], [2.0, 1.0, 1.4], atol=1e-5)
    assert np.allclose(r.root_pos[0], [2.0, 0.95, 1.4], atol=1e-5)
    assert np.allclose(r.local_rot[:k, 18], [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-5)  # 6D = rows 0, 1
    assert not _identity_frames(r.local_rot).any()


def test_the_models_schedule_owns_the_number_of_steps():
    pipe = _pipeline(schedule={"num_steps": 50, "kind": "cosine"})
    assert pipe.denoising_steps("ddpm") == 50 and pipe.denoising_steps("ddim", 8) == 8
    events = []
    r = pipe(GOALS[:1], max_segments=1, progress=events.append)
    assert len(events) == 50 and events[-1].steps == 50 and r.steps == 50
    with pytest.raises(ValueError, match="all 50 steps"):
        pipe.denoising_steps("ddpm", 100)


def test_warp_to_goal_lands_the_last_frame_and_leaves_the_first():
    from scenic_usd.model.features import heading_from_6d
    from scenic_usd.model.pipeline import warp_to_goal

    m = 30
    pos = torch.zeros(m, 3)
    pos[:, 0] = torch.linspace(0.04, 1.2, m)  # walking along +X
    pos[:, 2] = 0.93
    rot = torch.zeros(m, 22, 6)
    rot[..., 0], rot[..., 4] = 1.0, 1.0
    goal, heading = torch.tensor([1.25, 0.06]), 0.3
    wp, wr = warp_to_goal(pos, rot, goal, heading)
    assert torch.allclose(wp[-1, :2], goal, atol=1e-5)
    assert abs(float(heading_from_6d(wr[-1, 0])) - heading) < 1e-5
    assert float((wp[0] - pos[0]).norm()) < 0.005  # the junction with the seed does not move
    assert torch.equal(wp[:, 2], pos[:, 2]) and torch.equal(wr[:, 1:], rot[:, 1:])
    steps = wp[:, :2].diff(dim=0).norm(dim=-1)
    assert float(steps.max()) < 1.3 * float(pos[:, :2].diff(dim=0).norm(dim=-1).max())  # no pop


def test_samples_in_one_batch_are_the_samples_alone():
    """``rollouts`` runs several seeds as one batch: each sample is the one its seed gives alone
    (to float rounding), also with text guidance (a batch of 2 B), and a sample whose goal is
    reached leaves the batch while the others go on."""
    pipe = _pipeline()
    near = [Goal((0.3, 0.0, 0.0), 0.0, "walk", tolerance_m=5.0)]  # reached in the first segment
    for goals, extra in ((GOALS, {}), (near, {}), (GOALS, {"cfg_scale": 2.0})):
        kw = dict(sampler="ddim", steps=4, max_segments=2, **extra)
        events = []
        batch = pipe.rollouts(goals, seeds=[3, 4, 5], progress=events.append, **kw)
        for seed, b in zip((3, 4, 5), batch):
            alone = pipe(goals, seed=seed, **kw)
            assert b.num_frames == alone.num_frames and b.segments == alone.segments
            np.testing.assert_allclose(b.root_pos, alone.root_pos, atol=1e-4)
            np.testing.assert_allclose(b.local_rot, alone.local_rot, atol=1e-3)
        assert {e.samples for e in events} == {3}
    assert [r.segments for r in pipe.rollouts(near, seeds=[0, 1], sampler="ddim", steps=4, max_segments=2)] == [1, 1]
    with pytest.raises(Exception, match="seed"):
        pipe.rollouts(GOALS, seeds=[])
