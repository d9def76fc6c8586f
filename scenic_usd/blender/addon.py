"""scenic-usd for Blender: a virtual SMPL human walks to goals in your scene.

The 3D viewport's sidebar (N) gets a "scenic-usd" tab: choose the collection that is the
environment, add goals (Empty objects at the 3D cursor: their X axis is the facing) and the
character start, set samples, seed, sampler and steps, and press Generate. It runs
``scenic_usd.generate`` in a worker thread (progress in the status bar, Esc cancels) and brings
the motion back as an armature with the skinned body and one action per sample. "Save USD
shot" writes the goals and the shot as USD next to the .blend (usdview, Omniverse).

This file is the whole add-on as Blender loads it (``scenic-usd blender install`` puts it in
the add-on folder as ``scenic_usd_blender/__init__.py``). It imports only ``bpy`` at load time,
so Blender lists it even where scenic-usd is not importable from Blender's Python; the panel
then says so. The work itself lives in the installed package (``scenic_usd.blender``).
"""

bl_info = {
    "name": "scenic-usd",
    "author": "scenic-usd developers",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "View3D > Sidebar > scenic-usd",
    "description": "Scene-aware, text-controlled human motion (SCENIC): goals as empties, generate, "
                   "one action per sample, save as USD",
    "category": "Animation",
}

import importlib.util  # noqa: E402
import json  # noqa: E402

import bpy  # noqa: E402
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,  # noqa: E402
                       StringProperty)

MISSING_LINE = "scenic-usd is not importable from Blender's Python: see the README, section Blender"
GOALS_COLLECTION = "scenic-usd goals"
_JOB = None  # the generation running now (one at a time)
_MISSING = None  # cached: None not checked yet, "" available, else why not


def missing() -> str:
    """"" when scenic-usd is importable from this Python, else the panel's one line."""
    global _MISSING
    if _MISSING is None:
        try:
            ok = importlib.util.find_spec("scenic_usd") is not None
        except (ImportError, ValueError):
            ok = False
        _MISSING = "" if ok else MISSING_LINE
    return _MISSING


# ---------------------------------------------------------------------- properties
#
# No property here has a Python callback (a pointer's poll, an update, an items function):
# Blender as a Python module (bpy 4.2, what the tests run) crashes at exit once one was
# registered. The pointers therefore accept any object and ``scene.snapshot`` refuses the wrong
# kind by name; the sample to play is chosen with an operator.


class ScenicGoalProps(bpy.types.PropertyGroup):
    """A goal on an Empty object: its world position and its X axis' heading about Z are the goal's."""

    is_goal: BoolProperty(name="Goal", description="This empty is a scenic-usd goal", default=False)
    order: IntProperty(name="Order", description="Visiting order (the panel's list)", default=0, min=0)
    text: StringProperty(name="Text", description="The motion on the way to this goal, in words",
                         default="a person walks forward")
    tolerance: FloatProperty(name="Tolerance (m)", description="How close counts as reached, in metres",
                             default=0.3, min=0.01, max=5.0, precision=2)
    max_step: FloatProperty(name="Max step (m)", description="The highest step the planned path to this goal "
                            "may take, in metres (0.25: stairs yes, boxes no)", default=0.25, min=0.01, max=2.0,
                            precision=2)
    action: EnumProperty(name="Action", items=[
        ("WALK", "Walk", "Walk to the goal"),
        ("SIT", "Sit", "Sit down on the target object"),
        ("LIE", "Lie", "Lie down on the target object"),
    ], default="WALK")
    target: PointerProperty(name="Target", type=bpy.types.Object,
                            description="The object to sit or lie on (a mesh of the environment)")


