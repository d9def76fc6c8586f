"""The path planner: navigation grid from the surface field, A*-equivalent search, string pulling,
sub-goals, and the errors for unusable starts and goals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fixtures_scenes import box, merge
from scenic_usd.converters import terrain
from scenic_usd.errors import InputError
from scenic_usd.scene.planner import NavGrid, PlanningError, plan_path
from scenic_usd.scene.surface import SurfaceField

CELL = 0.05




def flat_grid(w, h):
    """A w x h m flat floor at z = 0 (cell centres from 0), with a blocked mask to paint into."""
    ny, nx = int(round(h / CELL)), int(round(w / CELL))
    return np.zeros((ny, nx)), np.zeros((ny, nx), dtype=bool)


def paint(mask, x0, y0, x1, y1, value=True):
    """Mark the cells whose centres lie in [x0, x1) x [y0, y1)."""
    ny, nx = mask.shape
    xs = np.arange(nx) * CELL
    ys = np.arange(ny) * CELL
    mask[np.ix_((ys >= y0 - 1e-9) & (ys < y1 - 1e-9), (xs >= x0 - 1e-9) & (xs < x1 - 1e-9))] = value


def dense(path, step=0.01):
    """Polyline points every ``step`` metres."""
    s = np.arange(0.0, path.length + step, step)
    return path.point_at(s)[0]


def rect_distance(xy, x0, y0, x1, y1):
    dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0)
    dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0)
    return np.hypot(dx, dy)


def check_walkable(grid, path, radius=None):
    """Every polyline sample is in a standable cell, and the polyline ends at start / goal."""
    xy = dense(path)
    j, i, ok = grid.cell_of(xy)
    assert ok.all()
    st = grid.standable()
    assert st[j, i].all()
    if radius is not None:
        assert grid.clearance()[j, i].min() >= radius - 1e-9


# ---------------------------------------------------------------------- hand-made grids


def test_wall_with_door():
    sup, blk = flat_grid(10, 6)
    paint(blk, 4.9, 0.0, 5.1, 6.0)  # a wall across the room at x = 5 ...
    paint(blk, 4.9, 4.0, 5.1, 5.0, value=False)  # ... with a 1 m door
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk)
    p = plan_path(g, (2.0, 1.0), (8.0, 1.0))
    check_walkable(g, p, 0.25)
    xy = dense(p)
    k = np.argmin(np.abs(xy[:, 0] - 5.0))
    assert 4.0 + 0.25 - 0.05 <= xy[k, 1] <= 5.0 - 0.25 + 0.05  # through the door, body radius from its posts
    assert 2 * math.hypot(3.0, 3.25) < p.length < 10.0  # the detour up to the door and back, no more
    assert len(p.points) <= 6  # string pulled: a few corners, not a staircase of cells


def test_u_shaped_obstacle_goes_around():
    sup, blk = flat_grid(10, 10)
    # a U opening towards the start (at x = 1): walls y = 3 and y = 7 from x = 4 to 7, back at x = 7
    paint(blk, 4.0, 3.0, 7.2, 3.2)
    paint(blk, 4.0, 6.8, 7.2, 7.0)
    paint(blk, 7.0, 3.0, 7.2, 7.0)
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk)
    p = plan_path(g, (1.5, 5.0), (9.0, 5.0))
    check_walkable(g, p, 0.25)
    xy = p.cell_xy
    inside_u = (xy[:, 0] > 4.3) & (xy[:, 0] < 7.0) & (xy[:, 1] > 3.2) & (xy[:, 1] < 6.8)
    assert not inside_u.any()
    xy = dense(p)
    assert (xy[:, 1] < 3.0 - 0.2).any() or (xy[:, 1] > 7.0 + 0.2).any()  # round one arm


def test_corridor_0p6m():
    sup, blk = flat_grid(8, 4)
    # a partition at x = 3..5 with a 0.6 m corridor through it (y = 1.7 .. 2.3)
    paint(blk, 3.0, 0.0, 5.0, 1.7)
    paint(blk, 3.0, 2.3, 5.0, 4.0)
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk, body_radius=0.25)
    p = plan_path(g, (1.0, 1.0), (7.0, 3.0))
    check_walkable(g, p, 0.25)
    xy = dense(p)
    mid = (xy[:, 0] > 3.0) & (xy[:, 0] < 5.0)
    assert np.allclose(xy[mid, 1], 2.0, atol=0.06)  # down the middle of the corridor
    wide = NavGrid.from_arrays(sup, cell=CELL, blocked=blk, body_radius=0.35)
    with pytest.raises(PlanningError) as e:
        plan_path(wide, (1.0, 1.0), (7.0, 3.0), goal_name="/World/Goals/exit")
    assert e.value.where == "/World/Goals/exit"
    assert "no walkable path" in e.value.problem and "\n" not in str(e.value)


def test_open_space_is_straight():
    sup, blk = flat_grid(10, 10)
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk)
    a, b = np.array([1.03, 1.52]), np.array([8.71, 7.06])
    p = plan_path(g, a, b)
    straight = float(np.hypot(*(b - a)))
    assert len(p.points) == 2  # one segment
    assert p.length == pytest.approx(straight, rel=0.01)
    assert np.allclose(p.points[0, :2], a) and np.allclose(p.points[-1, :2], b)
    # the raw cell path is longer (8-connected), the pulled one is the straight line
    raw = np.hypot(*np.diff(p.cell_xy, axis=0).T).sum()
    assert raw > straight * 1.01


def test_clearance_and_rims():
    sup, blk = flat_grid(4, 4)
    sup[40:50, 40:50] = 0.75  # a 0.5 m table-like block: its edge is a rim for the floor
    g = NavGrid.from_arrays(sup, cell=CELL)
    lv = g.level()
    assert lv.obstacle[40, 45] and lv.obstacle[49, 45]  # the rim cells
    assert not lv.obstacle[45, 45]  # the top's interior is free, but an island
    assert lv.clearance[45, 30] == pytest.approx(10 * CELL - CELL / 2)
    assert not lv.standable[45, 36] and lv.standable[45, 34]
    # with a higher step the block is climbable: no rims
    assert not g.level(0.8).obstacle[40, 45]


def test_start_snapping_and_inside_obstacle():
    sup, blk = flat_grid(6, 4)
    paint(blk, 3.0, 0.0, 3.2, 4.0)  # a wall
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk)
    p = plan_path(g, (2.85, 2.0), (1.0, 2.0))  # 0.1 m from the wall: joined to a standable cell
    assert np.allclose(p.points[0, :2], (2.85, 2.0)) and np.allclose(p.points[-1, :2], (1.0, 2.0))
    with pytest.raises(PlanningError, match="inside an obstacle") as e:
        plan_path(g, (1.0, 2.0), (3.1, 2.0))
    assert e.value.where.startswith("goal (3.10, 2.00")
    assert plan_path(g, (1.0, 2.0), (2.0, 2.0, 0.4)).points[-1, 2] == 0.4  # goals may hover (an action's target)
    with pytest.raises(PlanningError, match="floats 0.80 m above"):
        plan_path(g, (1.0, 2.0), (2.0, 2.0, 0.8))
    with pytest.raises(PlanningError, match="off the navigation grid"):
        plan_path(g, (1.0, 2.0), (30.0, 2.0))
    with pytest.raises(PlanningError, match="closer than the body radius"):
        plan_path(g, (2.85, 2.0), (1.0, 2.0), snap=0.0)
    assert issubclass(PlanningError, InputError)


# ---------------------------------------------------------------------- from the surface field


@pytest.fixture(scope="module")
def stairs_grid():
    t = terrain.stairs(rise=0.17, run=0.3, steps=5, width=2.0, landing=1.0, flat=1.0)
    return t, NavGrid.from_surface(t.surface(cell=CELL))


def test_stairs_go_up(stairs_grid):
    t, g = stairs_grid
    x0, y0 = g.origin
    x1, y1 = g.origin + (np.array(g.shape[::-1]) - 1) * CELL  # the last cell centres
    ym = 0.5 * (y0 + y1)
    xs = np.array(t.info["riser_x"])
    land = 0.5 * (xs[4] + xs[5])
    p = plan_path(g, (x0 + 0.5, ym), (x1 - 0.5, ym))  # over the stairs: there is no way round
    check_walkable(g, p, 0.25)
    z = g.support_at(dense(p))
    assert z.max() == pytest.approx(5 * 0.17, abs=1e-3)  # over the landing
    assert np.abs(np.diff(z)).max() <= 0.17 + 1e-3  # one riser at a time
    up = plan_path(g, (x0 + 0.5, ym), (land, ym, 5 * 0.17))  # a goal on the landing, with z
    assert up.points[-1, 2] == pytest.approx(0.85)
    sg = up.subgoals(0.6)
    assert np.all(np.diff(sg[:, 2]) >= -1e-6)  # sub-goal heights climb the flight


def test_coarser_cells(stairs_grid):
    t, g = stairs_grid
    c = NavGrid.from_surface(t.surface(cell=CELL), cell=0.1)
    assert c.cell == 0.1 and c.shape[1] == pytest.approx(g.shape[1] / 2, abs=1)
    assert set(np.unique(np.round(c.support, 3))) <= set(np.unique(np.round(g.support, 3)))
    y = c.origin[1] + (c.shape[0] - 1) * 0.05
    p = plan_path(c, (c.origin[0] + 0.5, y), (c.origin[0] + (c.shape[1] - 1) * 0.1 - 0.5, y))
    assert c.support_at(dense(p)).max() == pytest.approx(0.85, abs=1e-3)


def test_ledge_needs_max_step():
    sup = np.zeros((60, 120))
    sup[:, 60:] = 0.5  # a 0.5 m ledge at x = 3
    g = NavGrid.from_arrays(sup, cell=CELL)
    with pytest.raises(PlanningError, match="0.50 m above the start"):
        plan_path(g, (1.0, 1.5), (5.0, 1.5))
    p = plan_path(g, (1.0, 1.5), (5.0, 1.5), max_step=0.6)
    assert p.points[-1, 2] == pytest.approx(0.5)
    assert p.length == pytest.approx(4.0, rel=0.01)
    with pytest.raises(PlanningError, match="0.50 m above the start"):  # the default is still cached
        plan_path(g, (1.0, 1.5), (5.0, 1.5))


@pytest.fixture(scope="module")
def room():
    """A 6 x 4 m floor with a 1 m box (closed) in the middle and a table top (no legs)."""
    floor = box((0, 0, -0.2), (6, 4, 0.0))
    block = box((2.5, 1.5, 0.0), (3.5, 2.5, 1.0))
    table = box((4.6, 3.0, 0.7), (5.6, 3.8, 0.75))
    v, f = merge(floor, block, table)
    return NavGrid.from_surface(SurfaceField.from_triangles(v, f, cell=CELL))


def test_box_in_the_way(room):
    p = plan_path(room, (1.0, 2.0), (5.0, 2.0))
    check_walkable(room, p, 0.25)
    xy = dense(p)
    assert rect_distance(xy, 2.5, 1.5, 3.5, 2.5).min() >= 0.25 - CELL  # keeps the body radius from it
    assert xy[:, 1].max() > 2.5 + 0.2 or xy[:, 1].min() < 1.5 - 0.2  # round it
    assert np.allclose(room.support_at(xy), 0.0)


def test_table_top_and_under_table(room):
    assert room.support_at([5.1, 3.4]) == pytest.approx(0.75)  # the floor under the top is not support
    assert room.support_at([3.0, 2.0]) == pytest.approx(1.0)
    with pytest.raises(PlanningError) as e:
        plan_path(room, (1.0, 2.0), (5.1, 3.4, 0.75), goal_name="/World/Goals/table")
    assert e.value.where == "/World/Goals/table" and "no walkable path" in str(e.value)
    assert "\n" not in str(e.value)
    with pytest.raises(PlanningError, match="not on a surface"):  # on the floor under the table
        plan_path(room, (1.0, 2.0), (5.1, 3.4, 0.0))


def test_goal_inside_closed_box(room):
    with pytest.raises(PlanningError, match="not on a surface") as e:
        plan_path(room, (1.0, 2.0), (3.0, 2.0, 0.0), goal_name="/World/Goals/in_box")
    assert e.value.where == "/World/Goals/in_box" and "\n" not in str(e.value)
    with pytest.raises(PlanningError, match="no walkable path"):  # xy only: on top of the box
        plan_path(room, (1.0, 2.0), (3.0, 2.0))


def test_upper_storey_keeps_the_ground_floor():
    ground = box((-3, -3, -0.2), (3, 3, 0.0))
    upper = box((-3, -3, 2.8), (0, 3, 3.0))
    g = NavGrid.from_surface(SurfaceField.from_triangles(*merge(ground, upper), cell=CELL))
    assert g.support_at([-1.5, 0.0]) == pytest.approx(0.0)
    p = plan_path(g, (-2.0, 0.0), (2.0, 0.5))
    assert len(p.points) == 2


# ---------------------------------------------------------------------- sub-goals


def test_subgoals_spacing_and_headings():
    sup, blk = flat_grid(10, 10)
    paint(blk, 0.0, 4.9, 7.0, 5.1)  # a wall: the path from below to above turns round its end
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk)
    p = plan_path(g, (1.0, 2.0), (1.0, 8.0), goal_heading=math.pi)
    reach = 0.8
    sg = p.subgoals(reach)
    assert sg.shape[1] == 4 and len(sg) == math.ceil(p.length / reach - 1e-6)
    arc = np.array([p.project(q) for q in sg[:, :2]])
    assert np.allclose(np.diff(arc)[:-1], reach, atol=1e-6)  # spaced by the reach along the path
    assert 0 < arc[-1] - arc[-2] <= reach + 1e-6
    assert np.allclose(sg[-1], [1.0, 8.0, 0.0, math.pi])  # the goal, with its heading
    # headings follow the path: each sub-goal faces the polyline segment it lies on
    for q, s in zip(sg[:-1], arc[:-1]):
        ahead = p.point_at(s + 0.01)[0] - p.point_at(s - 0.01)[0]
        assert abs(math.remainder(q[3] - math.atan2(ahead[1], ahead[0]), 2 * math.pi)) < 1e-6 or \
            np.hypot(*(q[:2] - p.points[:, :2]).T).min() < 0.02  # (at a corner either side will do)
    assert sg[0, 3] == pytest.approx(math.atan2(*(p.points[1, 1::-1] - p.points[0, 1::-1])))
    assert p.subgoals(reach, final_heading=0.5)[-1, 3] == 0.5
    # the per-segment form: one reach along from the current position; the goal once in reach
    nxt = p.next_subgoal(p.points[0, :2], reach)
    assert np.allclose(nxt, sg[0])
    end = p.next_subgoal(p.point_at(p.length - 0.5)[0], reach)
    assert np.allclose(end, sg[-1])


def test_bad_arguments():
    sup, blk = flat_grid(2, 2)
    g = NavGrid.from_arrays(sup, cell=CELL)
    with pytest.raises(InputError):
        NavGrid.from_arrays(sup, cell=-1.0)
    with pytest.raises(InputError):
        plan_path(g, (0.5, float("nan")), (1.0, 1.0))
    p = plan_path(g, (1.0, 1.0), (1.0, 1.0))
    assert p.length == 0.0 and len(p.subgoals(0.5)) == 1


def test_next_corner_is_the_bend_still_ahead():
    """The rollout's final approach walks straight at the goal; with a bend of the path still
    ahead (a goal beyond a table corner) it rounds the bend first (``next_corner``)."""
    sup, blk = flat_grid(10, 6)
    paint(blk, 4.9, 0.0, 5.1, 6.0)  # the wall with a door of test_wall_with_door
    paint(blk, 4.9, 4.0, 5.1, 5.0, value=False)
    g = NavGrid.from_arrays(sup, cell=CELL, blocked=blk)
    p = plan_path(g, (2.0, 1.0), (8.0, 1.0))
    first = p.next_corner((2.0, 1.0))
    assert first is not None and np.allclose(first[:2], p.points[1, :2])
    assert first[3] == pytest.approx(math.atan2(*(p.points[2, :2] - p.points[1, :2])[::-1]))
    beyond = p.points[-2, :2] + 0.5 * (p.points[-1, :2] - p.points[-2, :2])  # on the last leg
    assert p.next_corner(beyond) is None  # nothing left to round: straight to the goal
    sup, blk = flat_grid(10, 10)
    straight = plan_path(NavGrid.from_arrays(sup, cell=CELL, blocked=blk), (1.0, 1.0), (8.0, 7.0))
    assert straight.next_corner((1.0, 1.0)) is None
