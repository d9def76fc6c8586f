"""scenic-usd inside Blender: the add-on and what it runs.

- ``addon.py``: the Blender add-on itself (``bl_info``, the sidebar panel, the goal empties, the
  Generate and Save USD shot operators). It is one self-contained module that imports only
  ``bpy`` at load time, so Blender can list it (and its panel can say how to install
  scenic-usd) where scenic-usd is not importable from Blender's Python.
  ``scenic-usd blender install`` copies (or links) it into Blender's user add-on folder as
  ``scenic_usd_blender/__init__.py``; ``scenic-usd blender zip`` packs the same folder for
  Blender's "Install from Disk".
- ``scene.py`` (imports ``bpy``): the Blender scene as the converters' ``SceneData`` (meshes in
  world space, metres, Z up), the goal empties as ``Goal`` values, the start empty.
- ``job.py`` (no ``bpy``): stage, ``scenic_usd.generate`` and glTF export in a temporary
  folder, in a worker thread or synchronously, cancellable from the progress callback.
- ``shot.py`` (imports ``bpy``): the glTF of the shot into the scene (armature, skinned body,
  one action per sample) and the shot saved as USD next to the .blend.
- ``install.py`` (no ``bpy``): Blender's user add-on folder, the install and the zip.

Nothing here is imported by ``scenic_usd`` itself; this package imports nothing at import time.
"""