class ScenicSettings(bpy.types.PropertyGroup):
    environment: PointerProperty(name="Environment", type=bpy.types.Collection,
                                 description="The collection whose meshes are the scene the character walks in")
    start: PointerProperty(name="Start", type=bpy.types.Object,
                           description="An empty where the character starts (its X axis: the facing); "
                                       "none: the middle of the environment")
    samples: IntProperty(name="Samples", description="Motions to generate (one action each)", default=1, min=1,
                         max=16)
    seed: IntProperty(name="Seed", description="The first sample's seed (the others continue it)", default=0,
                      min=0)
    sampler: EnumProperty(name="Sampler", items=[
        ("DDPM", "DDPM", "Every step of the model's schedule (the command line's default)"),
        ("DDIM", "DDIM", "Fewer steps, faster"),
    ], default="DDPM")
    steps: IntProperty(name="Steps", description="DDIM denoising steps", default=20, min=1, max=100)
    max_segments: IntProperty(name="Max segments", description="At most this many 30-frame segments",
                              default=40, min=1, max=400)
    character: PointerProperty(name="Character", type=bpy.types.Object,
                               description="The armature the last generation made")
    sample: IntProperty(name="Sample", description="The sample the armature plays (Play sample sets it)",
                        default=0, min=0)


# ---------------------------------------------------------------------- helpers


def goal_objects(scene) -> list:
    found = [o for o in scene.objects if o.type == "EMPTY" and o.scenic_goal.is_goal]
    return sorted(found, key=lambda o: (o.scenic_goal.order, o.name))


def _renumber(scene) -> None:
    for i, o in enumerate(goal_objects(scene)):
        o.scenic_goal.order = i


def _unit_scale(scene) -> float:
    u = scene.unit_settings
    return 1.0 if u.system == "NONE" or u.scale_length <= 0 else float(u.scale_length)


def _empty_at_cursor(context, name: str, collection_name: str):
    scene = context.scene
    coll = bpy.data.collections.get(collection_name)
    if coll is None:
        coll = bpy.data.collections.new(collection_name)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    obj = bpy.data.objects.new(name, None)
    obj.empty_display_type = "ARROWS"
    obj.empty_display_size = 0.3 / _unit_scale(scene)
    obj.location = scene.cursor.location
    obj.rotation_euler = (0.0, 0.0, scene.cursor.rotation_euler.z)
    obj.show_name = True
    coll.objects.link(obj)
    for o in context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


def interactive(context) -> bool:
    """Whether an event loop will drive a modal operator (not ``blender -b`` nor bpy as a module)."""
    return not bpy.app.background and context.window is not None


def _redraw(context) -> None:
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type == "VIEW_3D":
            area.tag_redraw()


# ---------------------------------------------------------------------- operators


class SCENIC_OT_add_goal(bpy.types.Operator):
    """Add a goal: an empty at the 3D cursor, last in the list (its X axis is the facing)"""

    bl_idname = "scenic.add_goal"
    bl_label = "Add goal"
    bl_options = {"REGISTER", "UNDO"}

    text: StringProperty(name="Text", default="a person walks forward")

    def execute(self, context):
        goals = goal_objects(context.scene)
        obj = _empty_at_cursor(context, "Goal", GOALS_COLLECTION)
        g = obj.scenic_goal
        g.is_goal, g.text = True, self.text
        g.order = (goals[-1].scenic_goal.order + 1) if goals else 0
        _renumber(context.scene)
        return {"FINISHED"}


class SCENIC_OT_add_start(bpy.types.Operator):
    """Make the character start an empty at the 3D cursor (its X axis is the facing)"""

    bl_idname = "scenic.add_start"
    bl_label = "Add start"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = context.scene.scenic
        if s.start is not None:  # move the one there is
            s.start.location = context.scene.cursor.location
            return {"FINISHED"}
        s.start = _empty_at_cursor(context, "Start", GOALS_COLLECTION)
        return {"FINISHED"}


