"""``scenic-usd view``: one self-contained HTML page (the shot as GLB, three.js, the viewer) that
plays a shot offline.

The page's contents and the atomic write are checked on a tiny hand-made GLB (pygltflib, the
exporter's contract in miniature: a 2-joint skin, a box scene, one goal, a planned path, two
animations) and on the demo shot (``samples/stairs.usda`` plus two synthetic walks). With
Debian's ``chromium`` on PATH the page is loaded headless from file:// (WebGL on SwiftShader,
over the DevTools pipe: ``export.headless.HeadlessPage``): no console errors, the hash pins the
frame, sample and camera, and the character moves between two screenshots. 480 x 320 pixels
keep the whole file to several seconds.
"""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from conftest import SAMPLES

W, H = 480, 320
HAS_CHROMIUM = bool(__import__("shutil").which("chromium"))
needs_chromium = pytest.mark.skipif(not HAS_CHROMIUM, reason="Debian's chromium is not installed")


# ---------------------------------------------------------------------- a tiny GLB


def tiny_glb(frames: int = 31, fps: float = 30.0) -> bytes:
    """The exporter's contract in miniature: an 8 x 4 m slab with a step, goal_00 at (3, 0, 0)
    turned 45 degrees, a planned path, a box body skinned to pelvis and spine, and two
    animations walking the pelvis from x = -3 to 3 (sample_001 half a metre aside)."""
    import pygltflib as g

    blob, views, accessors = bytearray(), [], []

    def add(arr, target=None, kind=None, minmax=False):
        arr = np.ascontiguousarray(arr)
        blob.extend(b"\0" * (-len(blob) % 4))
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=arr.nbytes, target=target))
        blob.extend(arr.tobytes())
        ctype = {np.float32: g.FLOAT, np.uint16: g.UNSIGNED_SHORT, np.uint8: g.UNSIGNED_BYTE}[arr.dtype.type]
        width = 1 if arr.ndim == 1 else arr.shape[1]
        acc = g.Accessor(bufferView=len(views) - 1, componentType=ctype, count=len(arr),
                         type=kind or {1: g.SCALAR, 3: g.VEC3, 4: g.VEC4}[width])
        if minmax:
            flat = arr.reshape(len(arr), -1)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    def box(lo, hi):
        corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float32)
        pts = np.float32(lo) + corners * (np.float32(hi) - np.float32(lo))
        quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
        return pts, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.uint16).reshape(-1)

    def material(rgb):
        return g.Material(pbrMetallicRoughness=g.PbrMetallicRoughness(baseColorFactor=[*rgb, 1.0], metallicFactor=0.0))

    slab, slab_i = box((-4, -0.1, -2), (4, 0, 2))
    step, step_i = box((0.5, 0, -1), (1.5, 0.3, 1))
    scene_mesh = g.Mesh(name="floor", primitives=[g.Primitive(
        attributes=g.Attributes(POSITION=add(np.vstack([slab, step]), g.ARRAY_BUFFER, minmax=True)),
        indices=add(np.concatenate([slab_i, step_i + 8]).astype(np.uint16), g.ELEMENT_ARRAY_BUFFER), material=0)])
    path = np.array([[-3, 0.02, 0], [0, 0.32, 0.5], [3, 0.02, 0]], np.float32)
    path_mesh = g.Mesh(name="planned_path", primitives=[g.Primitive(
        attributes=g.Attributes(POSITION=add(path, g.ARRAY_BUFFER, minmax=True)), mode=g.LINE_STRIP, material=1)])
    body, body_i = box((-3.2, 0.0, -0.15), (-2.8, 1.7, 0.15))  # bind pose, in the world
    joints = np.zeros((8, 4), np.uint8)
    joints[:, 0] = body[:, 1] > 1.0  # the top on the spine, the rest on the pelvis
    weights = np.zeros((8, 4), np.float32)
    weights[:, 0] = 1.0
    body_mesh = g.Mesh(name="body", primitives=[g.Primitive(attributes=g.Attributes(
        POSITION=add(body, g.ARRAY_BUFFER, minmax=True), JOINTS_0=add(joints, g.ARRAY_BUFFER),
        WEIGHTS_0=add(weights, g.ARRAY_BUFFER)), indices=add(body_i, g.ELEMENT_ARRAY_BUFFER), material=2)])
    ibm = np.stack([np.eye(4, dtype=np.float32)] * 2)  # column-major: translation is the last column
    ibm[0, 3, :3] = [3.0, -0.9, 0.0]  # pelvis bound at (-3, 0.9, 0)
    ibm[1, 3, :3] = [3.0, -1.0, 0.0]  # spine 0.1 above it
    skin = g.Skin(joints=[6, 7], skeleton=5, inverseBindMatrices=add(ibm.reshape(2, 16), kind=g.MAT4))

    times = add((np.arange(frames) / fps).astype(np.float32), minmax=True)
    animations = []
    for k, dz in enumerate((0.0, 0.5)):
        x = np.linspace(-3, 3, frames)
        trans = np.column_stack([x, 0.9 + 0.05 * np.sin(3 * x), np.full(frames, dz)]).astype(np.float32)
        a = 0.3 * np.sin(np.linspace(0, 4 * np.pi, frames))
        rot = np.column_stack([0 * a, 0 * a, np.sin(a / 2), np.cos(a / 2)]).astype(np.float32)
        half = frames // 2
        animations.append(g.Animation(
            name=f"sample_{k:03d}",
            samplers=[g.AnimationSampler(input=times, output=add(trans)),
                      g.AnimationSampler(input=times, output=add(rot))],
            channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=6, path="translation")),
                      g.AnimationChannel(sampler=1, target=g.AnimationChannelTarget(node=7, path="rotation"))],
            extras={"fps": fps, "startFrame": 0, "endFrame": frames - 1,
                    "texts": [{"text": "walk forward", "startFrame": 0, "endFrame": half},
                              {"text": "hop over the step", "startFrame": half + 1, "endFrame": frames - 1}]}))
    nodes = [
        g.Node(name="scene", children=[1]),
        g.Node(name="floor", mesh=0, extras={"usdPath": "/World/Scene/floor", "semanticClass": "floor"}),
        g.Node(name="goals", children=[3]),
        g.Node(name="goal_00", translation=[3.0, 0.0, 0.0], rotation=[0.0, 0.3826834, 0.0, 0.9238795],
               extras={"index": 0, "name": "goal_00", "text": "walk over the step", "action": "walk",
                       "toleranceM": 0.3, "headingDeg": 45.0}),
        g.Node(name="planned_path", mesh=1),
        g.Node(name="character", children=[6]),
        g.Node(name="pelvis", translation=[-3.0, 0.9, 0.0], children=[7]),
        g.Node(name="spine", translation=[0.0, 0.1, 0.0]),
        g.Node(name="body", mesh=2, skin=0),
    ]
    doc = g.GLTF2(
        asset=g.Asset(version="2.0", generator="scenic-usd", extras={
            "generator": "scenic-usd", "fps": fps, "startFrame": 0, "endFrame": frames - 1, "followNode": 6,
            "samples": ["sample_000", "sample_001"]}),
        scene=0, scenes=[g.Scene(nodes=[0, 2, 4, 5, 8])], nodes=nodes, meshes=[scene_mesh, path_mesh, body_mesh],
        materials=[material((0.8, 0.8, 0.75)), material((1.0, 0.55, 0.0)), material((0.35, 0.55, 0.85))],
        skins=[skin], animations=animations, accessors=accessors, bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))])
    doc.set_binary_blob(bytes(blob))
    return b"".join(doc.save_to_bytes())


