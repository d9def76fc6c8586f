"""Issue 15's acceptance test: on a room the tests make (not a shipped sample), the character
walks to an armchair, sits on it, stands up, walks to a sofa and lies down on it.

The room is built here as separate meshes (floor, walls, an armchair with a back rest and two
arms, turned 30 degrees, and a sofa along the east wall facing west) in one glTF file, converted
with the real ``convert``; the goals name the armchair's and the sofa's prims as their targets.
With the shipped models (DDPM, 100 steps, guidance), over seeds 0, 1 and 2 in one batch: the
sit goal succeeds (the pelvis 5-22 cm above the seat and over it, the head above it, for at
least 1 s) with a contact gap (the buttocks' lowest point over the seat, minus the seat top)
of at most 3 cm and a penetration into the armchair of at most 2 cm, and the lie goal
succeeds (pelvis and head within 25 cm above the sofa for at least 1 s). The bars are the
issue's.
"""

from __future__ import annotations

import math

import pytest
import trimesh

from fixtures_scenes import set_goals
from scenic_usd.goal import Goal

W, D, WALL, WALL_H = 6.0, 5.0, 0.2, 2.5
CHAIR_AT, CHAIR_YAW = (-1.2, 1.1), math.radians(-60.0)  # faces (cos, sin)(-60 deg): toward the room's middle
SOFA_X = 2.45  # the sofa's back against the east wall, it faces -x
START = "-2.3,-1.6,0,0"
SEEDS = (0, 1, 2)


def _box(centre, size, yaw=0.0, about=(0.0, 0.0)):
    m = trimesh.creation.box(size)
    m.apply_translation(centre)
    if yaw:
        m.apply_transform(trimesh.transformations.rotation_matrix(yaw, (0, 0, 1), (*about, 0.0)))
    return m


def _armchair():
    """Seat 0.5 x 0.5 (top 0.44 m), back rest behind (-x before turning), arms on both sides,
    built facing +x at CHAIR_AT and turned to CHAIR_YAW about its centre."""
    x, y = CHAIR_AT
    parts = [_box((x, y, 0.22), (0.5, 0.5, 0.44)),
             _box((x - 0.29, y, 0.45), (0.08, 0.66, 0.9)),
             _box((x, y + 0.29, 0.3), (0.5, 0.08, 0.6)),
             _box((x, y - 0.29, 0.3), (0.5, 0.08, 0.6))]
    return trimesh.util.concatenate([p.apply_transform(trimesh.transformations.rotation_matrix(
        CHAIR_YAW, (0, 0, 1), (x, y, 0.0))) for p in parts])


