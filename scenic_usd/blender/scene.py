"""The Blender scene as what scenic-usd reads: the environment collection as the converters'
``SceneData``, the goal empties as ``Goal`` values, the start empty as a ``CharacterStart``.

The environment goes through the converters' contract, not through Blender's USD exporter: each
mesh object of the collection (and its child collections), with its modifiers applied (the
evaluated depsgraph), becomes one ``MeshPart`` in world space; the shared writer
(``stage.scene_writer.write_scene_stage``) then authors the contract stage (the surface field
baked, goals and start added) exactly as ``scenic-usd convert`` does for a mesh file. Blender's
world is Z up like the contract, so points need no rotation; one Blender unit is
``unit_settings.scale_length`` metres (1 with the unit system None), recorded as
``meters_per_unit`` and undone by the writer. Goals and the start are converted the same way.

Everything here runs on Blender's main thread and only *reads* ``bpy`` data: the returned
``Snapshot`` holds plain numpy arrays and values, so the rest (``job.py``) can run in a thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from scenic_usd.converters.base import MeshPart, SceneData
from scenic_usd.errors import InputError
from scenic_usd.generate import GenerateOptions
from scenic_usd.goal import Goal
from scenic_usd.stage.character import CharacterStart
from scenic_usd.stage.contract import CHARACTER, GOALS
from scenic_usd.stage.prims import child_name
from scenic_usd.stage.scene_writer import GEOMETRY

ACTIONS = {"WALK": "", "SIT": "sit", "LIE": "lie"}
MESH_LIKE = {"MESH", "CURVE", "SURFACE", "META", "FONT"}  # objects with an evaluated mesh


@dataclass
class Snapshot:
    """Everything one generation needs, read from Blender (no ``bpy`` objects)."""

    scene: SceneData  # the environment, goals in ``scene.goals``
    start: CharacterStart | None  # None: the writer's default start (the middle of the scene)
    options: GenerateOptions
    names: dict[str, str] = field(default_factory=dict)  # stage prim path -> Blender object name
    meters_per_unit: float = 1.0
    stem: str = "untitled"  # the .blend's name without .blend


def meters_per_unit(scene) -> float:
    """Metres per Blender unit: ``unit_settings.scale_length`` (the unit system None: 1)."""
    units = scene.unit_settings
    if units.system == "NONE":
        return 1.0
    s = float(f"{units.scale_length:.7g}")  # a float32: 0.01, not 0.009999999776
    return s if math.isfinite(s) and s > 0 else 1.0


def heading_deg(obj) -> float:
    """The facing of an empty: its world X axis about +Z, degrees counter-clockwise from +X."""
    m = obj.matrix_world
    return math.degrees(math.atan2(m[1][0], m[0][0]))


def world_position(obj, mpu: float) -> tuple[float, float, float]:
    t = obj.matrix_world.translation
    return (float(t[0]) * mpu, float(t[1]) * mpu, float(t[2]) * mpu)


def goal_objects(scene) -> list:
    """The goal empties of ``scene`` in visiting order (``scenic_goal.order``, then name)."""
    found = [o for o in scene.objects if o.type == "EMPTY" and o.scenic_goal.is_goal]
    return sorted(found, key=lambda o: (o.scenic_goal.order, o.name))


def environment_objects(collection) -> list:
    """The mesh-like objects of the collection and its children, by name (a stable order)."""
    objs = {o.name: o for o in collection.all_objects if o.type in MESH_LIKE and not o.get("scenic_usd_shot")}
    return [objs[k] for k in sorted(objs)]


def mesh_part(obj, depsgraph, name: str) -> MeshPart | None:
    """One object's evaluated mesh in world space (Blender units) as a ``MeshPart``; None when
    it has no faces. A mirroring transform reverses each face so it keeps facing outwards."""
    ev = obj.evaluated_get(depsgraph)
    try:
        me = ev.to_mesh()
    except RuntimeError:
        return None
    try:
        nv, nf, nl = len(me.vertices), len(me.polygons), len(me.loops)
        if nv == 0 or nf == 0:
            return None
        co = np.empty(nv * 3, np.float64)
        me.vertices.foreach_get("co", co)
        counts = np.empty(nf, np.int32)
        starts = np.empty(nf, np.int32)
        me.polygons.foreach_get("loop_total", counts)
        me.polygons.foreach_get("loop_start", starts)
        loops = np.empty(nl, np.int32)
        me.loops.foreach_get("vertex_index", loops)
        m = np.array(ev.matrix_world, dtype=np.float64)
        color = _object_color(obj)
    finally:
        ev.to_mesh_clear()
    points = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    offsets = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)  # 0..n-1 in its face
    if np.linalg.det(m[:3, :3]) < 0:
        offsets = np.repeat(counts, counts) - 1 - offsets
    indices = loops[np.repeat(starts, counts) + offsets]
    return MeshPart(name=name, points=points, face_counts=counts, face_indices=indices.astype(np.int32),
                    colors=None if color is None else np.tile(np.asarray(color, np.float32), (nv, 1)))


def _object_color(obj):
    """The viewport colour of the object's first material, else None (the writer's grey)."""
    for slot in obj.material_slots:
        if slot.material is not None:
            return tuple(float(c) for c in slot.material.diffuse_color[:3])
    return None


def snapshot(context, settings=None) -> Snapshot:
    """Read the environment, goals, start and generation options of ``context.scene``
    (its ``scenic`` settings). Refuses, naming the Blender object, what generation cannot use."""
    scene = context.scene
    s = settings or scene.scenic
    mpu = meters_per_unit(scene)
    env = s.environment
    if env is None:
        raise InputError("Environment", "choose the collection that is the environment")
    context.view_layer.update()  # matrix_world of objects moved since the last redraw
    depsgraph = context.evaluated_depsgraph_get()
    blend = Path(bpy.data.filepath) if bpy.data.filepath else None
    stem = blend.stem if blend else "untitled"
    data = SceneData(dataset="blender", format="blend", source_file=f"{blend.name if blend else 'untitled.blend'}"
                     f":{env.name}", meters_per_unit=mpu, up=(0.0, 0.0, 1.0))
    names: dict[str, str] = {}
    used: set[str] = set()
    prim_of: dict[str, str] = {}  # Blender object name -> mesh prim path
    for obj in environment_objects(env):
        part = mesh_part(obj, depsgraph, child_name(obj.name, "mesh", used=used))
        if part is None:
            continue
        data.meshes.append(part)
        path = str(GEOMETRY.AppendChild(part.name))
        names[path] = obj.name
        prim_of[obj.name] = path
    if not data.meshes:
        raise InputError(env.name, "the environment collection holds no mesh with faces")
    goals = goal_objects(scene)
    if not goals:
        raise InputError("Goals", "add a goal (Add goal puts an empty at the 3D cursor)")
    for i, obj in enumerate(goals):
        g = obj.scenic_goal
        action = ACTIONS[g.action]
        target = ""
        if action:
            if g.target is None:
                raise InputError(obj.name, f"a {action} goal needs a target object")
            if g.target.name not in prim_of:
                raise InputError(obj.name, f"its target {g.target.name} is not a mesh of the environment {env.name}")
            target = prim_of[g.target.name]
        path = str(GOALS.AppendChild(f"Goal_{i:03d}"))  # where stage.goals.add_goal puts the i-th goal
        names[path] = obj.name
        try:
            data.goals.append(Goal(world_position(obj, mpu), heading_deg(obj), g.text, action=action,
                                   tolerance_m=g.tolerance, target=target, max_step_m=g.max_step, name=obj.name))
        except InputError as e:
            raise InputError(obj.name, e.problem) from None
    start = None
    if s.start is not None:
        start = CharacterStart(world_position(s.start, mpu), heading_deg(s.start), seed=int(s.seed))
        names[str(CHARACTER)] = s.start.name
    else:
        names[str(CHARACTER)] = "character start"
    options = GenerateOptions(samples=int(s.samples), seed=int(s.seed), sampler=s.sampler.lower(),
                              steps=int(s.steps) if s.sampler == "DDIM" else None,
                              max_segments=int(s.max_segments))
    options.check()
    return Snapshot(data, start, options, names, mpu, stem)


def write_stage(context, path, settings=None) -> Path:
    """The scene stage generation reads (environment, goals, start), written to ``path``."""
    from scenic_usd.blender.job import write_scene

    return write_scene(snapshot(context, settings), Path(path))
