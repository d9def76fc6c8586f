"""The Blender add-on, driven headless through ``bpy`` (Blender as a Python module).

Runs where ``bpy`` is importable (a venv with the bpy wheel; see the README's Blender section)
and is skipped elsewhere. The add-on is installed the way users install it
(``scenic_usd.blender.install.install`` into a temporary add-on folder) and enabled with
``addon_utils``; each test starts from Blender's factory settings.

The scene: an 8 m floor, a 1 m box, a staircase of three 15 cm steps (one block with an Array
modifier: the evaluated mesh is what counts) up to a 60 cm landing, the start empty at the
foot of the stairs and two goal empties (on the landing, then back on the floor).
"""

import atexit
import importlib.util
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from scenic_usd.blender.demo import GOAL_ON_FLOOR, GOAL_ON_LANDING, build_demo_scene
from scenic_usd.blender.install import ADDON_NAME, install

# Each test is collected and skipped (not the whole module), so that this file alone passes
# (exit status 0) where bpy is missing.
HAVE_BPY = importlib.util.find_spec("bpy") is not None
pytestmark = pytest.mark.skipif(not HAVE_BPY, reason="needs bpy (Blender as a Python module)")
if HAVE_BPY:
    bpy = pytest.importorskip("bpy")
    import addon_utils  # Blender's own module, importable once bpy is

OPTIONS = dict(sampler="ddim", steps=20, seed=0)
GOAL_IN_BOX = (0.5, -1.5, 0.0)


class _HardExit:
    """Blender as a Python module (bpy 4.2) crashes at process exit, at random, depending on what
    was imported (the bundled glTF add-on's modules are enough): a C++ static destructor of its
    space types frees Python classes after the interpreter is gone (``bpy_class_free`` ->
    ``PyGILState_Ensure`` on a null interpreter: SIGSEGV, exit status 139 after every test
    passed). Real Blender frees them on quit and is not affected. So once pytest's session has
    finished, the process ends with pytest's own status before those destructors run."""

    def pytest_sessionfinish(self, session, exitstatus):
        atexit.register(_exit_now, int(exitstatus))  # registered last: runs first


