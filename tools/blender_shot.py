"""docs/blender_shot.png: the scene of tests/test_blender.py generated in Blender with the
add-on (DDPM, seed 0), rendered headless with Workbench at 1280 x 720.

Run with the bpy venv (README, Blender): python tools/blender_shot.py docs/blender_shot.png
"""
import os
import sys
import tempfile
import time

import bpy  # first: Blender's own modules (addon_utils) are importable once bpy is

import addon_utils  # noqa: E402
from mathutils import Vector


out = os.path.abspath(sys.argv[1])
from scenic_usd.blender.demo import build_demo_scene
from scenic_usd.blender.install import install
addons = tempfile.mkdtemp(prefix="scenic-usd-addons-")
install(target=addons)
sys.path.insert(0, addons)
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("scenic_usd_blender", default_set=True)

scene = bpy.context.scene
build_demo_scene()  # floor, 1 m box, stairs to a landing, start, two goals
s = scene.scenic
s.sampler, s.seed = "DDPM", 0  # the command line's default sampler
t = time.time()
assert bpy.ops.scenic.generate("EXEC_DEFAULT") == {"FINISHED"}
print(f"generated in {time.time() - t:.0f} s")
arm = s.character
body = next(c for c in arm.children if c.type == "MESH")

def material(name, rgb, alpha=1.0):
    m = bpy.data.materials.new(name)
    m.diffuse_color = (*rgb, alpha)
    return m

colours = {"Floor": (0.82, 0.82, 0.80), "Box": (0.85, 0.55, 0.30), "Stairs": (0.62, 0.68, 0.76),
           "Landing": (0.62, 0.68, 0.76)}
for name, rgb in colours.items():
    o = bpy.data.objects[name]
    o.data.materials.clear()
    o.data.materials.append(material(name, rgb))
body.data.materials.clear()
body.data.materials.append(material("body", (0.10, 0.30, 0.90)))

# ghosts of the body along the motion, the goals as orange cones (render only)
frames = scene.frame_end - scene.frame_start + 1
ghost_mat = material("ghost", (0.78, 0.82, 0.90))
dg = bpy.context.evaluated_depsgraph_get()
for f in [int(scene.frame_start + q * (frames - 1)) for q in (0.0, 0.18, 0.62, 0.8, 1.0)]:
    scene.frame_set(f)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = body.evaluated_get(dg)
    me = bpy.data.meshes.new_from_object(ev, depsgraph=dg)
    g = bpy.data.objects.new(f"ghost_{f}", me)
    g.matrix_world = body.matrix_world
    me.materials.clear(); me.materials.append(ghost_mat)
    scene.collection.objects.link(g)
cone_mat = material("goal", (1.0, 0.5, 0.05))
for goal in [o for o in scene.objects if o.type == "EMPTY" and o.scenic_goal.is_goal]:
    bpy.ops.mesh.primitive_cone_add(radius1=0.12, depth=0.3, location=goal.location + Vector((0, 0, 0.15)))
    c = bpy.context.active_object
    c.data.materials.append(cone_mat)
scene.frame_set(int(scene.frame_start + (frames - 1) * 0.4))

cam_data = bpy.data.cameras.new("cam")
cam_data.lens = 32
cam = bpy.data.objects.new("cam", cam_data)
scene.collection.objects.link(cam)
cam.location = (-6.4, -4.6, 4.4)
direction = Vector((0.5, 0.2, 0.3)) - cam.location
cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
scene.camera = cam
world = bpy.data.worlds.new("w"); world.color = (0.93, 0.94, 0.96); scene.world = world
scene.render.engine = "BLENDER_WORKBENCH"
sh = scene.display.shading
sh.light, sh.color_type = "STUDIO", "MATERIAL"
sh.show_shadows, sh.show_cavity = True, True
scene.display.shading.shadow_intensity = 0.4
scene.render.resolution_x, scene.render.resolution_y = 1280, 720
scene.render.film_transparent = False
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
addon_utils.disable("scenic_usd_blender")
print("wrote", out)
os._exit(0)  # bpy as a module can crash in its exit destructors (see tests/test_blender.py)
