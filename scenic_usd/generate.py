"""``scenic_usd.generate``: stage in, motion out, UsdSkel layers composed back into the stage.

The one place where the stage side and the numeric core meet for generation:

    stage --read--> goals, character start, surface field
          --ScenicPipeline--> motion arrays (one per sample)
          --skel_writer--> sample layers --motion_layers--> variants on the character

A DCC plug-in calls ``generate(stage_or_path, ...)`` in-process; the CLI is a thin wrapper.
Nothing is written until every sample has been generated, and then only through temporary
files renamed into place, so Ctrl-C or a crash leaves the input stage and its earlier samples
as they were.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
from pxr import Usd

import scenic_usd
from scenic_usd.errors import InputError
from scenic_usd.goal import Goal
from scenic_usd.io.atomic import publish_dir, staging_dir
from scenic_usd.io.hashing import file_sha256
from scenic_usd.stage import goals as stage_goals
from scenic_usd.stage.character import CharacterStart, read_character
from scenic_usd.stage.contract import CHARACTER, open_stage
from scenic_usd.stage.surface import surface_for_stage

if TYPE_CHECKING:  # torch loads only when a model does
    from scenic_usd.model.pipeline import ScenicPipeline
    from scenic_usd.scene.surface import SurfaceField

DEFAULT_MODEL = Path(scenic_usd.__file__).resolve().parent / "assets" / "scenic_default"
DEFAULT_INTERACTION_MODEL = DEFAULT_MODEL.parent / "scenic_interaction"  # sit / lie (model.interaction)
MAX_GOAL_HOVER_M = 0.5  # a goal may float this far above the surface below it (an action's target)
MAX_GOAL_FROM_SEAT_M = 0.5  # a sit / lie goal stands on its object's seat, or this close to it
ROUTE_LIFT_M = 0.02  # the planned path's guide curve floats this far above the surface, so it shows


@dataclass
class GenerateOptions:
    samples: int = 1
    seed: int | None = None  # None: the character's seed
    sampler: str = "ddpm"  # ddpm (every step of the model's schedule) or ddim
    steps: int | None = None  # DDIM steps (default 20); the model's sampler checks them
    guidance: bool = True  # physics and smoothness guidance at the last step
    text_guidance: float | None = None  # classifier-free guidance scale (1 = off); None: the model's default
    max_segments: int = 40
    model: str | os.PathLike | None = None  # folder with model.safetensors + config.json
    body_model: str | os.PathLike | None = None  # a user's SMPL model file (.npz or .pkl)
    plan: bool = True  # walk around obstacles along a planned path (scene.planner); False: straight lines
    keep: bool = False  # keep the samples already composed: the new ones become further variants
    runtime: str | None = None  # how the denoiser runs: auto, eager, compile, onnx (model.runtime); None: $SCENIC_RUNTIME or auto
    interaction_model: str | os.PathLike | None = None  # the sit / lie model folder; None: the shipped one

    def check(self) -> None:
        """Refuse option combinations no run can use, before any work starts."""
        if self.sampler not in ("ddpm", "ddim"):
            raise InputError("--sampler", f"expected ddpm or ddim, got {self.sampler!r}")
        if self.sampler == "ddpm" and self.steps is not None:
            raise InputError("--steps", "ddpm takes every step of the model's schedule; --steps is for --sampler ddim")
        if self.samples < 1:
            raise InputError("--samples", "must be at least 1")
        if self.runtime not in (None, "auto", "eager", "compile", "onnx"):
            raise InputError("--runtime", f"expected auto, eager, compile or onnx, got {self.runtime!r}")


@dataclass
class Sample:
    seed: int
    root_pos: np.ndarray  # (T, 3) metres, Z up
    local_rot: np.ndarray  # (T, 22, 3, 3)
    contacts: np.ndarray  # (T, 4)
    texts: list[str]  # per frame
    goal_index: np.ndarray  # (T,)
    reached: list[bool]


@dataclass
class GenerateResult:
    samples: list[Sample]
    goals: list[Goal]
    start: CharacterStart
    model_id: str
    model_hash: str
    written: Path | None = None  # the root layer that composes the samples
    sample_layers: list[Path] = field(default_factory=list)
    route: np.ndarray | None = None  # (N, 3) the planned path through every goal, the stage's axes and units
    steps: int = 0  # denoising steps per segment (the model's sampler says how many)
    text_guidance: float = 1.0  # the classifier-free guidance scale used

    def to_dict(self) -> dict:
        return {
            "model": self.model_id,
            "model_hash": self.model_hash,
            "written": str(self.written) if self.written else None,
            "sample_layers": [str(p) for p in self.sample_layers],
            "samples": [
                {"seed": s.seed, "frames": int(len(s.root_pos)), "reached": s.reached,
                 "final_root": [float(v) for v in s.root_pos[-1]]}
                for s in self.samples
            ],
        }


@dataclass
class LoadedModel:
    """A model ready to sample, with what the written layers record about it.

    ``generate`` loads one per call; a caller generating many stages with one model (the
    batch workers) loads it once with :func:`load_generator` and passes it to every call.
    """

    pipeline: ScenicPipeline
    model_id: str
    model_hash: str
    interaction_id: str = ""  # the sit / lie model, where one is loaded
    interaction_hash: str = ""

    def provenance(self, interactions: bool) -> tuple[str, str]:
        """(model id, hash) a shot records: the navigation model's, joined by "+" with the
        interaction model's when the shot has sit / lie goals."""
        if interactions and self.interaction_id:
            return f"{self.model_id}+{self.interaction_id}", f"{self.model_hash}+{self.interaction_hash}"
        return self.model_id, self.model_hash


