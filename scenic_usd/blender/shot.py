"""A generated shot into the Blender scene, and the shot saved as USD next to the .blend.

Import: the shot's glTF (``export.gltf``) through Blender's bundled importer
(``bpy.ops.import_scene.gltf``), which converts glTF's Y up back to Blender's Z up, makes the
SMPL skeleton an armature with the skinned body under it and every animation an action
(``sample_000``, ... one per motion sample). Options:

- ``bone_heuristic="TEMPERANCE"``: each bone points at its child joint (a knee bone runs down
  the shin), what animators expect; the importer bakes the axis change into the actions, so
  the posed joints are glTF's own: bone heads are the joints UsdSkel writes (the tests compare
  them to 1 cm; they agree to about 1 µm with any of the heuristics).
- ``disable_bone_shape=True``: no icosphere custom shape.

The importer also brings the shot's copy of the scene, the goal nodes and the planned path;
those objects and the data blocks only they use are removed again, so only the armature and
its body stay, in their own collection. The importer's NLA tracks (one per animation) are
removed too: each sample stays an action (with a fake user, so a saved .blend keeps it) and
the one chosen in the panel is the armature's active action. The importer reads times with
the scene's frame rate, so the scene is set to the shot's (30 fps) first; the frame range
becomes the shot's; a scene whose unit is not the metre gets the armature scaled to it.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import bpy

from scenic_usd.errors import InputError

CHARACTER_NAME = "ScenicCharacter"
BODY_NAME = "ScenicBody"
COLLECTION_NAME = "scenic-usd character"
SHOT_TAG = "scenic_usd_shot"  # custom property on the armature: the result folder


def glb_info(path: Path) -> dict:
    """The ``asset.extras`` of a GLB (fps, startFrame, endFrame, samples)."""
    data = Path(path).read_bytes()
    magic, _, _ = struct.unpack_from("<III", data, 0)
    length, kind = struct.unpack_from("<II", data, 12)
    if magic != 0x46546C67 or kind != 0x4E4F534A:
        raise InputError(path, "not a GLB file")
    doc = json.loads(data[20:20 + length])
    return doc.get("asset", {}).get("extras", {}) or {}


def _new(kind: str, before: dict) -> list:
    return [d for d in getattr(bpy.data, kind) if d not in before[kind]]


_KINDS = ("objects", "meshes", "materials", "images", "textures", "actions", "armatures", "collections", "cameras",
          "lights", "node_groups")


def import_shot(context, result, settings=None) -> "bpy.types.Object":
    """Bring ``result`` (a ``job.JobResult``) into ``context.scene``; returns the armature.
    The previous character of the panel (and its actions) is replaced only once this worked."""
    scene = context.scene
    s = settings or scene.scenic
    info = glb_info(result.glb)
    fps = float(info.get("fps", 30.0))
    start, end = int(info.get("startFrame", 0)), int(info.get("endFrame", 0))
    samples = list(info.get("samples", []))
    _ensure_gltf_importer()
    if bpy.ops.object.mode_set.poll():
        bpy.ops.object.mode_set(mode="OBJECT")
    before = {k: set(getattr(bpy.data, k)) for k in _KINDS}
    old_fps = (scene.render.fps, scene.render.fps_base)
    layer = context.view_layer
    active_before = layer.active_layer_collection
    coll = bpy.data.collections.get(COLLECTION_NAME)
    linked = False
    try:
        if coll is None:
            coll = bpy.data.collections.new(COLLECTION_NAME)
        if coll.name not in scene.collection.children:
            scene.collection.children.link(coll)
            linked = True
        layer.active_layer_collection = _layer_collection(layer.layer_collection, coll)
        scene.render.fps, scene.render.fps_base = int(round(fps)), 1.0
        bpy.ops.import_scene.gltf(filepath=str(result.glb), bone_heuristic="TEMPERANCE", disable_bone_shape=True)
        objs = _new("objects", before)
        arms = [o for o in objs if o.type == "ARMATURE"]
        if len(arms) != 1:
            raise InputError(result.glb, f"the glTF import gave {len(arms)} armatures, expected one")
        arm = arms[0]
        bodies = [o for o in objs if o.type == "MESH" and o.parent == arm]
        keep = {arm, *bodies}
        for o in objs:
            if o not in keep:
                bpy.data.objects.remove(o, do_unlink=True)
        actions = _sample_actions(arm, samples, _new("actions", before))
    except BaseException:
        layer.active_layer_collection = active_before
        if linked and coll.name in scene.collection.children:
            scene.collection.children.unlink(coll)
        for k in _KINDS:  # nothing of a failed import stays
            for d in _new(k, before):
                getattr(bpy.data, k).remove(d)
        scene.render.fps, scene.render.fps_base = old_fps
        raise
    layer.active_layer_collection = active_before
    for k in ("meshes", "materials", "images", "textures", "node_groups"):  # what only the removed objects used
        for d in _new(k, before):
            if d.users == 0:
                getattr(bpy.data, k).remove(d)
    # replace the previous result, then take its names
    previous = s.character
    if previous is not None and previous is not arm:
        remove_character(previous)
    arm.name, arm.data.name = CHARACTER_NAME, CHARACTER_NAME
    for i, b in enumerate(bodies):
        b.name = BODY_NAME if i == 0 else f"{BODY_NAME}.{i:03d}"
    for name, act in zip(samples, actions):
        act.name = f"{CHARACTER_NAME}_{name}"
    mpu = float(result.meters_per_unit)
    if abs(mpu - 1.0) > 1e-12:  # the glTF is metres: into scene units about the world origin
        from mathutils import Matrix

        arm.matrix_world = Matrix.Scale(1.0 / mpu, 4) @ arm.matrix_world
    arm[SHOT_TAG] = str(result.folder)
    arm["scenic_usd_stem"] = result.stem
    arm["scenic_usd_actions"] = [a.name for a in actions]
    arm["scenic_usd_reached"] = json.dumps([list(map(bool, smp.reached)) for smp in result.generated.samples])
    arm["scenic_usd_seeds"] = [int(smp.seed) for smp in result.generated.samples]
    for b in bodies:
        b[SHOT_TAG] = str(result.folder)
    s.character = arm
    s.sample = 0
    set_sample(arm, 0)
    scene.frame_start, scene.frame_end = start, max(end, start)
    scene.frame_set(start)
    return arm


def _ensure_gltf_importer() -> None:
    """Blender's bundled glTF add-on, enabled for this session if the user turned it off."""
    import addon_utils

    if not addon_utils.check("io_scene_gltf2")[1]:
        if addon_utils.enable("io_scene_gltf2", default_set=False) is None:
            raise InputError("io_scene_gltf2", "Blender's glTF importer cannot be enabled: it brings the motion in")


