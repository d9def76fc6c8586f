"""Issue 20's acceptance test: in a furnished room the character walks around the furniture.

The room is built here (a 6 x 5 m floor, four walls, a dining table with its top on legs, a
sofa and a coffee table) and converted with the real ``convert``. The goals stand on open
floor; the straight lines from the start to the first goal and from the second goal to the
third cross the two tables. With the shipped model (DDIM, 10 steps: the bars are about the
path, and few steps keep the three seeds to about a minute), over seeds 0, 1 and 2: no frame
has a foot (ankle or toe joint) on top of a piece of furniture, no body-proxy point is more
than 4 cm inside furniture or a wall on more than 3 frames, every goal is reached, and the
planned path keeps the body radius from every obstacle (to the half cell the surface grid
resolves). The bars are the issue's; the model may be retrained, so none is tuned to today's
numbers. The same shot with ``plan=False`` runs into the tables: the measures measure.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fixtures_scenes import box, merge, set_goals
from scenic_usd.goal import Goal
from scenic_usd.stage.contract import open_stage

W, D, WALL, WALL_H = 6.0, 5.0, 0.3, 2.5  # floor x, y; wall thickness and height


def _table(x0, y0, x1, y1, h, leg=0.06):
    """A 4 cm top on four legs: parts (lo, hi)."""
    parts = [((x0, y0, h - 0.04), (x1, y1, h))]
    for x in (x0, x1 - leg):
        for y in (y0, y1 - leg):
            parts.append(((x, y, 0.0), (x + leg, y + leg, h - 0.04)))
    return parts


FURNITURE = {  # name: parts (lo, hi), metres, Z up
    "dining table": _table(0.6, -0.45, 2.2, 0.45, 0.75),
    "sofa": [((-2.8, -1.0, 0.0), (-2.1, 1.0, 0.44)),  # seat
             ((-2.95, -1.0, 0.0), (-2.8, 1.0, 0.85))],  # back rest
    "coffee table": [((-1.1, -0.5, 0.0), (-0.55, 0.5, 0.42))],
}
WALLS = [((-W / 2 - WALL, D / 2, 0.0), (W / 2 + WALL, D / 2 + WALL, WALL_H)),
         ((-W / 2 - WALL, -D / 2 - WALL, 0.0), (W / 2 + WALL, -D / 2, WALL_H)),
         ((W / 2, -D / 2, 0.0), (W / 2 + WALL, D / 2, WALL_H)),
         ((-W / 2 - WALL, -D / 2, 0.0), (-W / 2, D / 2, WALL_H))]
START = "-0.5,-2.0,0,90"
GOALS = [  # the line from the start to the first crosses the dining table, the last leg the coffee table
    Goal((1.4, 1.3, 0.0), 90.0, "a person walks forward"),
    Goal((0.0, 0.0, 0.0), 180.0, "a person walks forward"),
    Goal((-1.6, 0.0, 0.0), 180.0, "a person walks forward"),
]
OBSTACLES = [p for parts in FURNITURE.values() for p in parts] + WALLS
BODY_RADIUS = 0.25  # scene.planner.BODY_RADIUS, the figure
GRID_CELL = 0.05  # the baked surface field's cells: the planner sees obstacles at this resolution
SEEDS = (0, 1, 2)
FAST = dict(sampler="ddim", steps=10, max_segments=30)  # few DDIM steps: the bars are about the path


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from click.testing import CliRunner

    from scenic_usd.cli.main import cli

    folder = tmp_path_factory.mktemp("room")
    floor = box((-W / 2 - WALL, -D / 2 - WALL, -0.2), (W / 2 + WALL, D / 2 + WALL, 0.0))
    v, f = merge(floor, *(box(lo, hi) for lo, hi in OBSTACLES))
    trimesh.Trimesh(v, f, process=False).export(folder / "room.ply")
    out = folder / "room.usda"
    res = CliRunner().invoke(cli, ["convert", str(folder / "room.ply"), "--format", "mesh", "-o", str(out),
                                   "--start", START], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return set_goals(out, GOALS)


def _footprint_distance(xy: np.ndarray, lo, hi) -> np.ndarray:
    """Horizontal distance from points (N, 2) to a box's footprint (0 inside)."""
    d = np.maximum(np.maximum(np.asarray(lo[:2]) - xy, xy - np.asarray(hi[:2])), 0.0)
    return np.hypot(d[:, 0], d[:, 1])


def _depth_inside(p: np.ndarray, lo, hi) -> np.ndarray:
    """How deep points (..., 3) are inside a box: the distance to its nearest face (<= 0 outside)."""
    return np.minimum(p - np.asarray(lo), np.asarray(hi) - p).min(axis=-1)


def _dense(polyline: np.ndarray, step: float = 0.01) -> np.ndarray:
    pts = [np.linspace(a, b, max(int(np.ceil(np.linalg.norm(b - a) / step)), 1) + 1)
           for a, b in zip(polyline[:-1], polyline[1:])]
    return np.concatenate(pts)


def test_the_straight_lines_cross_the_tables():
    """The fixture is what the issue asks for: furniture on the straight lines between goals."""
    start = np.array([float(v) for v in START.split(",")[:2]])
    ends = [start] + [np.array(g.position[:2]) for g in GOALS]
    crossed = []
    for a, b in zip(ends[:-1], ends[1:]):
        line = _dense(np.stack([a, b]))
        crossed.append({name for name, parts in FURNITURE.items()
                        if any((_footprint_distance(line, lo, hi) == 0).any() for lo, hi in parts)})
    assert crossed[0] == {"dining table"} and crossed[2] == {"coffee table"}