def _exit_now(status: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


@pytest.fixture(scope="session", autouse=True)
def _exit_before_blender_crashes(request):
    plugin = _HardExit()
    request.config.pluginmanager.register(plugin, "scenic-usd-bpy-hard-exit")
    yield


@pytest.fixture(scope="module")
def addon_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("addons")
    install(target=folder)
    sys.path.insert(0, str(folder))
    yield folder
    # Blender as a module crashes at exit while Python operators are still registered
    addon_utils.disable(ADDON_NAME)
    sys.path.remove(str(folder))


@pytest.fixture
def blank(addon_dir):
    """Factory settings (which unregister add-ons), then the add-on enabled again."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mod = addon_utils.enable(ADDON_NAME, default_set=True)
    assert mod is not None and hasattr(bpy.types.Scene, "scenic")
    return mod


def build_scene(second_goal=GOAL_ON_FLOOR, samples=1):
    env = build_demo_scene(second_goal)
    s = bpy.context.scene.scenic
    s.sampler, s.steps, s.seed, s.samples = "DDIM", OPTIONS["steps"], OPTIONS["seed"], samples
    return env


def objects_state():
    """What must not change when a generation fails or is cancelled."""
    bpy.context.view_layer.update()
    return {
        "objects": sorted((o.name, o.type, tuple(round(v, 6) for v in o.matrix_world.translation))
                          for o in bpy.data.objects),
        "actions": sorted(a.name for a in bpy.data.actions),
        "meshes": sorted(m.name for m in bpy.data.meshes),
        "collections": sorted(c.name for c in bpy.data.collections),
        "fps": bpy.context.scene.render.fps,
        "range": (bpy.context.scene.frame_start, bpy.context.scene.frame_end),
    }


def bone_heads(arm, names, frame):
    bpy.context.scene.frame_set(frame)
    ev = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return np.array([list(ev.matrix_world @ ev.pose.bones[n].head) for n in names])


def temp_results():
    return set(Path(tempfile.gettempdir()).glob("scenic-usd-blender-*"))


def reference_motion(shot, sample):
    from scenic_usd.preview.scene import open_with_sample, read_motion
    from scenic_usd.stage.contract import StageFrame

    stage, _, _ = open_with_sample(shot, sample)
    return read_motion(stage, StageFrame.of(stage))


def test_generate_headless_matches_generate(blank, tmp_path):
    import scenic_usd
    from scenic_usd.blender.scene import write_stage
    from scenic_usd.generate import GenerateOptions

    build_scene(samples=2)
    scene = bpy.context.scene
    before = {o.name for o in bpy.data.objects}
    t0 = time.monotonic()
    assert bpy.ops.scenic.generate("EXEC_DEFAULT") == {"FINISHED"}
    took = time.monotonic() - t0
    s = scene.scenic
    arm = s.character
    assert arm is not None and arm.type == "ARMATURE"
    # only the armature and its body came in: the importer's copy of the scene, goals and path went
    assert {o.name for o in bpy.data.objects} == before | {arm.name, "ScenicBody"}
    body = bpy.data.objects["ScenicBody"]
    assert body.parent == arm and any(m.type == "ARMATURE" and m.object == arm for m in body.modifiers)
    assert len(arm.data.bones) == 22
    assert scene.render.fps == 30 and scene.render.fps_base == 1.0

    # the same stage through scenic_usd.generate, same seed and options
    ref_stage = write_stage(bpy.context, tmp_path / "ref_scene.usda")
    ref = scenic_usd.generate(ref_stage, GenerateOptions(samples=2, **OPTIONS), output=tmp_path / "ref_shot.usda")
    reached = json.loads(arm["scenic_usd_reached"])
    assert reached == [list(smp.reached) for smp in ref.samples]
    assert all(all(r) for r in reached), reached  # every goal reached, as generate reports it

    actions = [bpy.data.actions[n] for n in arm["scenic_usd_actions"]]
    assert len(actions) == 2  # one per sample
    frames = max(len(smp.root_pos) for smp in ref.samples)
    assert (scene.frame_start, scene.frame_end) == (0, frames - 1)
    worst = 0.0
    for k, action in enumerate(actions):
        motion = reference_motion(tmp_path / "ref_shot.usda", k)
        assert tuple(action.frame_range) == (0.0, float(frames - 1))  # covers the generated frames
        assert bpy.ops.scenic.play_sample(index=k) == {"FINISHED"}
        assert arm.animation_data.action == action
        for f in (0, frames // 2, frames - 1):
            heads = bone_heads(arm, motion.joint_names, f)
            err = np.linalg.norm(heads - motion.joints[list(motion.frames).index(f)], axis=1).max()
            worst = max(worst, float(err))
            assert err < 0.01, (k, f, err)
    print(f"\ngenerate in Blender: {took:.1f} s, {frames} frames; worst bone head offset {worst * 1000:.3f} mm")

    # Save USD shot: next to the .blend, opens on its own (usdview, Omniverse)
    blend = tmp_path / "shot_test.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    assert bpy.ops.scenic.save_usd() == {"FINISHED"}
    shot = tmp_path / "shot_test_shot.usda"
    assert shot.exists() and (tmp_path / "shot_test_scene.usda").exists()
    assert (tmp_path / "shot_test_shot.motion").is_dir()
    from scenic_usd.stage.contract import open_stage
    from scenic_usd.stage.goals import read_goals

    goals = read_goals(open_stage(shot))
    assert [g.text for g in goals] == ["walk upstairs", "a person walks forward"]
    assert np.allclose(goals[0].position, GOAL_ON_LANDING, atol=1e-5)
    saved = reference_motion(shot, 1)
    assert np.allclose(saved.joints, reference_motion(tmp_path / "ref_shot.usda", 1).joints, atol=1e-4)

    # a later generation that fails or is cancelled leaves this result as it was
    scene.objects["Goal.001"].location = GOAL_IN_BOX
    state = objects_state()
    with pytest.raises(RuntimeError, match="Goal.001"):
        bpy.ops.scenic.generate("EXEC_DEFAULT")
    assert objects_state() == state
    assert s.character == arm and arm.animation_data.action == actions[1]


def test_failing_generation_changes_nothing(blank):
    build_scene(second_goal=GOAL_IN_BOX)
    state, temps = objects_state(), temp_results()
    with pytest.raises(RuntimeError, match="Goal.001"):
        bpy.ops.scenic.generate("EXEC_DEFAULT")
    assert objects_state() == state
    assert temp_results() == temps
    line = bpy.context.window_manager.scenic_error
    assert line.startswith("Goal.001: ") and "\n" not in line  # the goal named as the Blender empty
    assert bpy.context.scene.scenic.character is None
    # invoked (a button, a script's INVOKE_DEFAULT) without an event loop: the same, synchronously
    with pytest.raises(RuntimeError, match="Goal.001"):
        bpy.ops.scenic.generate("INVOKE_DEFAULT")
    assert objects_state() == state


def test_cancel_changes_nothing(blank):
    build_scene()
    state, temps = objects_state(), temp_results()
    # Esc, as the modal operator passes it on: cancel from the progress callback
    assert bpy.ops.scenic.generate("EXEC_DEFAULT", cancel_after=2) == {"CANCELLED"}
    assert objects_state() == state
    assert temp_results() == temps
    assert "cancelled" in bpy.context.window_manager.scenic_status
    assert bpy.context.scene.scenic.character is None


def test_worker_thread_cancel(blank):
    """The modal path's worker thread: started, cancelled from the main thread, cleaned up."""
    from scenic_usd.blender.job import GenerateJob
    from scenic_usd.blender.scene import snapshot

    build_scene()
    state, temps = objects_state(), temp_results()
    job = GenerateJob(snapshot(bpy.context))
    job.start()
    deadline = time.monotonic() + 120
    while job.events < 1 and not job.done and time.monotonic() < deadline:
        time.sleep(0.05)
    assert job.events >= 1, job.error
    job.cancel()
    assert job.wait(120)
    assert job.cancelled and job.result is None and job.error is None
    assert objects_state() == state
    assert temp_results() == temps


def test_snapshot_units_headings_and_refusals(blank):
    from scenic_usd.blender.scene import snapshot
    from scenic_usd.errors import InputError

    build_scene()
    scene = bpy.context.scene
    goal = scene.objects["Goal"]
    goal.rotation_euler.z = math.radians(90.0)
    snap = snapshot(bpy.context)
    assert [g.text for g in snap.scene.goals] == ["walk upstairs", "a person walks forward"]
    assert snap.scene.goals[0].heading_deg == pytest.approx(90.0)
    assert snap.scene.goals[0].position == pytest.approx(GOAL_ON_LANDING)
    assert snap.start.position == pytest.approx((-1.5, 1.5, 0.0))
    stairs = next(m for m in snap.scene.meshes if m.name == "Stairs")
    assert stairs.points[:, 2].max() == pytest.approx(0.45)  # the Array modifier's three steps
    # order: move the second goal up
    assert bpy.ops.scenic.goal_move(name="Goal.001", direction="UP") == {"FINISHED"}
    assert [g.text for g in snapshot(bpy.context).scene.goals][0] == "a person walks forward"
    # a centimetre scene: one unit is 1 cm
    scene.unit_settings.scale_length = 0.01
    goal.location = (200.0, 150.0, 60.0)
    snap = snapshot(bpy.context)
    assert snap.meters_per_unit == 0.01
    assert snap.scene.goals[1].position == pytest.approx(GOAL_ON_LANDING)
    scene.unit_settings.scale_length = 1.0
    # a sit goal without a target, then with one outside the environment
    g = goal.scenic_goal
    g.action = "SIT"
    with pytest.raises(InputError, match="needs a target"):
        snapshot(bpy.context)
    g.target = scene.scenic.start
    with pytest.raises(InputError, match="not a mesh of the environment"):
        snapshot(bpy.context)
    scene.scenic.environment = None
    with pytest.raises(InputError, match="Environment"):
        snapshot(bpy.context)


def test_panel_line_without_scenic_usd(blank, monkeypatch):
    mod = blank
    monkeypatch.setattr(mod, "_MISSING", None)
    monkeypatch.setattr(mod.importlib.util, "find_spec", lambda name, *a: None)
    assert mod.missing() == mod.MISSING_LINE and "\n" not in mod.MISSING_LINE
    assert not bpy.ops.scenic.generate.poll()
    monkeypatch.setattr(mod, "_MISSING", None)
    monkeypatch.undo()
    assert mod.missing() == ""


class _Recorder:
    def __init__(self):
        self.texts = []
        self.timers = []
        self.handlers = []
        self.scenic_status = ""
        self.scenic_error = ""

    def status_text_set(self, text):
        self.texts.append(text)

    def event_timer_add(self, step, window=None):
        self.timers.append(step)
        return "timer"

    def event_timer_remove(self, timer):
        self.timers.remove(0.2)

    def modal_handler_add(self, op):
        self.handlers.append(op)


class _Context:
    """bpy.context with a window, a window manager and a workspace that record what the modal
    operator does with them (background mode has no window or event loop)."""

    def __init__(self, rec):
        self.window, self.window_manager, self.workspace, self.screen = object(), rec, rec, None

    def __getattr__(self, name):
        return getattr(bpy.context, name)


class _Event:
    def __init__(self, type, value="NOTHING"):
        self.type, self.value = type, value


def test_modal_operator_escape(blank, monkeypatch):
    """The interactive path, driven by hand: invoke starts the worker thread and a timer; timer
    events show the progress in the status bar; Esc cancels; nothing in the file changes."""
    import types

    mod = blank
    cls = mod.SCENIC_OT_generate
    monkeypatch.setattr(mod, "interactive", lambda context: True)
    build_scene()
    state, temps = objects_state(), temp_results()
    rec = _Recorder()
    ctx = _Context(rec)
    op = types.SimpleNamespace(cancel_after=0, _timer=None, reports=[])
    op.report = lambda kind, text: op.reports.append((kind, text))
    for name in ("_prepare", "_fail", "_show", "_finish", "execute"):
        setattr(op, name, types.MethodType(getattr(cls, name), op))
    assert cls.invoke(op, ctx, _Event("NONE")) == {"RUNNING_MODAL"}
    assert rec.handlers == [op] and rec.timers and mod._JOB is not None
    assert not cls.poll(bpy.context)  # one generation at a time
    deadline = time.monotonic() + 120
    while mod._JOB.events < 1 and time.monotonic() < deadline:
        assert cls.modal(op, ctx, _Event("TIMER")) == {"PASS_THROUGH"}
        time.sleep(0.05)
    assert any(t and "scenic-usd: " in t and "Esc" in t for t in rec.texts), rec.texts
    assert cls.modal(op, ctx, _Event("ESC", "PRESS")) == {"RUNNING_MODAL"}
    result = {"PASS_THROUGH"}
    while result == {"PASS_THROUGH"} and time.monotonic() < deadline:
        time.sleep(0.05)
        result = cls.modal(op, ctx, _Event("TIMER"))
    assert result == {"CANCELLED"}
    assert mod._JOB is None and not rec.timers and rec.texts[-1] is None  # status bar given back
    assert op.reports and op.reports[-1][0] == {"WARNING"}
    assert objects_state() == state
    assert temp_results() == temps


class _Layout:
    """Stands in for a UILayout: checks each prop and operator the panel draws exists."""

    def __init__(self, log):
        self.log = log
        self.alert = self.enabled = True

    def _child(self, *a, **k):
        return _Layout(self.log)

    row = column = box = _child

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text))

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, (data, name)
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        category, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, category), name)
        getattr(bpy.ops, category).__getattr__(name).get_rna_type()  # registered
        self.log.append(("operator", idname))
        return type("OpProps", (), {})()