# ---------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def shot(demo_shot):
    return demo_shot


@pytest.fixture(scope="module")
def shot_page(shot):
    from scenic_usd.export.viewer import view

    return view(shot, shot.parent / "stairs_shot.html").path


@pytest.fixture(scope="module")
def tiny_page(tmp_path_factory):
    from scenic_usd.export.viewer import write_viewer

    return write_viewer(tiny_glb(), tmp_path_factory.mktemp("tiny") / "tiny.html")


@pytest.fixture
def run(cli):
    """``scenic-usd view ...`` in-process, through the real command group."""
    return lambda *args: cli("view", *args)


@pytest.fixture(scope="module")
def browser():
    from scenic_usd.export.headless import HeadlessPage

    with HeadlessPage((W, H)) as page:
        yield page


def _embedded_glb(page_html: str) -> bytes:
    m = re.search(r'<script id="shot-glb" type="application/octet-stream">([A-Za-z0-9+/=]*)</script>', page_html)
    assert m, "no embedded GLB"
    return base64.b64decode(m.group(1))


def _no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if p.name.startswith(".")]


def _three_names_used() -> set[str]:
    from scenic_usd.export.viewer import WEB

    code = re.sub(r"//.*", "", (WEB / "viewer.js").read_text(encoding="utf-8"))
    return set(re.findall(r"\bTHREE\.([A-Za-z_$][\w$]*)", code))


