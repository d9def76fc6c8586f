"""``scenic-usd export``: a shot as glTF 2.0.

The shot is ``samples/stairs.usda`` with two synthetic walks written by the real motion-layer
writer (``preview.demo``), plus a planned path. The GLB is read back here with numpy alone: the
node hierarchy and the animation evaluated at a frame give joint world positions, and glTF's
linear blend skinning gives the body's points; both are compared with UsdSkel's own evaluation
of the shot. The Khronos validator (npm ``gltf-validator``) runs where ``node`` is available.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest

from conftest import SAMPLES

VALIDATOR_VERSION = "2.0.0-dev.3.10"
TOOLS = Path(__file__).parent / "tools"
TO_GLTF = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # written out again: the test's own


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    from pxr import Usd, UsdGeom

    from scenic_usd.preview.demo import make_demo_stage

    folder = tmp_path_factory.mktemp("export")
    path = make_demo_stage(SAMPLES / "stairs.usda", folder / "stairs_shot.usda", num_frames=24, num_samples=2)
    stage = Usd.Stage.Open(str(path))  # a planned path, as generate writes it: a guide curve
    curve = UsdGeom.BasisCurves.Define(stage, "/World/Plan/Path")
    curve.CreateTypeAttr("linear")
    curve.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 0.5, 0.3)])
    curve.CreateCurveVertexCountsAttr([3])
    curve.CreatePurposeAttr(UsdGeom.Tokens.guide)
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def glb(shot, tmp_path_factory):
    from scenic_usd.export.gltf import export_gltf

    out = tmp_path_factory.mktemp("glb") / "shot.glb"
    result = export_gltf(shot, out)
    return out, result


# ---------------------------------------------------------------------- an independent reader


def _accessor(doc: gl.GLTF2, blob: bytes, i: int) -> np.ndarray:
    acc = doc.accessors[i]
    view = doc.bufferViews[acc.bufferView]
    dtype = {gl.FLOAT: np.float32, gl.UNSIGNED_BYTE: np.uint8, gl.UNSIGNED_SHORT: np.uint16,
             gl.UNSIGNED_INT: np.uint32}[acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    a = np.frombuffer(blob, dtype, acc.count * width, start)
    return a.reshape(acc.count, width) if width > 1 else a


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _local(node: gl.Node, pose: dict) -> np.ndarray:
    """A node's column-vector local matrix, its TRS replaced by an animation's ``pose``."""
    if node.matrix is not None:
        return np.array(node.matrix, np.float64).reshape(4, 4).T  # column-major
    t = pose.get("translation", node.translation or [0, 0, 0])
    r = pose.get("rotation", node.rotation or [0, 0, 0, 1])
    s = pose.get("scale", node.scale or [1, 1, 1])
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(np.asarray(r, np.float64)) * np.asarray(s, np.float64)
    m[:3, 3] = t
    return m


def world_matrices(doc: gl.GLTF2, blob: bytes, animation: int, time: float) -> dict[int, np.ndarray]:
    """Every node's world matrix (column vectors) with ``animation`` sampled at ``time``
    (linear interpolation of translation and scale, normalised lerp of rotation)."""
    poses: dict[int, dict] = {}
    anim = doc.animations[animation]
    for ch in anim.channels:
        sampler = anim.samplers[ch.sampler]
        times, values = _accessor(doc, blob, sampler.input), _accessor(doc, blob, sampler.output)
        k = int(np.clip(np.searchsorted(times, time, side="right") - 1, 0, len(times) - 1))
        k1 = min(k + 1, len(times) - 1)
        u = 0.0 if k1 == k else float(np.clip((time - times[k]) / (times[k1] - times[k]), 0, 1))
        v = (1 - u) * values[k].astype(np.float64) + u * values[k1]
        poses.setdefault(ch.target.node, {})[ch.target.path] = v
    out: dict[int, np.ndarray] = {}

    def visit(i: int, parent: np.ndarray) -> None:
        out[i] = parent @ _local(doc.nodes[i], poses.get(i, {}))
        for c in doc.nodes[i].children or []:
            visit(c, out[i])

    for root in doc.scenes[doc.scene].nodes:
        visit(root, np.eye(4))
    return out


def _node(doc: gl.GLTF2, name: str) -> int:
    return next(i for i, n in enumerate(doc.nodes) if n.name == name)


def _usd_track(shot: Path, sample: int):
    """UsdSkel's joint world positions and skinned body points (internal frame) of a sample."""
    from scenic_usd.preview.scene import load_preview

    data = load_preview(shot, sample)
    return data.motion


# ---------------------------------------------------------------------- tests


