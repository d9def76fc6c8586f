"""A batch of interaction segments is guided row by row: samples at different objects (one
sitting on a chair, another lying on a sofa) each get their own object's collision term and text
guidance, as if each ran alone (the rollout batches every sample still running)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from scenic_usd.diffusion.guidance import GuidanceConfig
from scenic_usd.goal import Goal

torch.set_num_threads(1)


def _box_triangles(centre, size) -> np.ndarray:
    m = trimesh.creation.box(size)
    m.apply_translation(centre)
    return np.asarray(m.triangles)


@pytest.fixture(scope="module")
def model():
    from scenic_usd.generate import DEFAULT_INTERACTION_MODEL, load_generator

    if not (DEFAULT_INTERACTION_MODEL / "model.safetensors").exists():
        pytest.fail("the shipped interaction model is missing")
    return load_generator(None, interaction=True).pipeline


def test_rows_at_different_objects_are_guided_as_if_alone(model):
    from scenic_usd.model.interaction import InteractionTarget, stack_interaction
    from scenic_usd.model.pipeline import RolloutConfig

    cfg = RolloutConfig()
    chair = InteractionTarget.from_frame(_box_triangles((0.6, 0.0, 0.22), (0.5, 0.5, 0.44)), "sit",
                                         (0.6, 0.0, 0.0), math.pi, 0.44, (0.25, 0.25))
    sofa = InteractionTarget.from_frame(_box_triangles((-0.4, 0.9, 0.215), (2.0, 0.85, 0.43)), "lie",
                                        (-0.4, 0.9, 0.0), -math.pi / 2, 0.43, (1.0, 0.42))
    im = model.interaction
    state = model.start_state([Goal((0.0, 0.0, 0.0), 0.0, "a person stands")], None, (0.0, 0.0, 0.0), 0.0, None, cfg)
    segs = [im.prepare_segment(state, t, t.script(True)[0], cfg) for t in (chair, sofa)]
    g = torch.Generator().manual_seed(0)
    x0 = torch.cat([torch.cat([s.seed_x, 0.3 * torch.randn(1, 30, s.seed_x.shape[-1], generator=g)], 1) for s in segs])
    both = im.guide(stack_interaction(segs), x0, GuidanceConfig())
    alone = torch.cat([im.guide(s, x0[i:i + 1], GuidanceConfig()) for i, s in enumerate(segs)])
    torch.testing.assert_close(both, alone, atol=1e-4, rtol=0)
    assert im.text_guidance("lie", cfg) > 1.0 == im.text_guidance("sit", cfg)
    assert im.text_guidance("lie", RolloutConfig(interaction_cfg_scale=1.0)) == 1.0
