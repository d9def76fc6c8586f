"""The add-on's demo scene, built through its own operators (needs ``bpy``): an 8 m floor, a
1 m box, three 15 cm steps (one block with an Array modifier: the evaluated mesh is what
counts) up to a 60 cm landing, the start empty at the foot of the stairs and two goal empties,
on the landing and back on the floor. ``tests/test_blender.py`` runs on it and
``tools/blender_shot.py`` renders it for the README."""

from __future__ import annotations

START = (-1.5, 1.5, 0.0)
GOAL_ON_LANDING = (2.0, 1.5, 0.6)
GOAL_ON_FLOOR = (-0.5, -1.0, 0.0)


def _box(name, lo, hi, coll):
    import bpy

    bpy.ops.mesh.primitive_cube_add(size=1.0)
    obj = bpy.context.active_object
    obj.name = name
    obj.location = [(a + b) / 2 for a, b in zip(lo, hi)]
    obj.scale = [b - a for a, b in zip(lo, hi)]
    for c in list(obj.users_collection):
        c.objects.unlink(obj)
    coll.objects.link(obj)
    return obj


def build_demo_scene(second_goal=GOAL_ON_FLOOR):
    """The scene above in the current (empty) Blender scene, the add-on enabled; returns the
    environment collection. ``second_goal``: where the second goal empty goes."""
    import bpy

    scene = bpy.context.scene
    env = bpy.data.collections.new("Environment")
    scene.collection.children.link(env)
    bpy.ops.mesh.primitive_plane_add(size=8.0)
    floor = bpy.context.active_object
    floor.name = "Floor"
    for c in list(floor.users_collection):
        c.objects.unlink(floor)
    env.objects.link(floor)
    _box("Box", (0.0, -2.0, 0.0), (1.0, -1.0, 1.0), env)
    step = _box("Stairs", (0.5, 0.9, 0.0), (0.8, 2.1, 0.15), env)
    array = step.modifiers.new("steps", "ARRAY")
    array.count = 3
    array.relative_offset_displace = (1.0, 0.0, 1.0)
    _box("Landing", (1.4, 0.9, 0.0), (2.6, 2.1, 0.6), env)
    scene.scenic.environment = env
    scene.cursor.location = START
    assert bpy.ops.scenic.add_start() == {"FINISHED"}
    scene.cursor.location = GOAL_ON_LANDING
    bpy.ops.scenic.add_goal(text="walk upstairs")
    scene.cursor.location = second_goal
    bpy.ops.scenic.add_goal(text="a person walks forward")
    return env
