"""``generate`` follows a planned path (issue 20, item 2): around a 1 m box with the shipped
model, straight at the goal with ``--no-plan``, and unreachable goals refused up front."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fixtures_scenes import set_goals
from scenic_usd.errors import InputError
from scenic_usd.generate import GenerateOptions, generate
from scenic_usd.goal import Goal
from scenic_usd.stage.contract import open_stage

BOX = ((0.0, 0.0), (1.0, 1.0), 1.0)  # centre xy, size xy, height: right on the straight line


def _stage(cli, tmp_path, goal):
    floor = trimesh.creation.box((10.0, 6.0, 0.2))
    floor.apply_translation((0.0, 0.0, -0.1))
    (cx, cy), (sx, sy), h = BOX
    box = trimesh.creation.box((sx, sy, h))
    box.apply_translation((cx, cy, h / 2))
    mesh = tmp_path / "scene.ply"
    trimesh.util.concatenate([floor, box]).export(mesh)
    out = tmp_path / "scene.usda"
    res = cli("convert", mesh, "--format", "mesh", "-o", out, "--start", "-3,0,0,0")
    assert res.exit_code == 0, res.output
    return set_goals(out, [goal])


def _in_box(xy, margin=0.0):
    (cx, cy), (sx, sy), _ = BOX
    return (np.abs(xy[:, 0] - cx) < sx / 2 + margin) & (np.abs(xy[:, 1] - cy) < sy / 2 + margin)


@pytest.mark.slow
def test_walks_around_a_box_and_crosses_it_without_the_plan(cli, tmp_path):
    path = _stage(cli, tmp_path, Goal((3.0, 0.0, 0.0), 0.0, "a person walks forward"))
    planned = generate(path, GenerateOptions(sampler="ddim", steps=10, max_segments=10, seed=0), write=False)
    root = planned.samples[0].root_pos
    assert planned.samples[0].reached == [True]
    assert not _in_box(root[:, :2], margin=0.15).any()  # the pelvis keeps clear of the box
    straight = generate(path, GenerateOptions(sampler="ddim", steps=10, max_segments=10, seed=0, plan=False),
                        write=False)
    assert _in_box(straight.samples[0].root_pos[:, :2]).any()  # today's straight line runs into it


def test_a_goal_on_top_of_the_box_is_refused_before_anything_is_written(cli, tmp_path):
    path = _stage(cli, tmp_path, Goal((0.0, 0.0, 1.0), 0.0, "stand on the box"))
    out = tmp_path / "shot.usda"
    res = cli("generate", path, "-o", out, "--sampler", "ddim", "--steps", "2", "--max-segments", "1")
    assert res.exit_code == 2 and not out.exists()
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]  # (after the progress bar)
    assert len(errors) == 1 and errors[0].startswith("error: /World/Goals/") and "no walkable path" in errors[0]
    with pytest.raises(InputError):
        generate(path, GenerateOptions(sampler="ddim", steps=2, max_segments=1), write=False)


def test_the_documented_in_process_call_works(tmp_path):
    import scenic_usd

    assert callable(scenic_usd.generate) and scenic_usd.generate.GenerateOptions is GenerateOptions
    with pytest.raises(InputError, match="missing.usda"):
        scenic_usd.generate(tmp_path / "missing.usda", GenerateOptions(plan=False), write=False)


def test_on_the_stairs_sample_the_route_goes_up_the_stairs():
    from conftest import SAMPLES
    from scenic_usd.generate import plan_route, read_scene
    from scenic_usd.scene.planner import plan_path

    scene = read_scene(open_stage(SAMPLES / "stairs.usda"))
    goals, start, surface = scene.goals, scene.start, scene.surface
    grid, route = plan_route(goals, start, surface)  # every goal reachable
    path = plan_path(grid, start.position, goals[0].position)
    z = path.points[:, 2]
    assert z[-1] - z[0] > 0.5 and np.all(np.diff(z) > -0.01)  # climbs, never down on the way up
    assert path.length < 1.2 * np.linalg.norm(np.subtract(goals[0].position[:2], start.position[:2]))
    assert np.allclose(route[0, :2], start.position[:2], atol=0.05) and len(route) >= len(path.points)


def test_the_plan_is_part_of_the_shot_and_the_preview(cli, tmp_path):
    from pxr import Usd, UsdGeom

    from scenic_usd.preview.scene import load_preview
    from scenic_usd.stage.validate import ERROR, validate_stage

    path = _stage(cli, tmp_path, Goal((3.0, 0.0, 0.0), 0.0, "a person walks forward"))
    shot = tmp_path / "shot.usda"
    generate(path, GenerateOptions(sampler="ddim", steps=2, max_segments=1), output=shot)
    stage = Usd.Stage.Open(str(shot))
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    prim = stage.GetPrimAtPath("/World/Character/PlannedPath")
    curve = UsdGeom.BasisCurves(prim)
    assert UsdGeom.Imageable(prim).ComputePurpose() == UsdGeom.Tokens.guide
    assert UsdGeom.Xformable(prim).GetResetXformStack() and curve.GetTypeAttr().Get() == "linear"
    pts = np.asarray(curve.GetPointsAttr().Get())
    assert np.allclose(pts[0, :2], [-3.0, 0.0], atol=0.05) and np.allclose(pts[-1, :2], [3.0, 0.0], atol=0.05)
    assert not _in_box(pts[:, :2], margin=0.2).any()  # around the box, with the body radius
    guides = load_preview(shot).guides
    assert len(guides) == 1 and np.allclose(guides[0], pts, atol=1e-5)
    generate(path, GenerateOptions(sampler="ddim", steps=2, max_segments=1, plan=False), output=shot)
    assert not Usd.Stage.Open(str(shot)).GetPrimAtPath("/World/Character/PlannedPath")  # no plan, no guide


def test_a_goal_may_allow_climbing_onto_the_box(cli, tmp_path):
    from scenic_usd.generate import plan_route, read_scene
    from scenic_usd.stage.goals import read_goals

    path = _stage(cli, tmp_path, Goal((3.0, 0.0, 0.0), 0.0, "a person walks forward"))
    res = cli("goals", "clear", path)
    assert res.exit_code == 0
    res = cli("goals", "add", path, "--at", "0,0,1", "--text", "climb onto the box", "--max-step", "1.1")
    assert res.exit_code == 0, res.output
    (goal,) = read_goals(open_stage(path))
    assert goal.max_step_m == pytest.approx(1.1)
    scene = read_scene(open_stage(path))
    _, route = plan_route(scene.goals, scene.start, scene.surface)  # allowed now; the default 0.25 m refuses it (test above)
    assert route[-1, 2] == pytest.approx(1.0, abs=0.05)
