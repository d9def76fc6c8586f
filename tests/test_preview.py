"""``scenic-usd preview``: off-screen renders of a composed stage with (synthetic) motion.

The stage is built here: ``samples/stairs.usda`` plus two synthetic walks written by the real
motion-layer writer and composed as ``motionSample`` variants (``preview.demo``). Sizes are
tiny (160 x 120) to keep the whole file to a few seconds.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import SAMPLES

W, H = 160, 120


@pytest.fixture(scope="module")
def shot(demo_shot):
    return demo_shot


@pytest.fixture(scope="module")
def data(shot):
    from scenic_usd.preview.scene import load_preview

    return load_preview(shot)


@pytest.fixture
def run(cli):
    """``scenic-usd preview ...`` in-process, through the real command group."""
    return lambda *args: cli("preview", *args)


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if p.name.startswith(".")]


def _assert_not_blank(img: np.ndarray):
    assert img.dtype == np.uint8 and img.ndim == 3
    assert img.std() > 15, "image looks blank"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, "too few distinct colours"


# ---------------------------------------------------------------------- reading the stage


def test_load_reads_scene_goals_and_motion(data):
    assert data.sample == "sample_000" and data.samples == ["sample_000", "sample_001"]
    assert len(data.meshes) == 1 and len(data.meshes[0].faces) > 50
    assert [g.text for g in data.goals] == ["walk upstairs", "walk down the stairs like a zombie"]
    m = data.motion
    assert m.num_frames == 24 and m.joints.shape == (24, 22, 3)
    assert m.contacts.shape == (24, 4) and m.contact_joints == [7, 8, 10, 11]
    # The walk goes from the start (-3, 0) over the stairs toward +X, pelvis above the treads.
    assert m.pelvis[0, 0] == pytest.approx(-3.0, abs=1e-3) and m.pelvis[-1, 0] > 2.5
    top = np.argmin(np.abs(m.pelvis[:, 0]))
    assert m.pelvis[top, 2] > 1.02 + 0.7
    # UsdSkel skinning: the posed body surrounds the pelvis, and moves with it.
    b0, b1 = m.body_points(0), m.body_points(23)
    assert b0.shape == b1.shape and np.isfinite(b0).all()
    assert np.linalg.norm(b0.mean(0)[:2] - m.pelvis[0, :2]) < 0.3
    assert b1[:, 0].mean() - b0[:, 0].mean() > 5.0


def test_sample_is_selected_without_touching_the_file(shot):
    from scenic_usd.preview.scene import load_preview

    before = _digest(shot)
    a = load_preview(shot, sample=0)
    b = load_preview(shot, sample=1)
    assert b.sample == "sample_001"
    assert b.motion.pelvis[:, 1].mean() - a.motion.pelvis[:, 1].mean() == pytest.approx(0.15, abs=1e-4)
    assert _digest(shot) == before


def test_huge_meshes_are_decimated():
    from scenic_usd.preview.scene import SceneMesh, limit_scene

    import pyvista as pv

    plane = pv.Plane(i_resolution=60, j_resolution=60).triangulate()
    m = SceneMesh("m", np.asarray(plane.points, np.float32), np.asarray(plane.regular_faces, np.int64))
    note = limit_scene([m], [], max_triangles=2000)
    assert "decimated" in note and len(m.faces) <= 2200 and len(m.faces) > 500


def test_scene_is_coloured_by_semantic_class():
    """The room sample's floor, walls, tables and sofa each get their class colour (they were
    one stored vertex colour each, the tables as brown as the floor)."""
    from scenic_usd.preview.palette import FLOOR, STRUCTURE
    from scenic_usd.preview.scene import load_preview

    data = load_preview(SAMPLES / "room.usda")
    colors = {m.label: np.asarray(m.color) for m in data.meshes}
    assert {"floor", "wall", "table", "sofa", "chair", "cabinet"} <= set(colors)
    assert all(m.point_colors is None and m.face_colors is None for m in data.meshes)  # one colour a mesh
    assert tuple(colors["floor"]) == FLOOR and tuple(colors["wall"]) == STRUCTURE
    furniture = [colors[c] for c in ("table", "sofa", "chair", "cabinet")]
    for i, c in enumerate(furniture):
        assert np.ptp(c) > 0.3, "furniture colours are saturated"
        assert np.linalg.norm(c - colors["floor"]) > 0.3
        assert all(np.linalg.norm(c - d) > 0.25 for d in furniture[i + 1:])
    stored = load_preview(SAMPLES / "room.usda", semantic_colors=False).meshes
    assert len(stored) == 1 and stored[0].point_colors is not None  # the stage's own displayColor
    assert sum(len(m.faces) for m in data.meshes) == len(stored[0].faces)


def test_subsets_colour_their_own_triangles_of_polygons(tmp_path):
    """Two quads, the second one in a GeomSubset labelled "coffee table": its two triangles
    become a mesh of their own in the table colour; the rest keeps the mesh's own label."""
    from pxr import Usd, UsdGeom, Vt

    from scenic_usd.preview.palette import class_color
    from scenic_usd.preview.scene import read_scene
    from scenic_usd.stage.contract import StageFrame
    from scenic_usd.stage.scene import author_labels

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Scene/Geometry/m")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                           (2, 0, 0.5), (3, 0, 0.5), (3, 1, 0.5), (2, 1, 0.5)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 4, 5, 6, 7])
    author_labels(mesh.GetPrim(), {"class": ["floor"]})
    sub = UsdGeom.Subset.CreateGeomSubset(mesh, "object_2", UsdGeom.Tokens.face, Vt.IntArray([1]), "semantics")
    author_labels(sub.GetPrim(), {"class": ["Coffee_Table"], "object_id": ["2"]})
    meshes, _ = read_scene(stage, StageFrame.of(stage))
    by = {m.label: m for m in meshes}
    assert set(by) == {"floor", "Coffee_Table"}
    table = by["Coffee_Table"]
    assert table.color == class_color("table") and len(table.faces) == 2 and len(table.points) == 4
    assert np.allclose(table.points[:, 2], 0.5) and np.allclose(by["floor"].points[:, 2], 0.0)