class SCENIC_OT_goal_move(bpy.types.Operator):
    """Move this goal earlier or later in the visiting order"""

    bl_idname = "scenic.goal_move"
    bl_label = "Move goal"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    name: StringProperty()
    direction: EnumProperty(items=[("UP", "Up", ""), ("DOWN", "Down", "")])

    def execute(self, context):
        goals = goal_objects(context.scene)
        names = [o.name for o in goals]
        if self.name not in names:
            return {"CANCELLED"}
        i = names.index(self.name)
        j = i - 1 if self.direction == "UP" else i + 1
        if 0 <= j < len(goals):
            goals[i], goals[j] = goals[j], goals[i]
        for k, o in enumerate(goals):
            o.scenic_goal.order = k
        return {"FINISHED"}


class SCENIC_OT_goal_remove(bpy.types.Operator):
    """Delete this goal's empty"""

    bl_idname = "scenic.goal_remove"
    bl_label = "Remove goal"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    name: StringProperty()

    def execute(self, context):
        obj = bpy.data.objects.get(self.name)
        if obj is not None and obj.scenic_goal.is_goal:
            bpy.data.objects.remove(obj, do_unlink=True)
        _renumber(context.scene)
        return {"FINISHED"}


class SCENIC_OT_goal_select(bpy.types.Operator):
    """Select this goal's empty"""

    bl_idname = "scenic.goal_select"
    bl_label = "Select goal"
    bl_options = {"REGISTER", "INTERNAL"}

    name: StringProperty()

    def execute(self, context):
        obj = context.scene.objects.get(self.name)
        if obj is None:
            return {"CANCELLED"}
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        return {"FINISHED"}


class SCENIC_OT_play_sample(bpy.types.Operator):
    """Play this motion sample: its action becomes the armature's active action"""

    bl_idname = "scenic.play_sample"
    bl_label = "Play sample"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Sample", default=0, min=0)

    @classmethod
    def poll(cls, context):
        return not missing() and context.scene.scenic.character is not None

    def execute(self, context):
        from scenic_usd.blender.shot import set_sample

        s = context.scene.scenic
        n = len(s.character.get("scenic_usd_actions", []))
        if not n or self.index >= n:
            self.report({"ERROR"}, f"no sample {self.index}: the character has {n}")
            return {"CANCELLED"}
        s.sample = self.index
        set_sample(s.character, self.index)
        return {"FINISHED"}