# ---------------------------------------------------------------------- the file


def test_page_is_one_self_contained_file(shot_page, shot):
    from scenic_usd.export.gltf import build_gltf
    from scenic_usd.export.viewer import BUNDLE, WEB

    text = shot_page.read_text(encoding="utf-8")
    # Exactly three inline scripts (the GLB, three.js, the viewer module), nothing loaded.
    tags = re.findall(r"<script\b[^>]*>", text)
    assert tags == ['<script id="shot-glb" type="application/octet-stream">', "<script>", '<script type="module">']
    assert len(re.findall(r"</script", text, re.I)) == 3
    assert not re.search(r"<(link|img|iframe|object|embed)\b", text, re.I)
    assert "{{" not in text.replace(BUNDLE.read_text(encoding="utf-8"), "")  # every placeholder filled
    # No fetches over a network: the only URLs are XML namespace names inside three.js.
    urls = set(re.findall(r"https?://[^\s\"'`)<>]*", text))
    assert urls <= {"http://www.w3.org/1999/xhtml", "http://www.w3.org/2000/svg"}, urls
    viewer_js = (WEB / "viewer.js").read_text(encoding="utf-8")
    assert not re.search(r"\bfetch\(|\bimport\s*\(|^\s*import\b", viewer_js, re.M)
    # The shot is inside, byte for byte what the exporter makes.
    glb, result = build_gltf(shot, ".glb")
    assert _embedded_glb(text) == glb and result.samples == ["sample_000", "sample_001"]
    assert "<title>stairs_shot</title>" in text


def test_vendored_three_is_pinned_licensed_and_complete():
    """three.js is vendored by tools/vendor_web.sh: pinned, its licence beside it, the bundle's
    hash recorded, and it exports every THREE.<name> the viewer uses (it is tree-shaken to
    those)."""
    from scenic_usd.export.viewer import BUNDLE, VERSIONS, three_version

    assert three_version() == "0.187.0"
    assert "MIT" in (BUNDLE.parent / "LICENSE.three.txt").read_text(encoding="utf-8")
    versions = VERSIONS.read_text(encoding="utf-8")
    assert "integrity sha512-" in versions and "esbuild@" in versions
    assert f"bundle sha256 {hashlib.sha256(BUNDLE.read_bytes()).hexdigest()}" in versions, \
        "the bundle changed without tools/vendor_web.sh"
    exported = set(re.search(r"^THREE exports [^:]*: (.*)$", versions, re.M).group(1).split(", "))
    missing = _three_names_used() - exported
    assert not missing, f"viewer.js uses THREE.{sorted(missing)} the bundle lacks: re-run tools/vendor_web.sh"
    assert 400_000 < BUNDLE.stat().st_size < 900_000
    assert BUNDLE.read_text(encoding="utf-8").rstrip().endswith("*/")  # three's licence comment kept


