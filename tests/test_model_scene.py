import numpy as np
import torch

from scenic_usd.model.features import Frame
from scenic_usd.model.scene import EGO_N, SCENE_DIM, HeightPatch, ego_points, scene_features
from scenic_usd.scene.surface import SurfaceField

torch.set_num_threads(1)


def _slope_field():
    cell = 0.05
    ys, xs = np.mgrid[0:160, 0:160]
    origin = (-4.0, -4.0)
    x = origin[0] + xs * cell
    y = origin[1] + ys * cell
    h = 0.2 * x - 0.1 * y + 0.05 * np.sin(2 * y)
    return SurfaceField(origin, cell, h.astype(np.float32))


def test_patch_pixel_convention():
    cell = 0.1
    i, j = np.mgrid[0:128, 0:128]
    x, y = (j - 63.5) * cell, (i - 63.5) * cell
    p = HeightPatch(torch.tensor(x + 2 * y, dtype=torch.float32)[None], cell)
    q = torch.tensor([[[0.0, 0.0], [1.23, -0.7], [-3.0, 2.5]]])
    assert torch.allclose(p.sample(q), q[..., 0] + 2 * q[..., 1], atol=1e-4)


def test_scene_features_match_surface_field_ego_heights():
    field = _slope_field()
    g = torch.Generator().manual_seed(0)
    root = torch.rand(1, 6, 3, generator=g) * 2 - 1
    heading = torch.rand(1, 6, generator=g) * 6 - 3
    frame = Frame(torch.tensor([[0.3, -0.2, 0.1]]), torch.tensor([0.8]))  # canonical -> world
    world = frame.points_to_world(root)
    patch = HeightPatch.from_surface(field, (0.0, 0.0), ref_z=0.1, size=128, cell=0.05)
    feats = scene_features(root, heading, frame, patch)
    assert feats.shape == (1, 6, SCENE_DIM)
    ref = field.ego_heights(world[0, :, :2].numpy(), (heading + frame.heading)[0].numpy(), np.full(6, 0.1))
    assert np.allclose(feats[0, :, :-1].numpy().reshape(6, EGO_N, EGO_N), ref, atol=2e-3)
    assert torch.allclose(feats[0, :, -1], root[0, :, 2])


def test_ego_points_layout():
    pts = ego_points(torch.zeros(1, 2), torch.tensor([np.pi / 2]))
    # element [i, j] lies u_i ahead and v_j to the left: heading +Y means ahead = +Y, left = -X
    grid = pts.reshape(EGO_N, EGO_N, 2)
    assert grid[-1, 0, 1] > 0.5 and grid[0, 0, 1] < -0.5  # i runs back to front along +Y
    assert grid[0, -1, 0] < -0.5 and grid[0, 0, 0] > 0.5  # j runs right (+X) to left (-X)


def test_sample_with_slope_is_sample_and_its_gradient():
    """The closed-form bilinear lookup and slope against ``sample`` (grid_sample) and autograd
    through it: rectangular and square patches, two rows with their own cell and centre, points
    inside and beyond the border (where the slope is zero)."""
    g = torch.Generator().manual_seed(0)
    for hw in ((32, 32), (16, 9)):
        patch = HeightPatch(torch.randn((2,) + hw, generator=g), torch.tensor([0.05, 0.1]),
                            torch.tensor([[0.3, -0.2], [1.0, 2.0]]))
        xy = (torch.rand(2, 50, 7, 2, generator=g) - 0.5) * 2.5 + patch.center[:, None, None]
        q = xy.clone().requires_grad_(True)
        want = patch.sample(q)
        want.sum().backward()
        height, slope = patch.sample_with_slope(xy)
        assert height.shape == want.shape and slope.shape == xy.shape
        torch.testing.assert_close(height, want, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(slope, q.grad, rtol=1e-4, atol=1e-3)
        assert bool((q.grad == 0).any()) and bool((slope.abs().sum(-1) > 0).any())  # both sides of the border


def test_framed_patch_reads_the_world_patch_through_the_frame():
    """Heights in a canonical frame are the world patch's at the frame's world points, less the
    frame origin's z; the slope is their gradient in the frame (autograd through the world read)."""
    from scenic_usd.model.scene import FramedPatch

    g = torch.Generator().manual_seed(2)
    patch = HeightPatch(torch.randn(2, 24, 24, generator=g), 0.1, torch.tensor([[0.5, -0.3], [2.0, 1.0]]))
    frame = Frame(torch.tensor([[0.4, -0.1, 0.7], [2.2, 0.8, -0.2]]), torch.tensor([0.6, -2.5]))
    xy = (torch.rand(2, 40, 2, generator=g) - 0.5) * 2.0
    q = xy.clone().requires_grad_(True)
    world = frame.xy_to_world(q)
    want = patch.sample(world) - frame.origin[:, None, 2]
    want.sum().backward()
    framed = FramedPatch(patch, frame)
    height, slope = framed.sample_with_slope(xy)
    torch.testing.assert_close(height, want, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(slope, q.grad, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(framed[1].sample(xy[1:]), height[1:])
