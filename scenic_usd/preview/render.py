"""Render a ``PreviewData`` with pyvista, off screen: frames as arrays, MP4, GIF or a PNG
contact sheet.

One ``Plotter`` is built once; every frame only moves points of existing actors in place (the
body, the skeleton lines, the contact spheres), changes the overlay text and sets the camera.
Anti-aliasing is off: on a software OpenGL (Mesa llvmpipe) 8x MSAA, pyvista's default, costs
about 3.5 times the frame time.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError

from .camera import CAMERAS, SceneRays, camera_path
from .scene import PreviewData, rest_body


def has_display() -> bool:
    """Whether a window can be opened (on Linux: an X or Wayland display is named)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


if not has_display():
    # Without an X server VTK first tries X (and logs a warning), then falls back to EGL;
    # asking for EGL directly skips both. OSMesa builds ignore this.
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import pyvista as pv  # noqa: E402

OUTPUT_SUFFIXES = (".mp4", ".gif", ".png")
SHEET_FRAMES = 6
SHEET_COLUMNS = 3
SHEET_GAP = 4
BACKGROUND = "#dde4ec"  # plain: a gradient costs a full-screen pass (~3 ms a frame on llvmpipe)
GOAL_COLOR = (1.0, 0.45, 0.1)
TRAJECTORY_COLOR = (0.8, 0.1, 0.45)
CONTACT_ON = np.array([40, 200, 70], np.uint8)
CONTACT_OFF = np.array([235, 235, 235], np.uint8)
CONTACT_RADIUS = 0.06
# Scene shading: more ambient light than the body gets, so walls and the sides of furniture,
# which the one light above the camera grazes, keep their (class) colour instead of going dark.
SCENE_AMBIENT, SCENE_DIFFUSE = 0.45, 0.7
# The planned path's tube: thin behind the body; wider in the views of the whole shot, where the
# trajectory line (3 pixels) would otherwise cover it.
GUIDE_RADIUS = {"follow": 0.015, "orbit": 0.035, "fixed": 0.035}
MIN_SIZE, MAX_SIZE = 16, 4096