def test_one_animation_per_sample_named_like_the_variants(glb):
    path, result = glb
    doc = gl.GLTF2().load(str(path))
    assert [a.name for a in doc.animations] == ["sample_000", "sample_001"] == result.samples
    assert doc.asset.extras["samples"] == result.samples
    assert doc.animations[0].extras["fps"] == 30.0
    texts = doc.animations[0].extras["texts"]
    assert texts and all({"text", "startFrame", "endFrame"} <= set(t) for t in texts)
    skin = doc.skins[0]
    assert [doc.nodes[j].name for j in skin.joints][:3] == ["pelvis", "left_hip", "right_hip"]
    assert len(skin.joints) == 22 and doc.nodes[doc.asset.extras["followNode"]].name == "pelvis"
    body = doc.nodes[_node(doc, "body")]
    assert body.skin == 0 and _node(doc, "body") in doc.scenes[0].nodes  # skinned mesh at the root


@pytest.mark.parametrize("sample", [0, 1])
def test_joint_world_positions_match_usdskel_within_1mm(glb, shot, sample):
    path, _ = glb
    doc = gl.GLTF2().load(str(path))
    blob = doc.binary_blob()
    track = _usd_track(shot, sample)
    fps, start = doc.asset.extras["fps"], doc.asset.extras["startFrame"]
    joints = doc.skins[0].joints
    for i in (0, track.num_frames // 2, track.num_frames - 1):
        t = (track.frames[i] - start) / fps
        world = world_matrices(doc, blob, sample, t)
        got = np.array([world[j][:3, 3] for j in joints])
        want = track.joints[i] @ TO_GLTF  # internal (Z up) -> glTF (Y up)
        assert np.abs(got - want).max() < 1e-3, (sample, i)


def test_glTF_skinning_of_the_body_equals_usdskel_skinning(glb, shot):
    path, _ = glb
    doc = gl.GLTF2().load(str(path))
    blob = doc.binary_blob()
    track = _usd_track(shot, 1)
    skin = doc.skins[0]
    ibm = _accessor(doc, blob, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    prim = doc.meshes[doc.nodes[_node(doc, "body")].mesh].primitives[0]
    pts = _accessor(doc, blob, prim.attributes.POSITION).astype(np.float64)
    jnt = _accessor(doc, blob, prim.attributes.JOINTS_0).astype(np.int64)
    wts = _accessor(doc, blob, prim.attributes.WEIGHTS_0).astype(np.float64)
    assert np.allclose(wts.sum(1), 1.0, atol=1e-6)
    i = track.num_frames - 1
    world = world_matrices(doc, blob, 1, (track.frames[i] - doc.asset.extras["startFrame"]) / 30.0)
    joint_mats = np.array([world[j] for j in skin.joints]) @ ibm  # (J, 4, 4)
    hom = np.c_[pts, np.ones(len(pts))]
    skinned = np.einsum("vk,vkab,vb->va", wts, joint_mats[jnt], hom)[:, :3]
    want = track.body_points(i) @ TO_GLTF
    assert np.abs(skinned - want).max() < 1e-3


def test_y_up_metres_goals_and_planned_path(glb, shot):
    from scenic_usd.preview.scene import load_preview

    path, result = glb
    doc = gl.GLTF2().load(str(path))
    blob = doc.binary_blob()
    data = load_preview(shot)
    assert result.goals == len(data.goals) == 2
    for k, goal in enumerate(data.goals):
        node = doc.nodes[_node(doc, f"goal_{k:02d}")]
        assert np.allclose(node.translation, np.asarray(goal.position) @ TO_GLTF, atol=1e-6)
        assert node.extras["text"] == goal.text and node.extras["headingDeg"] == pytest.approx(goal.heading_deg)
        # The node's +X (a goal's facing at heading 0) turned by the heading, in glTF axes.
        h = np.radians(goal.heading_deg)
        facing = _quat_matrix(np.asarray(node.rotation)) @ [1.0, 0, 0]
        assert np.allclose(facing, np.array([np.cos(h), np.sin(h), 0.0]) @ TO_GLTF, atol=1e-6)
    line = doc.meshes[doc.nodes[_node(doc, "planned_path")].mesh].primitives[0]
    assert line.mode == gl.LINE_STRIP
    pts = _accessor(doc, blob, line.attributes.POSITION)
    assert np.allclose(pts[-1], np.array([2, 0.5, 0.3 + 0.02]) @ TO_GLTF, atol=1e-6)  # lifted 2 cm
    # Upright: the scene's vertices are the stage's (metres, Z up) in glTF's axes, the treads
    # rising along +Y.
    scene = doc.nodes[_node(doc, "scene")]
    got = np.concatenate([_accessor(doc, blob, doc.meshes[doc.nodes[c].mesh].primitives[0].attributes.POSITION)
                          for c in scene.children])
    internal = np.concatenate([m.points for m in data.meshes])
    assert np.allclose(got, internal @ TO_GLTF, atol=1e-5)
    assert np.allclose(got[:, 1], internal[:, 2], atol=1e-5) and np.ptp(got[:, 1]) > 0.5


def test_scene_nodes_carry_their_usd_path_and_class(glb):
    path, _ = glb
    doc = gl.GLTF2().load(str(path))
    scene = doc.nodes[_node(doc, "scene")]
    assert scene.children
    for c in scene.children:
        extras = doc.nodes[c].extras
        assert extras["usdPath"].startswith("/")
        assert doc.nodes[c].name == (extras["semanticClass"] or extras["usdPath"].rsplit("/", 1)[-1])


@pytest.fixture(scope="module")
def rig_shot(shot, tmp_path_factory):
    """The shot retargeted onto a Mixamo-named A-pose rig built in code (Y up, centimetres, 20 %
    longer legs: ``fixtures_rigs``), which the retargeted shot references in metres, Z up."""
    from fixtures_rigs import mixamo_rig

    from scenic_usd.retarget import retarget

    folder = tmp_path_factory.mktemp("rig")
    out = folder / "shot_rig.usda"
    retarget(shot, mixamo_rig(folder / "mixamo.usda"), out)
    return out


def test_a_retargeted_rig_exports_with_its_own_joints_and_units(rig_shot, tmp_path):
    """The visible character is the rig (the SMPL proxy is hidden): its joints, named as the rig
    names them, through the rig's centimetre, Y-up transform, within 1 mm of UsdSkel's."""
    from scenic_usd.export.gltf import export_gltf

    export_gltf(rig_shot, tmp_path / "rig.glb")
    doc = gl.GLTF2().load(str(tmp_path / "rig.glb"))
    blob = doc.binary_blob()
    joints = doc.skins[0].joints
    names = [doc.nodes[j].name for j in joints]
    assert len(joints) != 22 and all(n.startswith("mixamorig_") for n in names)
    assert doc.nodes[doc.asset.extras["followNode"]].name == "mixamorig_Hips"
    for sample in (0, 1):
        track = _usd_track(rig_shot, sample)
        for i in (0, track.num_frames - 1):
            world = world_matrices(doc, blob, sample, (track.frames[i] - doc.asset.extras["startFrame"]) / 30.0)
            got = np.array([world[j][:3, 3] for j in joints])
            assert np.abs(got - track.joints[i] @ TO_GLTF).max() < 1e-3, (sample, i)


def test_one_sample_and_the_json_form(shot, tmp_path):
    from scenic_usd.export.gltf import export_gltf

    r = export_gltf(shot, tmp_path / "take.gltf", sample=1)
    doc = gl.GLTF2().load(str(tmp_path / "take.gltf"))
    assert [a.name for a in doc.animations] == ["sample_001"] == r.samples
    assert doc.buffers[0].uri.startswith("data:application/octet-stream;base64,")
    assert json.loads((tmp_path / "take.gltf").read_text())["asset"]["version"] == "2.0"


def test_bad_input_gets_one_line_and_writes_nothing(shot, tmp_path, cli):
    def run(*args):
        return cli("export", *args)

    cases = [
        (SAMPLES / "stairs.usda", tmp_path / "a.glb", [], "no generated motion"),
        (shot, tmp_path / "b.glb", ["--sample", "7"], "no motion sample 7"),
        (shot, tmp_path / "c.obj", [], "must end in .glb or .gltf"),
        (tmp_path / "missing.usda", tmp_path / "d.glb", [], "missing.usda"),
    ]
    for src, out, extra, words in cases:
        res = run(src, "-o", out, *extra)
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
        assert len(lines) == 1 and words in lines[0], res.output
        assert "Traceback" not in res.output
        assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left
    ok = run(shot, "-o", tmp_path / "ok.glb")
    assert ok.exit_code == 0 and (tmp_path / "ok.glb").exists(), ok.output


# ---------------------------------------------------------------------- the Khronos validator


@pytest.fixture(scope="module")
def validator():
    """node and the npm package gltf-validator (pinned), installed once into a user cache;
    skipped where node is absent or the npm registry cannot be reached."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node / npm not installed: the Khronos glTF validator runs on node")
    cache = Path(os.environ.get("SCENIC_NODE_CACHE", Path.home() / ".cache" / "scenic-usd" / "node"))
    package = cache / "node_modules" / "gltf-validator" / "package.json"
    if not package.exists() or json.loads(package.read_text())["version"] != VALIDATOR_VERSION:
        cache.mkdir(parents=True, exist_ok=True)
        done = subprocess.run([npm, "install", "--no-save", "--no-audit", "--no-fund", "--prefix", str(cache),
                               f"gltf-validator@{VALIDATOR_VERSION}"], capture_output=True, text=True, timeout=300)
        if done.returncode != 0 or not package.exists():
            pytest.skip(f"could not install gltf-validator from npm: {done.stderr.strip()[-200:]}")

    def validate(path: Path) -> dict:
        env = dict(os.environ, NODE_PATH=str(cache / "node_modules"))
        done = subprocess.run([node, str(TOOLS / "validate_gltf.js"), str(path)], capture_output=True, text=True,
                              env=env, timeout=120, check=True)
        return json.loads(done.stdout)

    return validate


def test_the_khronos_validator_finds_no_error_or_warning(glb, shot, tmp_path, validator):
    from scenic_usd.export.gltf import export_gltf

    export_gltf(shot, tmp_path / "take.gltf", sample=0)
    for path in (glb[0], tmp_path / "take.gltf"):
        report = validator(path)
        issues = report["issues"]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
        assert report["info"]["hasSkins"] and report["info"]["animationCount"] >= 1