class SCENIC_OT_generate(bpy.types.Operator):
    """Generate motion over the goals: in the background (progress in the status bar, Esc cancels); the result
    is an armature with one action per sample. Nothing in the file changes until it has succeeded"""

    bl_idname = "scenic.generate"
    bl_label = "Generate"
    bl_options = {"REGISTER", "UNDO"}

    cancel_after: IntProperty(name="Cancel after", default=0, min=0, options={"HIDDEN", "SKIP_SAVE"},
                              description="Cancel as Esc does after this many progress events (scripts, tests)")

    _timer = None

    @classmethod
    def poll(cls, context):
        return not missing() and _JOB is None

    def _fail(self, context, line: str):
        context.window_manager.scenic_error = line
        context.window_manager.scenic_status = ""
        self.report({"ERROR"}, line)
        return {"CANCELLED"}

    def _prepare(self, context):
        try:
            from scenic_usd.blender.job import GenerateJob
            from scenic_usd.blender.scene import snapshot
            from scenic_usd.errors import InputError
        except ImportError as e:  # found, but a dependency is missing from Blender's Python
            self._fail(context, f"scenic-usd cannot be imported from Blender's Python ({e})")
            return None

        wm = context.window_manager
        wm.scenic_error, wm.scenic_status = "", "reading the scene"
        try:
            return GenerateJob(snapshot(context), cancel_after=self.cancel_after)
        except InputError as e:
            self._fail(context, str(e).splitlines()[0])
            return None

    def execute(self, context):
        global _JOB
        job = self._prepare(context)
        if job is None:
            return {"CANCELLED"}
        _JOB = job
        try:
            job.run()
        finally:
            _JOB = None
        return self._finish(context, job)

    def invoke(self, context, event):
        global _JOB
        if not interactive(context):  # background mode (blender -b, bpy): no event loop, run to completion
            return self.execute(context)
        job = self._prepare(context)
        if job is None:
            return {"CANCELLED"}
        _JOB = job
        job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        self._show(context, job)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        global _JOB
        job = _JOB
        if job is None:
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
            self._show(context, job)
            return {"RUNNING_MODAL"}
        if event.type == "TIMER":
            if job.done:
                _JOB = None
                context.window_manager.event_timer_remove(self._timer)
                self._timer = None
                return self._finish(context, job)
            self._show(context, job)
        return {"PASS_THROUGH"}

    def _show(self, context, job) -> None:
        line = f"scenic-usd: {job.status}"
        context.window_manager.scenic_status = job.status
        if context.workspace is not None:
            context.workspace.status_text_set(f"{line}   (Esc: cancel)" if not job.cancelling else line)
        _redraw(context)

    def _finish(self, context, job):
        wm = context.window_manager
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        _redraw(context)
        if job.cancelled:
            wm.scenic_status = "cancelled: nothing was changed"
            self.report({"WARNING"}, "scenic-usd: generation cancelled, nothing was changed")
            return {"CANCELLED"}
        if job.error:
            return self._fail(context, job.error)
        from scenic_usd.blender.job import discard
        from scenic_usd.blender.shot import import_shot

        try:
            import_shot(context, job.result)
        except Exception as e:  # noqa: BLE001 - one line for the panel; the file is as it was
            import traceback

            traceback.print_exc()
            discard(job.result.folder)
            return self._fail(context, f"import failed: {str(e).strip().splitlines()[0] if str(e).strip() else e!r}")
        gen = job.result.generated
        frames = max(len(smp.root_pos) for smp in gen.samples)
        reached = sum(all(smp.reached) for smp in gen.samples)
        wm.scenic_status = (f"{len(gen.samples)} sample(s), {frames} frames; {reached} of {len(gen.samples)} "
                            f"reached every goal")
        self.report({"INFO"}, f"scenic-usd: {wm.scenic_status}")
        _redraw(context)
        return {"FINISHED"}


class SCENIC_OT_save_usd(bpy.types.Operator):
    """Save the goals and the generated shot as USD next to the .blend (<name>_scene.usda, <name>_shot.usda):
    it opens in usdview or Omniverse"""

    bl_idname = "scenic.save_usd"
    bl_label = "Save USD shot"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return not missing() and _JOB is None

    def execute(self, context):
        from scenic_usd.blender.shot import save_usd
        from scenic_usd.errors import InputError

        wm = context.window_manager
        try:
            scene_path, shot_path = save_usd(context)
        except InputError as e:
            wm.scenic_error = str(e).splitlines()[0]
            self.report({"ERROR"}, wm.scenic_error)
            return {"CANCELLED"}
        wm.scenic_error = ""
        if shot_path is None:
            wm.scenic_status = f"saved the goals as {scene_path.name} (no shot generated in this session)"
        else:
            wm.scenic_status = f"saved {shot_path.name} (sublayers {scene_path.name})"
        self.report({"INFO"}, f"scenic-usd: {wm.scenic_status}")
        return {"FINISHED"}


# ---------------------------------------------------------------------- the panel