def test_write_viewer_is_atomic_and_escapes(tmp_path):
    from scenic_usd.errors import InputError
    from scenic_usd.export.viewer import _inline_script, render_viewer, write_viewer

    glb = tiny_glb()
    out = write_viewer(glb, tmp_path / "page.html", title="</title><b>{{GLB_BASE64}}")
    text = out.read_text(encoding="utf-8")
    assert _embedded_glb(text) == glb and _no_temp_files(tmp_path)
    # The title is text, and placeholders are filled once (the title's braces stay as they are).
    assert "<title>&lt;/title&gt;&lt;b&gt;{{GLB_BASE64}}</title>" in text
    # Inline JavaScript cannot end its <script> element early.
    assert "</script" not in _inline_script("const s = '</script><!-- x';").lower()
    # Not a GLB: nothing written, an existing page untouched.
    before = out.read_bytes()
    with pytest.raises(InputError, match="not a binary glTF"):
        write_viewer(b"{}", out)
    with pytest.raises(InputError, match="not a binary glTF"):
        render_viewer(b"\x00" * 12)
    assert out.read_bytes() == before and _no_temp_files(tmp_path)
    glb_file = tmp_path / "tiny.glb"
    glb_file.write_bytes(glb)
    assert _embedded_glb(write_viewer(glb_file, tmp_path / "from_file.html").read_text(encoding="utf-8")) == glb


# ---------------------------------------------------------------------- the command


def test_cli_writes_the_page(run, shot, tmp_path):
    out = tmp_path / "page.html"
    r = run(shot, "-o", out, "--sample", 1)
    assert r.exit_code == 0, r.output
    assert r.output.startswith(f"wrote {out}: ") and "1 animation(s)" in r.output
    import pygltflib

    doc = pygltflib.GLTF2.load_from_bytes(_embedded_glb(out.read_text(encoding="utf-8")))
    assert [a.name for a in doc.animations] == ["sample_001"]
    assert _no_temp_files(tmp_path)
    help_text = run("--help").output
    assert "Example:" in help_text and "scenic-usd view shot.usda -o shot.html --open" in help_text


def test_open_shows_the_written_page_in_the_browser(run, shot, tmp_path, monkeypatch):
    opened = []
    monkeypatch.setattr("webbrowser.open", lambda url, *a, **k: opened.append(url))
    out = tmp_path / "page.html"
    r = run(shot, "-o", out, "--open")
    assert r.exit_code == 0, r.output
    assert opened == [out.resolve().as_uri()]


@pytest.mark.parametrize("case", ["no motion", "missing", "suffix", "sample"])
def test_cli_bad_input_is_one_line_and_writes_nothing(run, shot, tmp_path, case):
    out = tmp_path / "page.html"
    args = {"no motion": [SAMPLES / "stairs.usda", "-o", out], "missing": [tmp_path / "nope.usda", "-o", out],
            "suffix": [shot, "-o", tmp_path / "page.txt"], "sample": [shot, "-o", out, "--sample", 7]}[case]
    r = run(*args)
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    expected = {"no motion": "no generated motion", "missing": "no such file", "suffix": ".html",
                "sample": "sample_007"}[case]
    assert expected in lines[0]
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- in a browser


def _region(img: np.ndarray, xy, r: int = 28) -> np.ndarray:
    x, y = int(round(xy[0])), int(round(xy[1]))
    return img[max(0, y - r): y + r, max(0, x - r): x + r].astype(int)


def _assert_not_blank(img: np.ndarray):
    assert img.shape == (H, W, 3)
    assert img.std() > 15, "image looks blank"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, "too few distinct colours"


