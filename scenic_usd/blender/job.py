"""One generation for the Blender add-on, away from ``bpy``: a ``Snapshot`` (``scene.py``) in,
a shot in a temporary folder out.

In that folder: ``scene.usda`` (the contract stage from the snapshot, written by the converters'
shared writer), ``shot.usda`` + ``shot.motion/`` (``scenic_usd.generate`` with ``output=``) and
``shot.glb`` (``export.gltf.export_gltf``), which the add-on imports. Nothing outside the folder
is touched, and a failure or a cancel removes it, so the user's .blend and files stay as they
were until the import that follows success.

``GenerateJob.start()`` runs it in a worker thread (the add-on's modal operator polls
``done`` from a timer), ``run()`` in the caller's thread (Blender in background mode). Cancel
sets an event that the ``progress`` callback of ``generate`` checks at every denoising step: it
raises ``GenerationCancelled``, which unwinds the pipeline before anything is written (the
pipeline writes only after the rollouts).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from scenic_usd.errors import InputError

SCENE_FILE = "scene.usda"
SHOT_FILE = "shot.usda"
GLB_FILE = "shot.glb"
_FOLDERS: list[Path] = []  # this session's result folders, removed at exit
_MODELS: dict = {}  # (model, runtime) -> LoadedModel: the model loads once per Blender session
_MODEL_LOCK = threading.Lock()


class GenerationCancelled(Exception):
    """Raised from the progress callback when the user cancels (Esc)."""


@dataclass
class JobResult:
    folder: Path  # the temporary folder holding the files below
    stage: Path
    shot: Path
    glb: Path
    generated: object  # scenic_usd.generate.GenerateResult
    meters_per_unit: float = 1.0
    stem: str = "untitled"


def write_scene(snap, path: Path) -> Path:
    """The snapshot's contract stage at ``path`` (goals and start included)."""
    import copy

    from scenic_usd.stage.scene_writer import WriteOptions, write_scene_stage

    data = copy.copy(snap.scene)  # the writer normalises meshes in place: keep the snapshot's arrays
    data.meshes = [copy.copy(m) for m in snap.scene.meshes]
    data.goals = list(snap.scene.goals)
    return write_scene_stage(data, path, WriteOptions(start=snap.start))


def loaded_model(options):
    """The model ``options`` names, loaded once per session (navigation and sit / lie)."""
    from scenic_usd.generate import load_generator

    key = (str(options.model or ""), options.runtime, str(options.interaction_model or ""))
    with _MODEL_LOCK:
        if key not in _MODELS:
            _MODELS[key] = load_generator(options.model, None, options.runtime, interaction=True,
                                          interaction_model=options.interaction_model)
        return _MODELS[key]


def discard(folder: Path | str | None) -> None:
    """Remove a result folder this session made (the next generation replaced it)."""
    if folder is None:
        return
    folder = Path(folder)
    if folder in _FOLDERS:
        _FOLDERS.remove(folder)
    shutil.rmtree(folder, ignore_errors=True)


@atexit.register
def _cleanup() -> None:
    for f in list(_FOLDERS):
        shutil.rmtree(f, ignore_errors=True)


class GenerateJob:
    """Stage, generate and export a snapshot in a temporary folder; see the module docstring."""

    def __init__(self, snap, cancel_after: int = 0):
        self.snap = snap
        self.cancel_after = int(cancel_after)  # cancel after this many progress events (0: never): scripts, tests
        self.result: JobResult | None = None
        self.error: str | None = None  # one line
        self.cancelled = False
        self.status = "starting"
        self.events = 0
        self.started = time.monotonic()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self._done = threading.Event()

    # ------------------------------------------------------------------ control
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="scenic-usd generate", daemon=True)
        self._thread.start()

    def cancel(self) -> None:
        self._cancel.set()
        self.status = "cancelling"

    @property
    def cancelling(self) -> bool:
        return self._cancel.is_set()

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    # ------------------------------------------------------------------ the work
    def run(self) -> None:
        folder = Path(tempfile.mkdtemp(prefix="scenic-usd-blender-"))
        try:
            self.result = self._run(folder)
            _FOLDERS.append(folder)
        except GenerationCancelled:
            self.cancelled = True
            shutil.rmtree(folder, ignore_errors=True)
        except InputError as e:
            self.error = self.one_line(e)
            shutil.rmtree(folder, ignore_errors=True)
        except Exception as e:  # a bug, not bad input: one line for the panel, the traceback to the console
            traceback.print_exc()
            self.error = f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}".rstrip(": ")
            shutil.rmtree(folder, ignore_errors=True)
        finally:
            self.status = "cancelled" if self.cancelled else ("failed" if self.error else "done")
            self._done.set()

    def _check(self) -> None:
        if self._cancel.is_set():
            raise GenerationCancelled()

    def _progress(self, ev) -> None:
        self.events += 1
        goals = len(self.snap.scene.goals)
        self.status = (f"goal {min(ev.goal_index + 1, goals)}/{goals}, segment {ev.segment + 1}, "
                       f"step {ev.step}/{ev.steps}, {ev.frames} frames"
                       + (f", {ev.samples} samples running" if ev.samples > 1 else ""))
        if self.cancel_after and self.events >= self.cancel_after:
            self._cancel.set()
        self._check()

    def _run(self, folder: Path) -> JobResult:
        import scenic_usd
        from scenic_usd.export.gltf import export_gltf

        self.status = "writing the scene stage"
        stage = write_scene(self.snap, folder / SCENE_FILE)
        self._check()
        self.status = "loading the model"
        loaded = loaded_model(self.snap.options)
        self._check()
        self.status = "generating"
        shot = folder / SHOT_FILE
        generated = scenic_usd.generate(stage, self.snap.options, output=shot, progress=self._progress, loaded=loaded)
        self._check()
        self.status = "exporting"
        glb = folder / GLB_FILE
        export_gltf(shot, glb)
        return JobResult(folder, stage, shot, glb, generated, self.snap.meters_per_unit, self.snap.stem)

    def one_line(self, e: InputError) -> str:
        """The error with the stage's prim paths named as the Blender objects they came from."""
        where = self.snap.names.get(e.where, e.where)
        problem = e.problem
        for path, name in sorted(self.snap.names.items(), key=lambda kv: -len(kv[0])):
            problem = problem.replace(path, name)
        return f"{where}: {problem}".splitlines()[0]