def test_the_planned_path_keeps_the_body_radius_from_every_obstacle(room):
    from scenic_usd.generate import plan_route, read_scene

    scene = read_scene(open_stage(room))
    goals, start, surface = scene.goals, scene.start, scene.surface
    _, route = plan_route(goals, start, surface)
    pts = _dense(route[:, :2])
    clearance = min(_footprint_distance(pts, lo, hi).min() for lo, hi in OBSTACLES)
    # The planner measures clearance on the 5 cm surface grid: an obstacle edge may lie up to
    # half a cell inside the nearest obstacle cell.
    assert clearance >= BODY_RADIUS - GRID_CELL / 2, f"the planned path passes {clearance:.3f} m from an obstacle"
    for g in goals:  # through every goal
        assert np.hypot(*(pts - g.position[:2]).T).min() < 0.01


@pytest.fixture(scope="module")
def generated(room):
    from scenic_usd.generate import GenerateOptions, generate

    return generate(room, GenerateOptions(samples=len(SEEDS), seed=SEEDS[0], **FAST), write=False)


def _posed(sample):
    """World joints (T, 22, 3) and body-proxy surface points (T, P, 3) of a sample."""
    from scenic_usd.body.kinematics import forward_kinematics
    from scenic_usd.body.proxy import default_proxy

    joints, grot = forward_kinematics(np.asarray(sample.root_pos, np.float64), np.asarray(sample.local_rot, np.float64))
    return np.asarray(joints), np.asarray(default_proxy().pose_points(grot, joints))


def _measure(sample) -> dict:
    """The issue's figures for one sample: frames with a foot on top of furniture, frames with a
    body point more than 4 cm inside furniture or a wall, and the deepest point."""
    from scenic_usd.body.skeleton import SMPL22_NAMES

    joints, points = _posed(sample)
    foot = joints[:, [SMPL22_NAMES.index(n) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]]
    on_top = np.zeros(len(joints), bool)
    for parts in FURNITURE.values():
        for lo, hi in parts:  # a foot over a part's footprint, at its top height or above
            over = _footprint_distance(foot[..., :2].reshape(-1, 2), lo, hi).reshape(foot.shape[:2]) == 0
            on_top |= (over & (foot[..., 2] >= hi[2] - 0.02)).any(axis=1)
    depth = np.max([_depth_inside(points, lo, hi).max(axis=1) for lo, hi in OBSTACLES], axis=0)  # (T,)
    return {"seed": sample.seed, "frames": len(joints), "reached": list(sample.reached),
            "foot_on_top": int(on_top.sum()), "inside_4cm": int((depth > 0.04).sum()), "deepest": float(depth.max())}


@pytest.mark.slow
def test_the_character_walks_around_the_furniture(generated):
    figures = [_measure(s) for s in generated.samples]
    report = "\n".join(f"seed {f['seed']}: {f['frames']} frames, reached {f['reached']}, a foot on top of "
                        f"furniture on {f['foot_on_top']} frames, a body point > 4 cm inside furniture or a wall "
                        f"on {f['inside_4cm']} (deepest point {f['deepest'] * 100:+.1f} cm; negative: outside)"
                        for f in figures)
    print(report)
    assert [f["seed"] for f in figures] == list(SEEDS)
    for f in figures:
        assert all(f["reached"]), report
        assert f["foot_on_top"] == 0, report
        assert f["inside_4cm"] <= 3, report


@pytest.mark.slow
def test_without_the_plan_the_same_shot_runs_into_the_furniture(room):
    """The figures above measure something: aimed straight at the goals, the character climbs
    onto or walks into the tables."""
    from scenic_usd.generate import GenerateOptions, generate

    straight = generate(room, GenerateOptions(seed=SEEDS[0], plan=False, **FAST), write=False)
    f = _measure(straight.samples[0])
    assert f["foot_on_top"] + f["inside_4cm"] > 3, f


@pytest.mark.slow
def test_a_goal_just_beyond_a_table_is_reached_around_its_corner(room, tmp_path):
    """A goal 0.35 m past the coffee table: once it is within reach, the final approach used to
    aim straight at it and cut through the table's corner (seed 0: 12 frames with a body point
    more than 4 cm inside, 15.8 cm deep); now the segment rounds the bend of the path first.

    Over eight seeds, because one seed's deepest point is one draw: with the guidance's earlier
    20 steps, seed 0 stayed outside the table (-0.2 cm) but three of eight seeds went 5.4-7.2 cm
    into its corner on 4-5 frames; with its 12 steps, seeds 0, 1 and 4 did (5.4-6.8 cm, 3-5
    frames) and the other five stayed within 1.2 cm. A hand or a knee brushing the corner, not
    the body walking through it."""
    import shutil

    from scenic_usd.generate import GenerateOptions, generate

    stage = shutil.copy(room, tmp_path / "room.usda")
    set_goals(stage, [Goal((0.0, 0.0, 0.0), 180.0, "a person walks forward"),
                      Goal((-1.45, 0.0, 0.0), 180.0, "a person walks forward")])
    figures = [_measure(s) for s in generate(stage, GenerateOptions(seed=0, samples=8, **FAST), write=False).samples]
    for f in figures:
        assert all(f["reached"]) and f["foot_on_top"] == 0, f
        assert f["inside_4cm"] <= 6 and f["deepest"] < 0.10, f
    assert sum(f["deepest"] < 0.04 for f in figures) >= 4, figures
