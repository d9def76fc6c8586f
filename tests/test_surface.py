"""The walkable-surface field: building from meshes and points, and the queries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fixtures_scenes import box, merge
from scenic_usd.converters import terrain
from scenic_usd.errors import InputError
from scenic_usd.scene.surface import SurfaceField


@pytest.fixture(scope="module")
def stairs():
    t = terrain.stairs(rise=0.17, run=0.3, steps=5, width=2.0, landing=1.0, flat=1.0)
    return t, t.surface(cell=0.05)


@pytest.fixture(scope="module")
def two_storey():
    ground = box((-3, -3, -0.2), (3, 3, 0.0))
    upper = box((-3, -3, 2.8), (0, 3, 3.0))  # upper floor over x < 0 only
    table = box((1.0, 1.0, 0.68), (2.0, 2.0, 0.7))  # a thin table top (no legs)
    v, f = merge(ground, upper, table)
    return SurfaceField.from_triangles(v, f, cell=0.05)


def tread_points(t, z=5.0):
    xs = np.array(t.info["riser_x"])
    mids = np.r_[xs[0] - 0.25, (xs[:-1] + xs[1:]) / 2, xs[-1] + 0.25]
    return np.stack([mids, np.full_like(mids, 0.3), np.full_like(mids, z)], axis=1), np.array(t.info["tread_heights"])


def test_stairs_step_heights(stairs):
    t, sf = stairs
    q, expected = tread_points(t)
    np.testing.assert_allclose(sf.height_below(q), expected, atol=0.01)
    # close to the riser (within a cell), still the exact tread: edges are not smeared
    xs = np.array(t.info["riser_x"])
    near = np.stack([xs[:5] - 0.03, np.zeros(5), np.full(5, 5.0)], axis=1)
    np.testing.assert_allclose(sf.height_below(near), expected[:5], atol=1e-3)
    after = np.stack([xs[:5] + 0.03, np.zeros(5), np.full(5, 5.0)], axis=1)
    np.testing.assert_allclose(sf.height_below(after), expected[1:6], atol=1e-3)


def test_stairs_step_up_allowance(stairs):
    t, sf = stairs
    q, expected = tread_points(t, z=0.0)
    on_first_step = q[1:2]  # tread at 0.17, queried from ground level
    assert np.isnan(sf.height_below(on_first_step))[0]
    assert sf.height_below(on_first_step, max_step_up=0.2)[0] == pytest.approx(0.17, abs=1e-3)


def test_two_storey_multilayer(two_storey):
    sf = two_storey
    assert sf.num_layers == 2  # under the table: floor, table top; upstairs: floor, upper floor
    counts = sf.layer_counts()
    assert counts[sf.shape[0] // 2, 10] == 2 and counts[sf.shape[0] // 2, -10] == 1
    q = np.array(
        [
            [-1.5, 0.0, 1.5],  # between the two floors → ground floor
            [-1.5, 0.0, 3.5],  # above the upper floor
            [-1.5, 0.0, 2.9],  # inside the upper slab → ground floor below
            [1.5, 0.0, 1.5],  # x > 0: one storey only
            [1.5, 1.5, 1.0],  # above the table
            [1.5, 1.5, 0.5],  # under the table
            [10.0, 0.0, 1.0],  # off the field
        ]
    )
    h = sf.height_below(q)
    np.testing.assert_allclose(h[:6], [0.0, 3.0, 0.0, 0.0, 0.7, 0.0], atol=1e-4)
    assert np.isnan(h[6])


def test_batched_shapes(two_storey):
    q = np.zeros((4, 5, 3))
    q[..., 2] = 1.0
    assert two_storey.height_below(q).shape == (4, 5)
    assert two_storey.penetration_depth(q).shape == (4, 5)
    assert two_storey.is_inside_solid(q).shape == (4, 5)


def test_penetration(two_storey, stairs):
    sf = two_storey
    p = np.array(
        [
            [1.5, 0.0, -0.05],  # 5 cm under the floor
            [1.5, 0.0, 0.10],  # above it
            [1.5, 1.5, 0.40],  # in the free space under the table: 0, thanks to the ceiling
            [1.5, 1.5, 0.69],  # inside the table top
            [1.5, 0.0, -1.0],  # below the floor slab (deeper than max_depth, under its base)
            [-1.5, 0.0, 2.95],  # inside the upper slab
        ]
    )
    d = sf.penetration_depth(p)
    np.testing.assert_allclose(d, [0.05, 0.0, 0.0, 0.01, 0.0, 0.05], atol=1e-4)
    inside = sf.is_inside_solid(p)
    assert inside.tolist() == [True, False, False, False, False, True]  # 0.69 is within tol of the top
    # a foot 5 cm into the second step of the stairs
    t, st = stairs
    xs = t.info["riser_x"]
    foot = np.array([[(xs[1] + xs[2]) / 2, 0.0, 0.34 - 0.05]])
    assert st.penetration_depth(foot)[0] == pytest.approx(0.05, abs=1e-3)
    assert st.is_inside_solid(foot)[0]


def test_penetration_without_ceilings(two_storey):
    sf = SurfaceField.from_arrays({k: v for k, v in two_storey.to_arrays().items() if k != "ceilings"})
    assert sf.ceilings is None
    d = sf.penetration_depth(np.array([[1.5, 0.0, -0.05], [1.5, 1.5, 0.40]]))
    np.testing.assert_allclose(d, [0.05, 0.30], atol=1e-4)  # without ceilings: the documented approximation


def test_slope_is_smooth_and_exact():
    t = terrain.slope(angle=20.0, length=3.0, landing=1.0, flat=1.0)
    sf = t.surface()
    x_start = t.info["breaks_x"][1]
    xs = np.linspace(x_start + 0.1, x_start + 2.9, 57)
    q = np.stack([xs, np.full_like(xs, 0.2), np.full_like(xs, 3.0)], axis=1)
    np.testing.assert_allclose(sf.height_below(q), (xs - x_start) * math.tan(math.radians(20)), atol=2e-3)


def test_ego_heights_rotate_with_heading():
    t = terrain.slope(angle=15.0, length=4.0, width=6.0, landing=1.0, flat=1.0)
    sf = t.surface()
    grade = math.tan(math.radians(15))
    x_mid = t.info["breaks_x"][1] + 2.0
    root = np.array([[x_mid, 0.0], [x_mid, 0.0]])
    ref = sf.height_below(np.array([[x_mid, 0.0, 5.0]]))
    n, extent = 8, 1.2
    e = sf.ego_heights(root, np.array([0.0, math.pi / 2]), np.repeat(ref, 2), n=n, extent=extent)
    assert e.shape == (2, n, n) and e.dtype == np.float32
    e0, e90 = e
    spacing = extent / n
    # heading 0: uphill is forward (index i), no change sideways
    np.testing.assert_allclose(np.diff(e0, axis=0), grade * spacing, atol=1e-3)
    np.testing.assert_allclose(np.diff(e0, axis=1), 0.0, atol=1e-3)
    # heading 90°: forward is +Y (flat); left (index j) is -X, i.e. downhill
    np.testing.assert_allclose(np.diff(e90, axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(np.diff(e90, axis=1), -grade * spacing, atol=1e-3)
    np.testing.assert_allclose(e90, e0.T[:, ::-1], atol=1e-3)
    assert abs(e0.mean()) < 1e-3  # relative to the ground under the root


def test_ego_heights_fill_and_batch(stairs):
    t, sf = stairs
    T = 2000
    rng = np.random.default_rng(1)
    xy = np.stack([rng.uniform(-3, 3, T), rng.uniform(-0.5, 0.5, T)], axis=1)
    ref = np.nan_to_num(sf.height_below(np.concatenate([xy, np.full((T, 1), 5.0)], axis=1)))
    e = sf.ego_heights(xy, rng.uniform(-math.pi, math.pi, T), ref, n=12, extent=1.2)
    assert e.shape == (T, 12, 12)
    assert np.isfinite(e).all() and e.min() >= -1.0
    # a root at the far edge: half the samples are off the field → the fill value
    edge = sf.ego_heights(np.array([[t.info["x_range"][1], 0.0]]), np.array([0.0]), np.array([0.0]), n=4)
    assert (edge[0, 2:] == -1.0).all() and (edge[0, :2] == 0.0).all()
    # stairs ahead are seen: facing up the flight from its foot
    up = sf.ego_heights(np.array([[t.info["riser_x"][0] - 0.1, 0.0]]), np.array([0.0]), np.array([0.0]), n=12)
    assert up[0, -1].mean() == pytest.approx(0.34, abs=0.01)  # 0.55 m ahead: the second tread
    assert up[0, 0].mean() == pytest.approx(0.0, abs=0.01)  # behind: the ground


def test_from_points_noisy_floor_with_hole():
    rng = np.random.default_rng(0)
    n = 60_000
    xy = rng.uniform(0.0, 3.0, (n, 2))
    hole = (np.abs(xy[:, 0] - 1.5) < 0.075) & (np.abs(xy[:, 1] - 1.5) < 0.075)  # 15 cm square
    xy = xy[~hole]
    z = 0.30 + rng.normal(0, 0.01, len(xy))
    sf = SurfaceField.from_points(np.column_stack([xy, z]), cell=0.05)
    assert sf.num_layers == 1
    top = sf.heights[..., 0]
    assert np.isfinite(top).all()  # the hole was filled
    assert abs(float(np.nanmean(top)) - 0.30) < 0.005
    assert float(np.nanstd(top)) < 0.006
    h = sf.height_below(np.array([[1.5, 1.5, 1.0]]))[0]
    assert h == pytest.approx(0.30, abs=0.02)
    xmin, ymin, xmax, ymax = sf.bounds
    assert xmin == pytest.approx(0.0) and xmax == pytest.approx(3.0)


def test_from_points_layers_and_boundary():
    rng = np.random.default_rng(2)
    floor = np.column_stack([rng.uniform(0, 2, (20000, 2)), rng.normal(0, 0.005, 20000)])
    table = np.column_stack([rng.uniform(0.5, 1.0, (3000, 2)), 0.7 + rng.normal(0, 0.005, 3000)])
    far = np.array([[5.0, 5.0, 0.0]])  # a lone point far away: the grid spans it, no filling out there
    sf = SurfaceField.from_points(np.concatenate([floor, table, far]), cell=0.05)
    assert sf.num_layers == 2
    h = sf.height_below(np.array([[0.75, 0.75, 1.0], [0.75, 0.75, 0.5], [1.5, 1.5, 1.0], [3.5, 3.5, 1.0]]))
    np.testing.assert_allclose(h[:3], [0.7, 0.0, 0.0], atol=0.01)
    assert np.isnan(h[3])


def test_arrays_round_trip(two_storey):
    d = two_storey.to_arrays()
    assert set(d) >= {"origin", "cell", "heights"}
    assert d["heights"].dtype == np.float32 and d["heights"].ndim == 3
    sf = SurfaceField.from_arrays(d)
    q = np.random.default_rng(0).uniform(-3, 3, (500, 3))
    np.testing.assert_array_equal(sf.height_below(q), two_storey.height_below(q))
    assert sf.shape == two_storey.shape and sf.bounds == two_storey.bounds
    with pytest.raises(InputError):
        SurfaceField.from_arrays({"origin": (0, 0), "cell": 0.05})
    with pytest.raises(InputError):
        SurfaceField.from_arrays({"origin": (0, 0), "cell": -1.0, "heights": np.zeros((2, 2, 1))})
    with pytest.raises(InputError):
        SurfaceField.from_arrays({"origin": (0, 0), "cell": 0.05, "heights": np.zeros(4)})


def test_bad_input():
    v, f = box((0, 0, 0), (1, 1, 1))
    with pytest.raises(InputError):
        SurfaceField.from_triangles(v, np.zeros((0, 3), int))
    with pytest.raises(InputError):
        SurfaceField.from_triangles(np.where(v == 1, np.nan, v), f)
    with pytest.raises(InputError):
        SurfaceField.from_triangles(v, f + 10)
    with pytest.raises(InputError):
        SurfaceField.from_triangles(v * 1e4, f, cell=0.01)  # too many cells
    with pytest.raises(InputError):
        SurfaceField.from_points(np.full((5, 3), np.nan))
    sf = SurfaceField.from_triangles(v, f)
    with pytest.raises(InputError):
        sf.height_below(np.zeros((3, 2)))


def test_large_triangles_and_slivers():
    # two triangles covering 20 m x 20 m (160 000 cells each) and a fan of long slivers
    v = np.array([[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    sf = SurfaceField.from_triangles(v, f, cell=0.05)
    assert np.isfinite(sf.heights).all() and sf.shape == (400, 400)
    ang = np.linspace(0, 2 * np.pi, 2001)[:-1]
    rim = np.stack([10 + 9 * np.cos(ang), 10 + 9 * np.sin(ang), np.full_like(ang, 1.0)], 1)
    vf = np.concatenate([[[10, 10, 1.0]], rim])
    ff = np.stack([np.zeros(2000, int), 1 + np.arange(2000), 1 + (np.arange(2000) + 1) % 2000], 1)
    sf2 = SurfaceField.from_triangles(*merge((v, f), (vf, ff)), cell=0.05)
    assert sf2.num_layers == 2
    inside_disc = np.hypot(*(np.mgrid[0:400, 0:400] * 0.05 + 0.025 - 10)) < 8.9
    assert (sf2.layer_counts()[inside_disc] == 2).all()


def test_no_support_surfaces():
    # a vertical wall only: the field exists but has one empty layer
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 0, 2], [0, 0, 2]], float) + [0, 1, 0]
    v = np.concatenate([v, [[0, 0, 0], [2, 2, 0]]])  # widen the xy footprint
    f = np.array([[0, 1, 2], [0, 2, 3]])
    sf = SurfaceField.from_triangles(v, f)
    assert sf.num_layers == 1 and np.isnan(sf.heights).all()
    assert np.isnan(sf.height_below(np.array([[1.0, 1.0, 1.0]]))).all()
    assert sf.penetration_depth(np.array([[1.0, 1.0, 1.0]]))[0] == 0.0
    assert (sf.ego_heights(np.array([[1.0, 1.0]]), np.array([0.0]), np.array([0.0]), n=3) == -1.0).all()


def _grid_mesh(n, h, z, offset=(0.0, 0.0)):
    xs, ys = np.meshgrid(np.arange(n + 1) * h + offset[0], np.arange(n + 1) * h + offset[1])
    v = np.column_stack([xs.ravel(), ys.ravel(), z(xs, ys).ravel()])
    i = np.arange(n)
    a = (i[None, :] + (n + 1) * i[:, None]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    return v, f


def test_small_face_shortcut_matches_scan(monkeypatch):
    """Faces covering at most 2 x 2 cell centres skip the row scan; results must be the scan's."""
    from scenic_usd.scene import surface

    rng = np.random.default_rng(5)
    wave = lambda x, y: 0.2 * np.sin(3 * x) * np.cos(2 * y)  # noqa: E731
    dense, _ = _grid_mesh(60, 0.04, wave, offset=(1000.0, -2000.0))  # far from the origin
    dense[:, :2] += rng.normal(0, 0.004, (len(dense), 2))
    meshes = [
        (dense, _grid_mesh(60, 0.04, wave)[1]),
        _grid_mesh(40, 0.05, wave, offset=(0.025, 0.025)),  # every vertex on a cell centre
        _grid_mesh(40, 0.025, wave),  # vertices on cell edges and centres
    ]
    m = 3000  # a soup of tiny to 3-cell triangles of both windings, many vertices on centres
    c = (rng.integers(0, 40, (m, 1, 2)) + 0.5) * 0.05
    xy = c + 0.05 * np.exp(rng.uniform(-8, 1, (m, 1, 1))) * rng.normal(size=(m, 3, 2))
    xy[::2, 0] = c[::2, 0]
    soup = np.concatenate([xy, rng.normal(0, 0.3, (m, 3, 1))], axis=2).reshape(-1, 3)
    meshes.append((soup, np.arange(3 * m).reshape(-1, 3)))

    decided = []
    real = surface._small_faces

    def counting(x, y, small, *args):
        out = real(x, y, small, *args)
        decided.append((int(small.sum()), len(out[3])))
        return out

    monkeypatch.setattr(surface, "_small_faces", counting)
    fast = [SurfaceField.from_triangles(v, f, cell=0.05) for v, f in meshes]
    small, unsure = np.sum(decided, axis=0)
    assert unsure < 0.5 * small  # the shortcut does settle most small faces

    def scan_only(x, y, small, *args):
        none = np.zeros(0, np.int64)
        return none, none, none, np.flatnonzero(small)

    monkeypatch.setattr(surface, "_small_faces", scan_only)
    for a, (v, f) in zip(fast, meshes):
        b = SurfaceField.from_triangles(v, f, cell=0.05)
        np.testing.assert_array_equal(a.heights, b.heights)
        np.testing.assert_array_equal(a.ceilings, b.ceilings)
    assert np.isfinite(fast[1].heights).all() and np.isfinite(fast[2].heights).all()  # no cracks