def _layer_collection(root, coll):
    if root.collection == coll:
        return root
    for child in root.children:
        found = _layer_collection(child, coll)
        if found is not None:
            return found
    return None


def _sample_actions(arm, samples: list[str], new_actions: list) -> list:
    """The importer's actions in the shot's sample order; its NLA tracks removed."""
    by_track = {}
    ad = arm.animation_data
    if ad is not None:
        for track in list(ad.nla_tracks):
            for strip in track.strips:
                if strip.action is not None:
                    by_track[track.name] = strip.action
            ad.nla_tracks.remove(track)
    out = []
    for name in samples:
        act = by_track.get(name) or next((a for a in new_actions if a.name.startswith(name)), None)
        if act is None:
            raise InputError(name, "the glTF import made no action for this motion sample")
        act.use_fake_user = True
        out.append(act)
    return out


def set_sample(arm, index: int) -> None:
    """Make sample ``index``'s action the armature's active action."""
    names = list(arm.get("scenic_usd_actions", []))
    if not names:
        return
    act = bpy.data.actions.get(names[max(0, min(index, len(names) - 1))])
    if act is None:
        return
    if arm.animation_data is None:
        arm.animation_data_create()
    arm.animation_data.action = act


def remove_character(arm) -> None:
    """Remove a character this add-on imported: its body, its actions, its result folder."""
    from scenic_usd.blender.job import discard

    folder = arm.get(SHOT_TAG)
    for name in arm.get("scenic_usd_actions", []):
        act = bpy.data.actions.get(name)
        if act is not None:
            bpy.data.actions.remove(act)
    data = arm.data
    for child in list(arm.children):
        mesh = child.data if child.type == "MESH" else None
        bpy.data.objects.remove(child, do_unlink=True)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    bpy.data.objects.remove(arm, do_unlink=True)
    if data is not None and data.users == 0:
        bpy.data.armatures.remove(data)
    if folder:
        discard(folder)