def _sofa():
    """Seat 0.85 deep x 2.0 long (top 0.43 m) facing -x, back rest against the east wall, arms."""
    seat = _box((SOFA_X - 0.425, 0.2, 0.215), (0.85, 2.0, 0.43))
    back = _box((SOFA_X + 0.1, 0.2, 0.43), (0.2, 2.0, 0.86))
    arms = [_box((SOFA_X - 0.325, 0.2 + s * 1.07, 0.3), (1.05, 0.14, 0.6)) for s in (-1, 1)]
    return trimesh.util.concatenate([seat, back, *arms])


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    from click.testing import CliRunner

    from scenic_usd.cli.main import cli
    from scenic_usd.generate import DEFAULT_INTERACTION_MODEL, GenerateOptions, generate

    if not (DEFAULT_INTERACTION_MODEL / "model.safetensors").exists():
        pytest.fail("the shipped interaction model is missing")
    folder = tmp_path_factory.mktemp("sit")
    scene = trimesh.Scene()
    scene.add_geometry(_box((0, 0, -0.1), (W, D, 0.2)), node_name="floor", geom_name="floor")
    walls = [_box((0, D / 2 + WALL / 2, WALL_H / 2), (W + 2 * WALL, WALL, WALL_H)),
             _box((0, -D / 2 - WALL / 2, WALL_H / 2), (W + 2 * WALL, WALL, WALL_H)),
             _box((W / 2 + WALL / 2, 0, WALL_H / 2), (WALL, D, WALL_H)),
             _box((-W / 2 - WALL / 2, 0, WALL_H / 2), (WALL, D, WALL_H))]
    scene.add_geometry(trimesh.util.concatenate(walls), node_name="walls", geom_name="walls")
    scene.add_geometry(_armchair(), node_name="armchair", geom_name="armchair")
    scene.add_geometry(_sofa(), node_name="sofa", geom_name="sofa")
    scene.export(folder / "room.glb")
    out = folder / "room.usda"
    res = CliRunner().invoke(cli, ["convert", str(folder / "room.glb"), "--format", "mesh", "--option", "up_axis=Z",
                                   "-o", str(out), "--start", START], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    from scenic_usd.stage.contract import open_stage

    stage = open_stage(out)
    prims = {p.GetName(): str(p.GetPath()) for p in stage.Traverse() if p.GetTypeName() == "Mesh"}
    goals = [Goal((CHAIR_AT[0], CHAIR_AT[1], 0.44), math.degrees(CHAIR_YAW), "a person sits down on the chair",
                  action="sit", target=prims["armchair"]),
             Goal((SOFA_X - 0.425, 0.2, 0.43), 180.0, "a person lies down on the sofa", action="lie",
                  target=prims["sofa"])]
    set_goals(out, goals)
    result = generate(out, GenerateOptions(samples=len(SEEDS), seed=SEEDS[0]), output=folder / "shot.usda")
    from scenic_usd.generate import read_scene

    return result, read_scene(open_stage(out))


def test_the_shot_validates(shot):
    from pxr import Usd

    from scenic_usd.stage.validate import ERROR, validate_stage

    result, _ = shot
    assert result.model_id == "scenic_default+scenic_interaction"  # both models in the provenance
    for path in (result.written, *result.sample_layers):
        assert [str(f) for f in validate_stage(Usd.Stage.Open(str(path))) if f.severity == ERROR] == []


def test_the_front_of_each_object_is_found_from_its_geometry(shot):
    _, scene = shot
    chair, sofa = scene.interactions[0], scene.interactions[1]
    assert abs(math.remainder(chair.seat.yaw - CHAIR_YAW, 2 * math.pi)) < math.radians(5)
    assert abs(math.remainder(sofa.seat.yaw - math.pi, 2 * math.pi)) < math.radians(5)
    assert chair.seat.top == pytest.approx(0.44, abs=0.01) and sofa.seat.top == pytest.approx(0.43, abs=0.01)


def test_the_sit_goal_succeeds_over_three_seeds(shot):
    """The issue's measures, as ``scenic-usd eval`` takes them (``eval.interaction``)."""
    from scenic_usd.eval.interaction import body_points, contact_gap_cm, penetration_cm, support_points
    from scenic_usd.model.interaction import seated_frames, settled

    result, scene = shot
    chair = scene.interactions[0]
    for s in result.samples:
        joints, pts = body_points(s.root_pos, s.local_rot)
        on_chair = s.goal_index == 0
        seated = seated_frames(joints, chair.seat) & on_chair
        assert settled(seated, 30), f"seed {s.seed}: never seated for 1 s ({seated.sum()} seated frames)"
        local = chair.seat.to_local(pts.reshape(-1, 3)).reshape(pts.shape)
        gap = contact_gap_cm(local, seated, chair.seat, support_points()["sit"])
        assert gap <= 3.0, f"seed {s.seed}: contact gap {gap:.1f} cm"
        pen = penetration_cm(local[on_chair], chair.sdf)
        assert pen <= 2.0, f"seed {s.seed}: penetration {pen:.1f} cm"
        assert s.reached[0]


def test_the_lie_goal_succeeds_over_three_seeds(shot):
    from scenic_usd.eval.interaction import body_points
    from scenic_usd.model.interaction import lying_frames, settled

    result, scene = shot
    sofa = scene.interactions[1]
    for s in result.samples:
        joints, _ = body_points(s.root_pos, s.local_rot)
        lying = lying_frames(joints, sofa.seat) & (s.goal_index == 1)
        assert settled(lying, 30), f"seed {s.seed}: never lying for 1 s ({lying.sum()} lying frames)"
        assert s.reached[1]


@pytest.mark.parametrize("target, problem", [
    ("", "needs a target object"),
    ("cabinet", "has no seat surface between 0.3 and 0.9 m"),
    ("stool", "too small"),
    ("far", "m from the seat of its target"),
])
def test_an_unsuitable_target_is_refused_by_name_before_generating(tmp_path, target, problem):
    """A sit goal without a target, on a 1.2 m cabinet, on a 15 cm stool, or 2 m from its seat: a
    one-line error that names the goal, exit code 2, nothing written."""
    from click.testing import CliRunner

    from scenic_usd.cli.main import cli
    from scenic_usd.stage.contract import open_stage

    scene = trimesh.Scene()
    scene.add_geometry(_box((0, 0, -0.1), (4, 4, 0.2)), node_name="floor", geom_name="floor")
    scene.add_geometry(_box((1.0, 1.0, 0.6), (0.6, 0.5, 1.2)), node_name="cabinet", geom_name="cabinet")
    scene.add_geometry(_box((-1.0, 1.0, 0.2), (0.15, 0.15, 0.4)), node_name="stool", geom_name="stool")
    scene.add_geometry(_box((1.0, -1.0, 0.22), (0.5, 0.5, 0.44)), node_name="far", geom_name="far")
    scene.export(tmp_path / "room.glb")
    out = tmp_path / "room.usda"
    runner = CliRunner()
    res = runner.invoke(cli, ["convert", str(tmp_path / "room.glb"), "--format", "mesh", "--option", "up_axis=Z",
                              "-o", str(out), "--start", "-1,-1,0,0"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    stage = open_stage(out)
    prims = {p.GetName(): str(p.GetPath()) for p in stage.Traverse() if p.GetTypeName() == "Mesh"}
    del stage
    at = {"stool": (-1.0, 1.0, 0.4), "far": (-1.2, -1.0, 0.0)}.get(target, (1.0, 1.0, 0.0))
    set_goals(out, [Goal(at, 0.0, "a person sits down", action="sit", target=prims.get(target, ""))])
    before = out.read_bytes()
    res = runner.invoke(cli, ["generate", str(out), "-o", str(tmp_path / "shot.usda")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip() and "generate" not in ln[:9]]
    assert len(lines) == 1 and "/World/Goals/Goal_000" in lines[0] and problem in lines[0], res.output
    assert out.read_bytes() == before and not (tmp_path / "shot.usda").exists()