# ---------------------------------------------------------------------- arguments


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' -> (W, H) pixels."""
    parts = str(text).lower().replace("×", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise InputError("--size", f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}") from None
    if not (MIN_SIZE <= w <= MAX_SIZE and MIN_SIZE <= h <= MAX_SIZE):
        raise InputError("--size", f"width and height must be between {MIN_SIZE} and {MAX_SIZE} pixels, got {text!r}")
    return w, h


def parse_frames(text: str | None, frames: np.ndarray) -> np.ndarray:
    """'A:B' (time codes, B exclusive, either may be left out) or 'A' -> indices into ``frames``."""
    frames = np.asarray(frames)
    if text is None or text == "":
        return np.arange(len(frames))
    have = f"frames {frames[0]}..{frames[-1]}" if len(frames) else "no frames"
    s = str(text).strip()
    try:
        if ":" in s:
            a, b = s.split(":")
            lo = int(a) if a.strip() else int(frames[0])
            hi = int(b) if b.strip() else int(frames[-1]) + 1
        else:
            lo = int(s)
            hi = lo + 1
    except ValueError:
        raise InputError("--frames", f"expected A:B (frame numbers, B exclusive), got {text!r}") from None
    idx = np.flatnonzero((frames >= lo) & (frames < hi))
    if hi <= lo or len(idx) == 0:
        raise InputError("--frames", f"{text!r} selects no frames; the motion has {have}")
    return idx


def check_output(path: str | os.PathLike, size: tuple[int, int]) -> Path:
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise InputError(path, f"output must end in {', '.join(OUTPUT_SUFFIXES)}")
    if suffix == ".mp4" and (size[0] % 2 or size[1] % 2):
        raise InputError("--size", f"an MP4 (H.264, yuv420p) needs an even width and height, got {size[0]}x{size[1]}")
    if suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise InputError(path, "MP4 needs ffmpeg, an optional install (its build is GPL): "
                               "pip install 'scenic-usd[video]', or write a .gif or .png")
    if path.is_dir():
        raise InputError(path, "is a folder")
    return path


# ---------------------------------------------------------------------- the renderer


def ground_trace(motion) -> np.ndarray:
    """The root trajectory drawn on the ground: the pelvis's x, y on the walkable surface under
    it (lifted 3 cm); where there is none, at the lowest joint's height (the planted foot)."""
    z = motion.joints[:, :, 2].min(axis=1)
    if len(z) > 3:
        from scipy.ndimage import gaussian_filter1d

        z = gaussian_filter1d(z, 2.0, mode="nearest")
    if motion.ground is not None:
        z = np.where(np.isfinite(motion.ground), motion.ground, z)
    return np.column_stack([motion.pelvis[:, :2], z + 0.03])


def _theme():
    theme = pv.themes.Theme()
    theme.multi_samples = 0
    theme.anti_aliasing = None
    theme.lighting = True
    theme.lighting_params.ambient = 0.25
    theme.allow_empty_mesh = True
    theme.font.color = "black"
    return theme


class Previewer:
    """One plotter for one ``PreviewData``: ``render(i)`` gives frame ``i`` as an image.

    ``i`` indexes the motion's frames (``data.motion.frames[i]`` is the time code); a stage
    without motion has the single frame 0.
    """

    def __init__(self, data: PreviewData, size: tuple[int, int] = (640, 480), camera: str = "follow",
                 off_screen: bool = True, fps: float = 30.0):
        if camera not in CAMERAS:
            raise InputError("--camera", f"must be one of {', '.join(CAMERAS)}, got {camera!r}")
        self.data = data
        self.size = (int(size[0]), int(size[1]))
        self.camera_mode = camera
        self.plotter = pv.Plotter(off_screen=off_screen, window_size=list(self.size), theme=_theme(),
                                  lighting="none")
        # One light that moves with the camera, from a little above and right of it, plus some
        # ambient light (theme). The fragment shader dominates on a software OpenGL (llvmpipe):
        # pyvista's default light kit of five lights costs ~20 ms more a frame at 640x480.
        self.plotter.add_light(pv.Light(position=(0.35, 0.8, 1.0), focal_point=(0, 0, 0), light_type="camera light",
                                        intensity=0.85))
        self.plotter.set_background(BACKGROUND)
        self.path = camera_path(data, camera, self.size[0] / self.size[1], fps, rays=SceneRays(data.meshes))
        self.num_frames = data.motion.num_frames if data.motion is not None else 1
        self._font = max(7, int(round(self.size[1] / 36)))
        self._static_actors: list = []
        self._overlay = None
        self._add_scene()
        self._add_guides()
        self._add_goals()
        self._add_character()
        self._text = self.plotter.add_text("", position="upper_left", font_size=self._font, color="black")
        self._shown = False
        self._frame = -1
        self.set_frame(0)

    # -- building (once)

    def _add_scene(self) -> None:
        shade = dict(ambient=SCENE_AMBIENT, diffuse=SCENE_DIFFUSE)
        for m in self.data.meshes:
            poly = pv.PolyData.from_regular_faces(np.asarray(m.points, np.float32), m.faces)
            if m.point_colors is not None:
                poly.point_data["rgb"] = (np.asarray(m.point_colors) * 255).astype(np.uint8)
                self._static(self.plotter.add_mesh(poly, scalars="rgb", rgb=True, show_scalar_bar=False, **shade))
            elif m.face_colors is not None:
                poly.cell_data["rgb"] = (np.asarray(m.face_colors) * 255).astype(np.uint8)
                self._static(self.plotter.add_mesh(poly, scalars="rgb", rgb=True, show_scalar_bar=False, **shade))
            else:
                self._static(self.plotter.add_mesh(poly, color=m.color, **shade))
        for c in self.data.clouds:
            poly = pv.PolyData(np.asarray(c.points, np.float32))
            size = 3.0  # pixels; a preview does not scale splats with distance
            if c.point_colors is not None:
                poly.point_data["rgb"] = (np.asarray(c.point_colors) * 255).astype(np.uint8)
                self._static(self.plotter.add_mesh(poly, scalars="rgb", rgb=True, point_size=size,
                                                  show_scalar_bar=False))
            else:
                self._static(self.plotter.add_mesh(poly, color=c.color, point_size=size))

    def _static(self, actor):
        """Geometry that never changes: after the first render its mapper is made static, so it
        skips its pipeline checks on every later render (set before the first render, the
        mapper would never read its data at all)."""
        self._static_actors.append(actor)
        return actor

    def _add_guides(self) -> None:
        """The shot's planned path (``stage.motion_layers.PlannedPath``) as a thin orange tube."""
        from scenic_usd.stage.motion_layers import GUIDE_COLOR

        for pts in self.data.guides:
            line = pv.lines_from_points(np.asarray(pts, np.float64))
            self._static(self.plotter.add_mesh(line.tube(radius=GUIDE_RADIUS[self.camera_mode]), color=GUIDE_COLOR))

    def _add_goals(self) -> None:
        goals = self.data.goals
        if not goals:
            return
        parts = []
        for g in goals:
            p = np.asarray(g.position, np.float64)
            h = math.radians(g.heading_deg)
            d = (math.cos(h), math.sin(h), 0.0)
            parts.append(pv.Arrow(start=p + [0, 0, 0.03], direction=d, scale=0.6, tip_length=0.35,
                                  tip_radius=0.12, shaft_radius=0.04))
            r = max(float(g.tolerance_m), 0.08)
            parts.append(pv.Disc(center=p + [0, 0, 0.012], inner=r * 0.85, outer=r, normal=(0, 0, 1), c_res=32))
        self._static(self.plotter.add_mesh(pv.merge(parts), color=GOAL_COLOR))
        # Billboard text: rasterised once into a texture, then one camera-facing quad a frame
        # (pyvista's point labels re-run label placement on every render).
        from vtkmodules.vtkRenderingCore import vtkBillboardTextActor3D, vtkRenderer

        # On a second layer sharing the camera, so walls never hide a goal's text.
        overlay = vtkRenderer()
        overlay.SetLayer(1)
        overlay.InteractiveOff()
        overlay.SetActiveCamera(self.plotter.renderer.GetActiveCamera())
        self.plotter.ren_win.SetNumberOfLayers(2)
        self.plotter.ren_win.AddRenderer(overlay)
        self._overlay = overlay
        for i, g in enumerate(goals):
            actor = vtkBillboardTextActor3D()
            actor.SetInput(f"{i + 1}: {g.text}" if g.text else f"{i + 1}")
            actor.SetPosition(*(np.asarray(g.position, np.float64) + [0.0, 0.0, 0.35]))
            prop = actor.GetTextProperty()
            prop.SetFontSize(self._font)
            prop.SetColor(0.0, 0.0, 0.0)
            prop.SetBackgroundColor(1.0, 1.0, 1.0)
            prop.SetBackgroundOpacity(1.0)  # opaque: any translucent prop costs VTK a full-screen blending pass
            prop.SetFrame(False)
            overlay.AddActor(actor)

    def _add_character(self) -> None:
        motion = self.data.motion
        self.body = self.skeleton = self.contacts = None
        if motion is None:
            if self.data.start is not None:
                v, f = rest_body(self.data.start)
                self.plotter.add_mesh(pv.PolyData.from_regular_faces(v, f), color=(0.35, 0.55, 0.85))
            return
        trace = ground_trace(motion)
        if len(trace) > 1:
            self.plotter.add_mesh(pv.lines_from_points(trace), color=TRAJECTORY_COLOR, line_width=3)
        self.plotter.add_mesh(pv.Disc(center=trace[0], inner=0.0, outer=0.12, c_res=24), color=TRAJECTORY_COLOR)
        if motion.body_faces is not None:
            pts = motion.body_points(0)
            self.body = pv.PolyData.from_regular_faces(pts, motion.body_faces)
            self.plotter.add_mesh(self.body, color=motion.body_color)
        else:
            j = motion.joints[0]
            bones = [(k, int(p)) for k, p in enumerate(motion.parents) if p >= 0]
            lines = np.array([[2, a, b] for a, b in bones], np.int64).ravel()
            self.skeleton = pv.PolyData(j.astype(np.float32), lines=lines)
            self.plotter.add_mesh(self.skeleton, color=motion.body_color, line_width=4, render_lines_as_tubes=True)
            self._joint_cloud = pv.PolyData(j.astype(np.float32))
            self.plotter.add_mesh(self._joint_cloud, color=motion.body_color, point_size=8,
                                  render_points_as_spheres=True)
        if motion.contact_joints:
            sphere = pv.Sphere(radius=CONTACT_RADIUS, theta_resolution=12, phi_resolution=8)
            self._sphere = np.asarray(sphere.points, np.float32)
            nv = len(self._sphere)
            faces = np.asarray(sphere.regular_faces, np.int64)
            all_faces = np.concatenate([faces + k * nv for k in range(4)])
            self.contacts = pv.PolyData.from_regular_faces(np.tile(self._sphere, (4, 1)), all_faces)
            self.contacts.point_data["rgb"] = np.tile(CONTACT_OFF, (4 * nv, 1))
            self.plotter.add_mesh(self.contacts, scalars="rgb", rgb=True, show_scalar_bar=False)

    # -- per frame

    def set_frame(self, i: int) -> None:
        """Pose the character and place the camera for frame index ``i``."""
        i = int(np.clip(i, 0, self.num_frames - 1))
        motion = self.data.motion
        if motion is not None:
            if self.body is not None:
                self.body.points[:] = motion.body_points(i)
                self.body.GetPoints().Modified()
            if self.skeleton is not None:
                self.skeleton.points[:] = motion.joints[i]
                self.skeleton.GetPoints().Modified()
                self._joint_cloud.points[:] = motion.joints[i]
                self._joint_cloud.GetPoints().Modified()
            if self.contacts is not None:
                nv = len(self._sphere)
                centres = motion.joints[i, motion.contact_joints] - [0.0, 0.0, 0.03]
                self.contacts.points[:] = (self._sphere[None] + centres[:, None]).reshape(-1, 3)
                self.contacts.GetPoints().Modified()
                c = motion.contacts[i] if motion.contacts is not None else np.zeros(4)
                rgb = CONTACT_OFF[None] + (CONTACT_ON - CONTACT_OFF.astype(np.int16))[None] * c[:, None]
                self.contacts.point_data["rgb"][:] = np.repeat(np.round(rgb).astype(np.uint8), nv, axis=0)
                self.contacts.point_data.GetArray("rgb").Modified()
            text = f"frame {int(motion.frames[i])}"
            if self.data.sample:
                text += f"   {self.data.sample}"
            prompt = motion.text_at(i)
            if prompt:
                text += f"\n{prompt}"
        else:
            text = "no motion: scene, goals and character start"
        self._text.SetText(2, text)  # a vtkCornerAnnotation; corner 2 = upper left
        self._apply_camera(i)
        self._frame = i

    def _apply_camera(self, i: int) -> None:
        pos, focal, up = self.path.at(min(i, len(self.path) - 1))
        cam = self.plotter.renderer.GetActiveCamera()
        cam.SetViewAngle(self.path.view_angle)
        cam.SetPosition(*pos)
        cam.SetFocalPoint(*focal)
        cam.SetViewUp(*up)
        self.plotter.renderer.ResetCameraClippingRange()
        if self._overlay is not None:
            self._overlay.SetActiveCamera(cam)
        self.plotter.renderer.camera_set = True  # pyvista must not reset it

    def render(self, i: int) -> np.ndarray:
        """Frame ``i`` as an (H, W, 3) uint8 image, row 0 at the top."""
        if not self._shown:  # the first show() places pyvista's default camera: ours comes after
            self.plotter.show(auto_close=False, interactive=False)
            for actor in self._static_actors:
                actor.GetMapper().SetStatic(True)
            self._shown = True
        self.set_frame(i)
        self.plotter.render()
        img = self.plotter.screenshot(return_img=True)
        return np.ascontiguousarray(img[..., :3])

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) — x from the left, y from the top, as in ``render``'s image —
        of world points (N, 3) under the current camera. Points behind the camera get NaN."""
        pts = np.atleast_2d(np.asarray(points, np.float64))
        w, h = self.size
        cam = self.plotter.renderer.GetActiveCamera()
        mat = cam.GetCompositeProjectionTransformMatrix(w / h, -1.0, 1.0)
        m = np.array([[mat.GetElement(r, c) for c in range(4)] for r in range(4)])
        ph = np.column_stack([pts, np.ones(len(pts))]) @ m.T
        out = np.full((len(pts), 2), np.nan)
        ok = ph[:, 3] > 1e-9
        ndc = ph[ok, :2] / ph[ok, 3:4]
        out[ok, 0] = (ndc[:, 0] + 1) / 2 * w
        out[ok, 1] = (1 - (ndc[:, 1] + 1) / 2) * h
        return out

    def pelvis_pixel(self, i: int) -> tuple[float, float]:
        """Where the pelvis (the skeleton's root joint; the rest-pose pelvis at the character
        start without motion) of frame ``i`` lands in the image, with that frame's camera."""
        self.set_frame(i)
        motion = self.data.motion
        if motion is not None:
            p = motion.pelvis[self._frame]
        else:
            p = self.path.focal[0]
        x, y = self.project(p[None])[0]
        return float(x), float(y)

    def close(self) -> None:
        self.plotter.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------- outputs