# ---------------------------------------------------------------------- save as USD


def save_usd(context, settings=None) -> tuple[Path, Path | None]:
    """Save the goals (the scene stage) and, when one was generated this session, the shot next
    to the .blend: ``<name>_scene.usda``, ``<name>_shot.usda`` + ``<name>_shot.motion/``. The
    shot sublayers the scene stage and holds the samples as variants: it opens in usdview or
    Omniverse. Returns (scene stage, shot or None). Each file is renamed into place whole."""
    from pxr import Sdf, UsdUtils

    from scenic_usd.blender.job import SCENE_FILE, SHOT_FILE
    from scenic_usd.io.atomic import publish_dir, staging_dir, write_bytes_atomic
    from scenic_usd.stage.contract import export_layer
    from scenic_usd.stage.motion_layers import samples_folder

    s = settings or context.scene.scenic
    if not bpy.data.filepath:
        raise InputError("Save USD shot", "save the .blend first: the shot is written next to it")
    blend = Path(bpy.path.abspath(bpy.data.filepath))
    folder_out, stem = blend.parent, blend.stem
    scene_out = folder_out / f"{stem}_scene.usda"
    arm = s.character
    shot_dir = Path(arm[SHOT_TAG]) if arm is not None and arm.get(SHOT_TAG) else None
    if shot_dir is None or not (shot_dir / SHOT_FILE).exists():  # nothing generated this session: the goals
        from scenic_usd.blender.scene import write_stage

        return write_stage(context, scene_out, s), None
    shot_out = folder_out / f"{stem}_shot.usda"
    motion_in, motion_out = samples_folder(shot_dir / SHOT_FILE), samples_folder(shot_out)
    layer = Sdf.Layer.OpenAsAnonymous(str(shot_dir / SHOT_FILE))

    def moved(path: str) -> str:
        p = path.replace("\\", "/")
        if p == SCENE_FILE:
            return scene_out.name
        if p.startswith(motion_in.name + "/"):
            return motion_out.name + p[len(motion_in.name):]
        return path

    UsdUtils.ModifyAssetPaths(layer, moved)
    write_bytes_atomic(scene_out, (shot_dir / SCENE_FILE).read_bytes())
    # the samples as generate publishes them: one folder per run, named by its content, copied
    # in beside any earlier ones; the shot layer's rename is the commit point; then the runs
    # no shot refers to any more go
    motion_out.mkdir(parents=True, exist_ok=True)
    runs = [d for d in motion_in.iterdir() if d.is_dir()]
    created = []
    try:
        for run in runs:
            staging = staging_dir(motion_out)
            try:
                shutil.copytree(run, staging, dirs_exist_ok=True)
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
            if publish_dir(staging, motion_out / run.name):
                created.append(motion_out / run.name)
        export_layer(layer, shot_out)
    except BaseException:
        for d in created:
            shutil.rmtree(d, ignore_errors=True)
        raise
    keep = {r.name for r in runs}
    for d in motion_out.iterdir():
        if d.is_dir() and d.name not in keep:
            shutil.rmtree(d, ignore_errors=True)
    return scene_out, shot_out
