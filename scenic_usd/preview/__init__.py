"""Headless previews of composed stages: the scene, the goals and the posed character.

* ``scene.load_preview(stage, sample=None) -> PreviewData``: the stage read into arrays
  (metres, Z up); the motion sample is selected on the session layer, never in the file.
* ``render.Previewer(data, size, camera)``: one pyvista plotter; ``render(i)`` gives frame
  ``i`` as an image, ``pelvis_pixel(i)`` where the pelvis lands in it, ``project(points)``.
* ``render.write_preview(data, out, frames, camera, size, fps)``: .mp4, .gif or a .png
  contact sheet, written atomically.
* ``camera``: the follow, orbit and fixed camera paths.
* ``palette``: scene colours by semantic class (``class_color("coffee table")``).
* ``demo.make_demo_stage(stage, out)``: a shot with synthetic walking motion (tests, benchmark).

``scenic-usd preview`` (``scenic_usd.cli.preview``) is the command line.
"""

from __future__ import annotations

__all__ = ["load_preview", "PreviewData", "Previewer", "write_preview"]


def __getattr__(name):  # import pyvista only when rendering is asked for
    if name in ("load_preview", "PreviewData"):
        from . import scene

        return getattr(scene, name)
    if name in ("Previewer", "write_preview"):
        from . import render

        return getattr(render, name)
    raise AttributeError(name)