def sheet_indices(indices: np.ndarray, count: int = SHEET_FRAMES) -> np.ndarray:
    """``count`` evenly spaced entries of ``indices`` (all of them when there are fewer)."""
    indices = np.asarray(indices)
    if len(indices) <= count:
        return indices
    pick = np.round(np.linspace(0, len(indices) - 1, count)).astype(int)
    return indices[pick]


def contact_sheet(images: list[np.ndarray], columns: int = SHEET_COLUMNS, gap: int = SHEET_GAP) -> np.ndarray:
    cols = min(columns, len(images))
    rows = math.ceil(len(images) / cols)
    h, w = images[0].shape[:2]
    sheet = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 255, np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, cols)
        sheet[r * (h + gap): r * (h + gap) + h, c * (w + gap): c * (w + gap) + w] = img
    return sheet


def write_preview(data: PreviewData, out: str | os.PathLike, frames: np.ndarray | None = None,
                  camera: str = "follow", size: tuple[int, int] = (640, 480), fps: float = 30.0,
                  progress: bool = True, sheet_frames: int = SHEET_FRAMES) -> Path:
    """Render ``frames`` (indices into the motion; default all) to ``out`` (.mp4, .gif or a .png
    contact sheet of ``sheet_frames`` evenly spaced frames). Written atomically: a temporary
    sibling, renamed into place when complete; nothing is left behind on failure."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    from scenic_usd.io.atomic import atomic_path

    out = check_output(out, size)
    n = data.motion.num_frames if data.motion is not None else 1
    indices = np.arange(n) if frames is None else np.asarray(frames, dtype=np.int64)
    if len(indices) == 0 or indices.min() < 0 or indices.max() >= n:
        raise InputError("--frames", "selects no frames")
    suffix = out.suffix.lower()
    if suffix == ".png":
        indices = sheet_indices(indices, sheet_frames)
    with Previewer(data, size, camera, off_screen=True, fps=fps) as prev, atomic_path(out) as tmp:
        bar = tqdm(indices, desc=f"preview {out.name}", unit="frame", file=sys.stderr, disable=not progress,
                   dynamic_ncols=True)
        if suffix == ".png":
            images = [prev.render(int(i)) for i in bar]
            imageio.imwrite(tmp, contact_sheet(images), format="png")
        elif suffix == ".gif":
            with imageio.get_writer(tmp, format="gif", mode="I", duration=1000.0 / fps, loop=0) as writer:
                for i in bar:
                    writer.append_data(prev.render(int(i)))
        else:
            # quality 7 = CRF 15; preset veryfast: the encoder (its own process) must keep up with
            # the renderer on two cores. macro_block_size=1: no resizing (check_output wants even sizes).
            with imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
                                    pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
                                    output_params=["-preset", "veryfast"]) as writer:
                for i in bar:
                    writer.append_data(prev.render(int(i)))
        bar.close()
    return out


def run_interactive(data: PreviewData, camera: str = "follow", size: tuple[int, int] = (1024, 768),
                    fps: float = 30.0) -> None:
    """A window with a time slider; needs a display."""
    if not has_display():
        raise InputError("--interactive", "no display to open a window on (DISPLAY is not set); "
                                          "render to a file with -o instead")
    prev = Previewer(data, size, camera, off_screen=False, fps=fps)
    n = prev.num_frames

    def on_slide(value):
        prev.set_frame(int(round(value)))
        prev.plotter.render()

    if n > 1:
        prev.plotter.add_slider_widget(on_slide, rng=[0, n - 1], value=0, title="frame index", fmt="%.0f",
                                       pointa=(0.25, 0.92), pointb=(0.75, 0.92), style="modern")
    prev.plotter.show()