@needs_chromium
def test_page_plays_the_shot_offline_in_headless_chromium(browser, shot_page):
    url = shot_page.resolve().as_uri()
    ms = browser.load(url + "#frame=0&paused=1&camera=orbit")
    assert 0 < ms < 60_000
    s0 = browser.evaluate("window.viewerState")
    assert s0["frame"] == 0 and s0["startFrame"] == 0 and s0["endFrame"] == 23 and not s0["playing"]
    assert s0["sample"] == "sample_000" and s0["camera"] == "orbit"
    assert s0["prompt"] == "a person walks forward"
    assert browser.evaluate("document.getElementById('prompt').textContent") == s0["prompt"]
    assert browser.evaluate("document.getElementById('sample').options.length") == 2
    assert browser.evaluate("document.getElementById('goal-list').children.length") == 2
    img0 = browser.screenshot()
    _assert_not_blank(img0)

    browser.load(url + "#frame=20&paused=1&camera=orbit")
    s1 = browser.evaluate("window.viewerState")
    assert s1["frame"] == 20 and browser.evaluate("document.getElementById('frame').value") == "20"
    img1 = browser.screenshot()
    _assert_not_blank(img1)
    # The orbit camera stands still: the character walked on screen (from the left to the
    # right, the walk goes +X), and the pixels where it stood and where it stands now changed.
    assert s1["followPx"][0] - s0["followPx"][0] > 80, (s0["followPx"], s1["followPx"])
    for xy in (s0["followPx"], s1["followPx"]):
        assert 0 <= xy[0] < W and 0 <= xy[1] < H
        diff = np.abs(_region(img0, xy) - _region(img1, xy)).sum(-1)
        assert (diff > 60).mean() > 0.05, xy
    assert browser.errors == [], browser.errors
    # Offline: the browser asked for nothing but the page itself (and blank pages between loads).
    assert {u.split("#")[0] for u in browser.requests} <= {"about:blank", url}, browser.requests


@needs_chromium
def test_hash_picks_sample_frame_and_camera_and_playback_runs(browser, shot_page):
    url = shot_page.resolve().as_uri()
    browser.load(url + "#frame=5&paused=1")  # follow, the default: the pelvis is in the middle
    s = browser.evaluate("window.viewerState")
    assert s["camera"] == "follow" and s["frame"] == 5
    assert s["followPx"] == pytest.approx([W / 2, H / 2], abs=2)
    browser.evaluate("location.hash = 'frame=12&sample=1&paused=1'")  # followed after load
    browser.wait_for("window.viewerState.sample === 'sample_001' && window.viewerState.frame === 12", 10)
    assert browser.evaluate("document.getElementById('sample').value") == "1"
    browser.evaluate("location.hash = 'frame=0&paused=0&speed=2'")
    browser.wait_for("window.viewerState.playing && window.viewerState.frame >= 3", 20)
    assert browser.evaluate("window.viewerState.speed") == 2
    browser.evaluate("document.getElementById('play').click()")
    browser.settle()
    assert browser.evaluate("window.viewerState.playing") is False
    assert browser.evaluate("document.getElementById('play').textContent") == "Play"
    assert browser.errors == [], browser.errors


@needs_chromium
def test_goals_and_planned_path_are_drawn(browser, tiny_page):
    """The tiny GLB's goal (orange marker and label) and planned path (an orange tube over the
    step): orange pixels appear on screen, and the prompt switches at the texts' frame."""
    url = tiny_page.resolve().as_uri()
    browser.load(url + "#frame=0&paused=1&camera=orbit")
    img = browser.screenshot().astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 200) & (g > 80) & (g < 190) & (b < 90)
    assert orange.sum() > 300, orange.sum()
    assert browser.evaluate("window.viewerState.prompt") == "walk forward"
    browser.load(url + "#frame=20&paused=1&sample=sample_001")
    s = browser.evaluate("window.viewerState")
    assert s["prompt"] == "hop over the step" and s["sample"] == "sample_001"
    assert browser.evaluate("document.getElementById('goal-list').textContent") == "walk over the step"
    assert browser.errors == [], browser.errors