@pytest.mark.parametrize("label, group", [
    ("floor", "floor"), ("stairs", "floor"), ("coffee table", "table"), ("Dining_Table", "table"),
    ("table lamp", "appliance"), ("chest_of_drawers", "storage"), ("kitchen cabinet", "storage"),
    ("chairs", "chair"), ("sofa", "sofa"), ("wall-plug", "structure"), ("vase", None),
])
def test_class_names_find_their_group(label, group):
    from scenic_usd.preview.palette import UNKNOWN, class_color, class_group

    assert class_group(label) == group
    assert (class_color(label) == UNKNOWN) == (group is None)


# ---------------------------------------------------------------------- rendering


def test_png_contact_sheet_is_not_blank(run, shot, tmp_path):
    out = tmp_path / "sheet.png"
    r = run(shot, "-o", out, "--size", f"{W}x{H}")
    assert r.exit_code == 0, r.output
    import imageio.v2 as imageio

    sheet = imageio.imread(out)[..., :3]
    assert sheet.shape == (2 * H + 4, 3 * W + 8, 3)  # 6 frames, 3 columns, 4 px gaps
    _assert_not_blank(sheet)
    for r_ in range(2):
        for c in range(3):
            _assert_not_blank(sheet[r_ * (H + 4): r_ * (H + 4) + H, c * (W + 4): c * (W + 4) + W])
    assert _no_temp_files(tmp_path)


@pytest.mark.parametrize("camera", ["follow", "orbit", "fixed"])
def test_pelvis_projects_inside_the_image_onto_the_body(data, camera):
    from scenic_usd.preview.render import Previewer

    with Previewer(data, (W, H), camera) as prev:
        for i in (0, 11, 23):
            img = prev.render(i)
            x, y = prev.pelvis_pixel(i)
            assert 0 <= x < W and 0 <= y < H, (camera, i, x, y)
            if camera == "fixed":  # small there, and a goal's text may be drawn over it
                continue
            # The body (blue) is drawn where the pelvis projects: projection and render agree.
            xi, yi = int(x), int(y)
            win = img[max(0, yi - 6): yi + 7, max(0, xi - 6): xi + 7].reshape(-1, 3).astype(int)
            blue = (win[:, 2] > win[:, 0] + 40) & (win[:, 2] > win[:, 1] + 10)
            assert blue.any(), (camera, i, x, y)


def test_project_matches_the_image_convention(data):
    """x from the left, y from the top: the pelvis is above the feet in a follow view."""
    from scenic_usd.preview.render import Previewer

    with Previewer(data, (W, H)) as prev:
        prev.set_frame(5)
        pelvis, foot = prev.project(np.stack([data.motion.pelvis[5], data.motion.joints[5, 7]]))
        assert pelvis[1] < foot[1]


def test_mp4_has_the_frames_and_size(run, shot, tmp_path):
    out = tmp_path / "clip.mp4"
    r = run(shot, "-o", out, "--size", f"{W}x{H}", "--frames", "2:14", "--camera", "orbit", "--fps", "15")
    assert r.exit_code == 0, r.output
    assert "12 frames" in r.output
    import imageio.v2 as imageio

    reader = imageio.get_reader(out)
    meta = reader.get_meta_data()
    assert tuple(meta["size"]) == (W, H) and meta["fps"] == pytest.approx(15)
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == 12
    _assert_not_blank(frames[6])
    assert _no_temp_files(tmp_path)


def test_gif(run, shot, tmp_path):
    out = tmp_path / "clip.gif"
    r = run(shot, "-o", out, "--size", f"{W}x{H}", "--frames", ":5", "--sample", "1")
    assert r.exit_code == 0, r.output
    import imageio.v2 as imageio

    frames = imageio.mimread(out)
    assert len(frames) == 5 and frames[0].shape[:2] == (H, W)
    _assert_not_blank(np.asarray(frames[2])[..., :3])