def test_panel_draws(blank, monkeypatch):
    mod = blank
    panel = mod.VIEW3D_PT_scenic_usd

    def draw():
        log = []
        panel.draw(type("P", (), {"layout": _Layout(log)})(), bpy.context)
        return log

    log = draw()
    assert ("operator", "scenic.add_goal") in log and ("prop", "environment") in log
    build_scene()
    goal = bpy.context.scene.objects["Goal"]
    goal.scenic_goal.action, goal.scenic_goal.target = "SIT", bpy.data.objects["Box"]
    log = draw()
    assert [e for e in log if e == ("prop", "text")] == [("prop", "text")] * 2  # one per goal
    assert ("prop", "target") in log and ("operator", "scenic.generate") in log
    # a generated character with two samples: sample buttons and the goals reached
    arm = bpy.data.objects.new("ScenicCharacter", bpy.data.armatures.new("a"))
    bpy.context.scene.collection.objects.link(arm)
    arm["scenic_usd_actions"] = ["x", "y"]
    arm["scenic_usd_reached"] = json.dumps([[True, True], [True, False]])
    bpy.context.scene.scenic.character = arm
    log = draw()
    assert log.count(("operator", "scenic.play_sample")) == 2
    assert ("label", "goals reached: 2 of 2") in log
    bpy.context.window_manager.scenic_error = "Goal.001: inside the box"
    assert ("label", "Goal.001: inside the box") in draw()
    # without scenic-usd: one line, nothing else
    monkeypatch.setattr(mod, "_MISSING", mod.MISSING_LINE)
    assert draw() == [("label", mod.MISSING_LINE)]