class VIEW3D_PT_scenic_usd(bpy.types.Panel):
    bl_label = "scenic-usd"
    bl_idname = "VIEW3D_PT_scenic_usd"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "scenic-usd"

    def draw(self, context):
        layout = self.layout
        why = missing()
        if why:
            layout.label(text=why, icon="ERROR")
            return
        scene, wm = context.scene, context.window_manager
        s = scene.scenic
        layout.prop(s, "environment")
        row = layout.row(align=True)
        row.prop(s, "start")
        row.operator(SCENIC_OT_add_start.bl_idname, text="", icon="EMPTY_ARROWS")

        box = layout.box()
        head = box.row()
        head.label(text="Goals", icon="EMPTY_ARROWS")
        head.operator(SCENIC_OT_add_goal.bl_idname, icon="ADD")
        goals = goal_objects(scene)
        if not goals:
            box.label(text="Place the 3D cursor, then Add goal")
        for i, obj in enumerate(goals):
            g = obj.scenic_goal
            item = box.box()
            row = item.row(align=True)
            op = row.operator(SCENIC_OT_goal_select.bl_idname, text=f"{i + 1}. {obj.name}", emboss=False,
                              icon="RESTRICT_SELECT_OFF" if obj.select_get() else "DOT")
            op.name = obj.name
            for direction, icon in (("UP", "TRIA_UP"), ("DOWN", "TRIA_DOWN")):
                op = row.operator(SCENIC_OT_goal_move.bl_idname, text="", icon=icon)
                op.name, op.direction = obj.name, direction
            row.operator(SCENIC_OT_goal_remove.bl_idname, text="", icon="X").name = obj.name
            item.prop(g, "text", text="")
            row = item.row(align=True)
            row.prop(obj, "rotation_euler", index=2, text="Heading")
            row.prop(g, "tolerance", text="Tol.")
            row = item.row(align=True)
            row.prop(g, "action", expand=True)
            if g.action != "WALK":
                item.prop(g, "target")
            item.prop(g, "max_step")

        col = layout.column(align=True)
        col.prop(s, "samples")
        col.prop(s, "seed")
        col.row(align=True).prop(s, "sampler", expand=True)
        sub = col.row(align=True)
        sub.enabled = s.sampler == "DDIM"
        sub.prop(s, "steps")
        col.prop(s, "max_segments")

        if _JOB is not None:
            layout.label(text=f"Generating: {_JOB.status}", icon="SORTTIME")
            layout.label(text="Esc: cancel")
        else:
            layout.operator(SCENIC_OT_generate.bl_idname, icon="ARMATURE_DATA")
        if wm.scenic_error:
            row = layout.row()
            row.alert = True
            row.label(text=wm.scenic_error, icon="ERROR")
        elif wm.scenic_status and _JOB is None:
            layout.label(text=wm.scenic_status, icon="INFO")

        arm = s.character
        if arm is not None and arm.name in scene.objects:
            box = layout.box()
            n = len(arm.get("scenic_usd_actions", []))
            box.label(text=f"{arm.name}: {n} sample(s)", icon="ARMATURE_DATA")
            if n > 1:
                row = box.row(align=True)
                row.label(text="Sample")
                for k in range(n):
                    row.operator(SCENIC_OT_play_sample.bl_idname, text=str(k), depress=k == s.sample).index = k
            try:
                reached = json.loads(arm.get("scenic_usd_reached", "[]"))[min(s.sample, n - 1)]
                box.label(text=f"goals reached: {sum(reached)} of {len(reached)}")
            except (ValueError, IndexError, TypeError):
                pass
        layout.operator(SCENIC_OT_save_usd.bl_idname, icon="EXPORT")


# ---------------------------------------------------------------------- registration

_CLASSES = (ScenicGoalProps, ScenicSettings, SCENIC_OT_add_goal, SCENIC_OT_add_start, SCENIC_OT_goal_move,
            SCENIC_OT_goal_remove, SCENIC_OT_goal_select, SCENIC_OT_play_sample, SCENIC_OT_generate,
            SCENIC_OT_save_usd,
            VIEW3D_PT_scenic_usd)


def register():
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.scenic_goal = PointerProperty(type=ScenicGoalProps)
    bpy.types.Scene.scenic = PointerProperty(type=ScenicSettings)
    # runtime only (not saved in the .blend): what the panel says about the last run
    bpy.types.WindowManager.scenic_status = StringProperty(name="scenic-usd status")
    bpy.types.WindowManager.scenic_error = StringProperty(name="scenic-usd error")


def unregister():
    for name in ("scenic_status", "scenic_error"):
        delattr(bpy.types.WindowManager, name)
    del bpy.types.Scene.scenic
    del bpy.types.Object.scenic_goal
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