def test_stage_without_motion_renders_scene_goals_and_start(run, tmp_path):
    stage = SAMPLES / "stairs.usda"
    before = _digest(stage)
    out = tmp_path / "still.png"
    r = run(stage, "-o", out, "--size", f"{W}x{H}", "--camera", "fixed")
    assert r.exit_code == 0, r.output
    import imageio.v2 as imageio

    img = imageio.imread(out)[..., :3]
    assert img.shape == (H, W, 3)
    _assert_not_blank(img)
    assert _digest(stage) == before


def test_help_has_an_example(run):
    r = run("--help")
    assert r.exit_code == 0 and "Example:" in r.output and "scenic-usd preview" in r.output


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "args, where",
    [
        (["{missing}", "-o", "{out}.png"], "no such file"),
        (["{shot}", "-o", "{out}.png", "--frames", "a:b"], "--frames"),
        (["{shot}", "-o", "{out}.png", "--frames", "20:10"], "--frames"),
        (["{shot}", "-o", "{out}.png", "--frames", "100:200"], "--frames"),
        (["{shot}", "-o", "{out}.png", "--size", "640"], "--size"),
        (["{shot}", "-o", "{out}.png", "--size", "8x8"], "--size"),
        (["{shot}", "-o", "{out}.png", "--size", "axb"], "--size"),
        (["{shot}", "-o", "{out}.mp4", "--size", "161x120"], "--size"),
        (["{shot}", "-o", "{out}.png", "--sample", "7"], "--sample"),
        (["{stairs}", "-o", "{out}.png", "--sample", "0"], "--sample"),
        (["{shot}", "-o", "{out}.avi"], "output must end in"),
        (["{shot}", "-o", "{out}.png", "--fps", "0"], "--fps"),
        (["{shot}"], "-o"),
        (["{shot}", "--interactive"], "--interactive"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_output(run, shot, tmp_path, monkeypatch, args, where):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out_base = tmp_path / "out"
    subs = {"missing": tmp_path / "nope.usda", "out": out_base, "shot": shot, "stairs": SAMPLES / "stairs.usda"}
    argv = [a.format(**subs) for a in args]
    r = run(*argv)
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and where in lines[0], r.output
    assert list(tmp_path.iterdir()) == [], "no output (and no temporary file) may be left"


def test_frames_parsing():
    from scenic_usd.errors import InputError
    from scenic_usd.preview.render import parse_frames, parse_size

    frames = np.arange(10, 40)
    assert parse_frames(None, frames).tolist() == list(range(30))
    assert parse_frames("12:15", frames).tolist() == [2, 3, 4]
    assert parse_frames(":12", frames).tolist() == [0, 1]
    assert parse_frames("38:", frames).tolist() == [28, 29]
    assert parse_frames("20", frames).tolist() == [10]
    assert parse_size("320x240") == (320, 240)
    with pytest.raises(InputError):
        parse_frames("0:5", frames)  # before the motion starts


def test_interactive_needs_a_display(data, monkeypatch):
    from scenic_usd.errors import InputError
    from scenic_usd.preview.render import run_interactive

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if os.name == "posix" and os.uname().sysname == "Linux":
        with pytest.raises(InputError, match="display"):
            run_interactive(data)


def test_skeleton_is_drawn_when_there_is_no_body_mesh(shot, tmp_path):
    from pxr import Sdf

    from scenic_usd.preview.render import Previewer
    from scenic_usd.preview.scene import load_preview

    layer = Sdf.Layer.CreateNew(str(tmp_path / "bare.usda"))
    layer.subLayerPaths.append(str(shot))
    body = Sdf.CreatePrimInLayer(layer, "/World/Character/Motion/Body")
    body.specifier = Sdf.SpecifierOver
    body.active = False
    layer.Save()
    data = load_preview(tmp_path / "bare.usda")
    assert data.motion is not None and data.motion.body_faces is None and data.motion.body_points(0) is None
    with Previewer(data, (W, H)) as prev:
        img = prev.render(3)
        assert prev.skeleton is not None and prev.body is None
        x, y = prev.pelvis_pixel(3)
    assert 0 <= x < W and 0 <= y < H
    _assert_not_blank(img)


def test_the_rendered_room_shows_the_table_in_its_class_colour():
    """Where the dining table's top projects, the image is the table's teal, not the floor."""
    from scenic_usd.preview.render import Previewer
    from scenic_usd.preview.scene import load_preview

    data = load_preview(SAMPLES / "room.usda")
    tops = [m for m in data.meshes if m.label == "table"]
    assert tops
    pts = tops[0].points
    top = pts[pts[:, 2] > pts[:, 2].max() - 0.01]
    dining = top[top[:, 0] < 0].mean(0)  # the table west of the origin
    with Previewer(data, (W, H), "fixed") as prev:
        img = prev.render(0).astype(int)
        x, y = prev.project(dining[None])[0]
    win = img[int(y) - 1: int(y) + 2, int(x) - 1: int(x) + 2].reshape(-1, 3)
    r, g, b = np.median(win, axis=0)
    assert g > r + 60 and b > r + 40, (r, g, b)