def load_generator(model: str | os.PathLike | None = None, text_encoder: Callable | None = None,
                   runtime: str | None = None, interaction: bool = True,
                   interaction_model: str | os.PathLike | None = None) -> LoadedModel:
    """The model folder ``model`` (default: the shipped model) as a :class:`LoadedModel`, its
    denoiser run by ``runtime`` (``model.runtime.make_runtime``); with ``interaction`` also the
    sit / lie model (``interaction_model``, default the shipped one), where there is one."""
    from scenic_usd.model.bundle import load_model
    from scenic_usd.model.pipeline import ScenicPipeline
    from scenic_usd.model.text import TextEmbeddingCache

    folder = Path(model) if model else DEFAULT_MODEL
    if not (folder / "model.safetensors").exists():
        raise InputError(folder, "no model here (expected model.safetensors and config.json)")
    net, bundle = load_model(folder)
    text = bundle.conditioner(TextEmbeddingCache(encoder=text_encoder)) if text_encoder else None
    inter, iid, ihash = None, "", ""
    ifolder = Path(interaction_model) if interaction_model else DEFAULT_INTERACTION_MODEL
    if interaction and (interaction_model or (ifolder / "model.safetensors").exists()):
        from scenic_usd.model.interaction import InteractionModel

        if not (ifolder / "model.safetensors").exists():
            raise InputError(ifolder, "no model here (expected model.safetensors and config.json)")
        inter = InteractionModel.from_pretrained(ifolder, runtime=runtime)
        if text_encoder:
            inter.text = inter.bundle.conditioner(TextEmbeddingCache(encoder=text_encoder))
        iid, ihash = ifolder.name, model_hash(ifolder)
    return LoadedModel(ScenicPipeline(net, bundle, text, runtime=runtime, interaction=inter), model_id=folder.name,
                       model_hash=model_hash(folder), interaction_id=iid, interaction_hash=ihash)


def model_hash(folder: Path) -> str:
    return file_sha256(folder / "model.safetensors")


@dataclass
class SceneInputs:
    """What generation reads from a stage (:func:`read_scene`): the goals, the character start,
    the walkable surface and, for each sit / lie goal, its target object
    (``model.interaction.InteractionTarget``, by goal index)."""

    goals: list[Goal]
    start: CharacterStart
    surface: "SurfaceField"
    interactions: dict = field(default_factory=dict)

    def navigation_goals(self) -> list[Goal]:
        """The goals as the navigation model and the planner see them: a sit / lie goal is its
        approach point in front of the object."""
        return [self.interactions[i].approach_goal(g) if i in self.interactions else g for i, g in enumerate(self.goals)]


def interaction_targets(stage: Usd.Stage, goals: list[Goal]) -> dict:
    """{goal index: InteractionTarget} for the goals whose action is sit or lie; a goal without a
    target, or whose target has no seat (or lying surface) of a usable height and size, is
    refused by name before anything is generated."""
    actions = {i: g for i, g in enumerate(goals) if g.action.strip().lower() in ("sit", "lie")}
    if not actions:
        return {}
    from scenic_usd.model.interaction import InteractionTarget
    from scenic_usd.stage.objects import target_triangles
    from scenic_usd.stage.scene import read_labels

    out = {}
    for i, g in actions.items():
        action = g.action.strip().lower()
        if not g.target:
            raise InputError(g.name, f"a {action} goal needs a target object (goals add ... --target PRIM)")
        tri = target_triangles(stage, g.target, g.name)
        labels = read_labels(stage.GetPrimAtPath(g.target))
        label = next(iter(labels.get("class", []) or labels.get("mpcat40", []) or [""]))
        # the goal's heading breaks a tie between equally open sides (a stool, a bed open on both long sides)
        h = math.radians(g.heading_deg)
        hint = (g.position[0] + 10.0 * math.cos(h), g.position[1] + 10.0 * math.sin(h))
        out[i] = t = InteractionTarget.from_triangles(tri, action, g.name, label=str(label).replace("_", " "),
                                                      from_xy=hint, target=g.target)
        local = t.seat.to_local(np.array([[g.position[0], g.position[1], t.seat.origin[2]]]))[0]
        off = float(np.hypot(*np.maximum(np.abs(local[:2]) - np.asarray(t.seat.half), 0.0)))
        if off > MAX_GOAL_FROM_SEAT_M:
            raise InputError(g.name, f"the {action} goal is {off:.2f} m from the seat of its target {g.target}: "
                                     "place it on the object")
    return out


def check_scene(goals: list[Goal], start: CharacterStart, surface) -> None:
    """Refuse goals and starts the character cannot use, naming the prim (a sit / lie goal is
    checked as its approach point: ``SceneInputs.navigation_goals``)."""
    if not goals:
        raise InputError("/World/Goals", "the stage has no goals (add some with 'scenic-usd goals add')")
    for g in goals:
        x, y, z = g.position
        if bool(surface.is_inside_solid(np.array([[x, y, z + 0.05]]))[0]):
            raise InputError(g.name, f"goal ({x:.2f}, {y:.2f}, {z:.2f}) is inside scene geometry")
        h = float(surface.height_below(np.array([[x, y, z + 0.3]]))[0])
        if not math.isfinite(h):
            raise InputError(g.name, f"goal ({x:.2f}, {y:.2f}, {z:.2f}) is off the walkable surface")
        if z - h > MAX_GOAL_HOVER_M:
            raise InputError(g.name, f"goal floats {z - h:.2f} m above the surface below it: unreachable")
    x, y, z = start.position
    where = str(CHARACTER)
    if bool(surface.is_inside_solid(np.array([[x, y, z + 0.05]]))[0]):
        raise InputError(where, f"character start ({x:.2f}, {y:.2f}, {z:.2f}) is inside scene geometry")
    if not math.isfinite(float(surface.height_below(np.array([[x, y, z + 0.3]]))[0])):
        raise InputError(where, f"character start ({x:.2f}, {y:.2f}, {z:.2f}) is off the walkable surface")


def plan_route(goals: list[Goal], start: CharacterStart, surface):
    """(navigation grid, (N, 3) route): a path from the start through every goal in order
    (``scene.planner``), metres, Z up; a goal that no path reaches is refused by name."""
    from scenic_usd.scene.planner import PLAN_SNAP_M, NavGrid, plan_path

    grid = NavGrid.from_surface(surface)
    here, where = start.position, str(CHARACTER)
    legs = []
    for g in goals:
        legs.append(plan_path(grid, here, g.position, max_step=g.max_step_m, start_name=where, goal_name=g.name,
                              snap=PLAN_SNAP_M).points)
        here, where = g.position, g.name
    return grid, np.concatenate([legs[0]] + [leg[1:] for leg in legs[1:]])


def read_scene(stage: Usd.Stage) -> SceneInputs:
    """What generation reads from a stage: its goals, the character start, the walkable
    surface and the sit / lie goals' objects, checked with :func:`check_scene` (``eval`` reads
    stages the same way)."""
    goals = stage_goals.read_goals(stage)
    start = read_character(stage)
    if start is None:
        raise InputError(str(CHARACTER), "the stage has no character (ScenicCharacterAPI)")
    surface = surface_for_stage(stage)
    scene = SceneInputs(goals, start, surface, interaction_targets(stage, goals))
    check_scene(scene.navigation_goals(), start, surface)
    return scene


def generate(
    stage_or_path: Usd.Stage | str | os.PathLike,
    options: GenerateOptions | None = None,
    output: str | os.PathLike | None = None,
    write: bool = True,
    progress: Callable | None = None,
    text_encoder: Callable | None = None,
    loaded: LoadedModel | None = None,
) -> GenerateResult:
    """Generate ``options.samples`` motions for the stage's character over its goals.

    write=False returns the arrays only. With write=True the samples are written as layers
    and composed: into the stage's own root layer, or (``output``) into a new shot layer that
    sublayers the stage and leaves it untouched. ``progress(event)`` receives the pipeline's
    progress events (``model.pipeline.ProgressEvent``: the samples run as one batch, and
    ``event.samples`` says how many are still running); ``text_encoder`` replaces all-MiniLM-L6-v2 for prompts the
    model has not seen (a callable ``list[str] -> (n, 384)``). ``loaded`` is the model of
    ``options.model`` loaded beforehand (:func:`load_generator`); it then replaces both.
    """
    from scenic_usd.model.pipeline import RolloutConfig

    options = options or GenerateOptions()
    options.check()
    stage = stage_or_path if isinstance(stage_or_path, Usd.Stage) else open_stage(stage_or_path)
    stage_path = Path(stage.GetRootLayer().realPath) if stage.GetRootLayer().realPath else None
    if write and stage_path is None:
        raise InputError("stage", "an in-memory stage cannot be written; pass write=False or save it first")
    scene = read_scene(stage)
    goals, start, surface = scene.goals, scene.start, scene.surface
    # refuses unreachable goals; a sit / lie goal is reached at its approach point
    planner, route = plan_route(scene.navigation_goals(), start, surface) if options.plan else (None, None)
    loaded = loaded or load_generator(options.model, text_encoder, options.runtime,
                                      interaction=bool(scene.interactions), interaction_model=options.interaction_model)
    pipe = loaded.pipeline
    steps = pipe.denoising_steps(options.sampler, options.steps)  # refuses steps this model's sampler cannot take
    base_seed = start.seed if options.seed is None else options.seed
    if write and options.keep:  # further takes continue the seeds (the written provenance says which)
        from scenic_usd.stage.motion_layers import kept_samples

        base_seed += len(kept_samples((Path(output) if output else stage_path).resolve()))
    rollout = RolloutConfig(
        sampler=options.sampler,
        steps=options.steps,
        max_segments=options.max_segments,
        cfg_scale=options.text_guidance,
    )
    if not options.guidance:
        from scenic_usd.diffusion.guidance import GuidanceConfig

        rollout.guidance = GuidanceConfig(enabled=False)
    seeds = [base_seed + k for k in range(options.samples)]
    # all samples in one batch (each with its own noise stream: sample k is what it would be alone)
    runs = pipe.rollouts(goals, surface=surface, start=start.position, start_heading_deg=start.heading_deg,
                         config=rollout, planner=planner, seeds=seeds, progress=progress,
                         interactions=scene.interactions)
    samples = [Sample(seed, res.root_pos, res.local_rot, res.contacts, list(res.texts), res.goal_index,
                      list(res.reached)) for seed, res in zip(seeds, runs)]
    used_id, used_hash = loaded.provenance(bool(scene.interactions))
    result = GenerateResult(samples, goals, start, model_id=used_id, model_hash=used_hash, steps=steps,
                            text_guidance=pipe.cfg_scale(rollout))
    if route is not None:
        from scenic_usd.stage.contract import StageFrame

        result.route = StageFrame.of(stage).from_internal(route + [0.0, 0.0, ROUTE_LIFT_M])
    if write:
        _write(result, stage_path, Path(output) if output else None, options)
    return result


def _write(result: GenerateResult, stage_path: Path, output: Path | None, options: GenerateOptions) -> None:
    from scenic_usd.stage.motion_layers import writer_lock

    root_layer = (output or stage_path).resolve()
    # One writer at a time per root layer: two runs on one stage otherwise interleave, and one
    # run's cleanup deletes the payloads the other's root layer now points at.
    with writer_lock(root_layer):
        _write_locked(result, stage_path, output, options, root_layer)


def _write_locked(result: GenerateResult, stage_path: Path, output: Path | None, options: GenerateOptions,
                  root_layer: Path) -> None:
    from scenic_usd.body.proxy import default_proxy
    from scenic_usd.stage.motion_layers import sample_facts, compose_samples, kept_samples, sample_name, samples_folder
    from scenic_usd.stage.skel_writer import MotionProvenance, SkelMotion, text_ranges, write_motion_layer

    samples_dir = samples_folder(root_layer)
    samples_dir.mkdir(parents=True, exist_ok=True)
    staging = staging_dir(samples_dir)
    mesh_override = None
    if options.body_model:
        from scenic_usd.body.smpl_model import load_smpl_mesh

        mesh_override = load_smpl_mesh(options.body_model)
    body = default_proxy()
    created = None
    kept = kept_samples(root_layer) if options.keep else []  # read under the lock: another run's takes count
    try:
        digest = hashlib.sha256()
        frames = max(len(s.root_pos) for s in result.samples)  # the shot: shorter samples hold their last pose
        for end, _ in map(sample_facts, kept):
            frames = max(frames, int(end) + 1 if end is not None else 0)
        for i, s in enumerate(result.samples):
            prov = MotionProvenance(
                model_id=result.model_id, model_hash=result.model_hash, seed=s.seed,
                steps=result.steps, sampler=options.sampler,
                text_guidance=result.text_guidance, physics_guidance=options.guidance,
                tool_version=scenic_usd.__version__)
            motion = SkelMotion(s.root_pos, s.local_rot, s.contacts, text_ranges(s.texts))
            layer = write_motion_layer(staging / f"{sample_name(i)}.usdc", motion, body, prov,
                                       mesh_override=mesh_override, hold_until=frames - 1)
            digest.update(layer.read_bytes())
        # Each run gets its own folder named by its content; the atomic rename of the root
        # layer is the commit point. A crash before it leaves the old stage and old samples.
        run_dir = samples_dir / digest.hexdigest()[:16]
        if publish_dir(staging, run_dir):
            created = run_dir
        final_layers = [run_dir / f"{sample_name(i)}.usdc" for i in range(len(result.samples))]
        written = compose_samples(stage_path, kept + final_layers, frames, output_path=output, guide=result.route,
                                  select=len(kept))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if created is not None:  # not referenced by any stage yet
            shutil.rmtree(created, ignore_errors=True)
        raise
    still_used = {run_dir} | {p.parent for p in kept}
    for old in samples_dir.iterdir():  # earlier runs that no variant holds any more
        if old.is_dir() and old not in still_used:
            shutil.rmtree(old, ignore_errors=True)
    result.written = written
    result.sample_layers = final_layers


class _CallableModule(types.ModuleType):
    """The README's in-process call ``scenic_usd.generate(stage, ...)``: the package attribute
    ``generate`` is this module (Python binds submodules to their package), so the module itself
    calls :func:`generate`."""

    def __call__(self, *args, **kwargs):
        return generate(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
