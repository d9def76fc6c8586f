"""``scenic_usd.retarget``: a shot's generated SMPL motion on the studio's own character.

    shot (motionSample variants of SMPL22 motion) + rig (a UsdSkel character, or glTF)
        --rig.joint_map--> which rig joint plays which SMPL joint (names, structure, --map)
        --rig.solve------> the rig's joint transforms per sample
        --rig.layers-----> one SkelAnimation layer per sample + a shot layer composing them

A DCC plug-in calls ``retarget(shot, rig, output)`` in-process (beside ``generate()``); the CLI
(``scenic-usd retarget``) is a thin wrapper. Everything is checked and solved before anything
is written: a rig without a usable joint map, a shot without samples or a bad map file is
refused with one line (``InputError``) and no file appears. Then, holding the output's writer
lock (``stage.motion_layers.writer_lock``), the layers go to a staging folder in
``<output stem>.motion/``, renamed to ``<run id>/`` (a hash of their bytes), and the output
layer is written atomically last; earlier runs' folders are removed. A glTF rig is converted
to ``<run id>/rig.usdc`` there; a USD rig is referenced where it is.

The SMPL proxy stays in the composed stage, hidden (``visibility = invisible``), so switching
back is one opinion.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import scenic_usd
from scenic_usd.errors import InputError
from scenic_usd.io.atomic import publish_dir, staging_dir
from scenic_usd.rig.joint_map import RigJointMap, build_joint_map, read_map_file
from scenic_usd.rig.layers import Shot, read_shot
from scenic_usd.rig.rig import Rig, load_rig
from scenic_usd.rig.solve import RigMotion, SolveReport, prepare, solve
from scenic_usd.stage.contract import USD_SUFFIXES

__all__ = ["RetargetOptions", "RetargetProgress", "RetargetResult", "RetargetPlan", "retarget", "plan_retarget"]


@dataclass
class RetargetOptions:
    joint_map: str | os.PathLike | None = None  # a JSON joint map (``rig.joint_map``), merged over the detected one
    ground: bool = True  # keep the feet on the scene's walkable surface (lift soles that would sink into it)


@dataclass
class RetargetProgress:
    """One progress step: ``frames`` more frames of sample ``sample`` went through ``stage``
    ("solve" or "write"); ``total`` is the whole run's frame count (each frame counts once per stage)."""

    sample: int
    samples: int
    stage: str
    frames: int
    total: int


@dataclass
class RetargetResult:
    rig: str
    family: str  # the name table the joint map came from ("structure", "custom+mixamo", ...)
    joint_map: dict[str, str]  # SMPL22 joint -> rig joint
    reports: dict[str, SolveReport]  # per motionSample variant
    motions: dict[str, RigMotion] = field(default_factory=dict, repr=False)
    written: Path | None = None
    sample_layers: list[Path] = field(default_factory=list)
    rig_layer: Path | None = None  # the converted rig (glTF input)

    def to_dict(self) -> dict:
        return {
            "rig": self.rig,
            "family": self.family,
            "joint_map": self.joint_map,
            "written": str(self.written) if self.written else None,
            "rig_layer": str(self.rig_layer) if self.rig_layer else None,
            "sample_layers": [str(p) for p in self.sample_layers],
            "samples": {k: vars(r) for k, r in self.reports.items()},
        }


@dataclass
class RetargetPlan:
    """What ``plan_retarget`` read and checked: the shot's samples, the rig and its joint map."""

    shot: Shot
    rig: Rig
    jmap: RigJointMap


def plan_retarget(shot: str | os.PathLike, rig: str | os.PathLike,
                  options: RetargetOptions | None = None) -> RetargetPlan:
    """Read and check everything (the rig, its joint map, the shot's samples); writes nothing."""
    options = options or RetargetOptions()
    the_rig = load_rig(rig)
    pos, _ = the_rig.rest_char()
    floor = the_rig.floor_z()
    user = read_map_file(options.joint_map, the_rig.names) if options.joint_map else None
    jmap = build_joint_map(the_rig.names, the_rig.parents, pos, floor, os.fspath(rig), user)
    return RetargetPlan(read_shot(shot), the_rig, jmap)


def _check_output(output, shot, rig) -> Path:
    out = Path(output)
    if out.suffix.lower() not in USD_SUFFIXES:
        raise InputError(out, f"not a USD file name (expected one of {', '.join(USD_SUFFIXES)})")
    if out.exists() and out.is_dir():
        raise InputError(out, "is a folder")
    for other, what in ((shot, "the shot"), (rig, "the rig")):
        if Path(other).exists() and out.resolve() == Path(other).resolve():
            raise InputError(out, f"is {what}; write the retargeted shot to a new layer")
    return out


def retarget(
    shot: str | os.PathLike,
    rig: str | os.PathLike,
    output: str | os.PathLike | None = None,
    options: RetargetOptions | None = None,
    write: bool = True,
    progress: Callable[[RetargetProgress], None] | None = None,
) -> RetargetResult:
    """Retarget every motion sample of ``shot`` onto ``rig`` (a USD or glTF character).

    With ``write`` the result is written as ``output`` (a new layer sublayering ``shot``) and
    its animation layers; ``write=False`` returns the solved motions only. ``progress``
    receives ``RetargetProgress`` steps.
    """
    options = options or RetargetOptions()
    if write:
        if output is None:
            raise InputError("-o", "give the output layer to write (a new .usda or .usdc)")
        output = _check_output(output, shot, rig)
    plan = plan_retarget(shot, rig, options)
    setup = prepare(plan.rig, plan.jmap)
    surface = plan.shot.surface() if options.ground else None
    samples = plan.shot.samples
    total = 2 * sum(len(s.motion.root_pos) for s in samples) if write else sum(len(s.motion.root_pos) for s in samples)
    result = RetargetResult(rig=os.fspath(rig), family=plan.jmap.family, joint_map=plan.jmap.names(plan.rig.names),
                            reports={})
    for i, s in enumerate(samples):
        m = solve(setup, s.motion, surface)
        result.motions[s.variant] = m
        result.reports[s.variant] = m.report
        if progress:
            progress(RetargetProgress(i, len(samples), "solve", len(s.motion.root_pos), total))
    if write:
        from scenic_usd.stage.motion_layers import writer_lock

        root_layer = Path(output).resolve()
        with writer_lock(root_layer):
            _write_locked(result, plan, root_layer, progress, total)
    return result


def _write_locked(result: RetargetResult, plan: RetargetPlan, root_layer: Path, progress, total: int) -> None:
    from scenic_usd.rig.layers import compose_rig_shot, model_name, write_animation_layer
    from scenic_usd.stage.contract import export_layer
    from scenic_usd.stage.motion_layers import samples_folder

    shot, rig = plan.shot, plan.rig
    folder = samples_folder(root_layer)
    folder.mkdir(parents=True, exist_ok=True)
    staging = staging_dir(folder)
    created = None
    try:
        digest = hashlib.sha256()
        rig_name = "rig.usdc"
        if rig.layer is not None:
            export_layer(rig.layer, staging / rig_name)
            digest.update((staging / rig_name).read_bytes())
        else:
            digest.update(os.fspath(Path(rig.source).resolve()).encode())
        names, bounds = [], []
        for i, s in enumerate(shot.samples):
            info = {"sample": s.variant, "rig": Path(rig.source).name, "jointMap": plan.jmap.family,
                    "legRatio": float(result.reports[s.variant].leg_ratio), "model": model_name(rig),
                    "toolVersion": scenic_usd.__version__}
            step = (lambda n, i=i: progress(RetargetProgress(i, len(shot.samples), "write", n, total))) \
                if progress else None
            path, bound = write_animation_layer(staging / f"{s.variant}.usdc", rig, result.motions[s.variant],
                                                int(shot.end), info, step)
            digest.update(path.read_bytes())
            names.append(s.variant)
            bounds.append(bound)
        run_dir = folder / digest.hexdigest()[:16]
        if publish_dir(staging, run_dir):
            created = run_dir
        rig_file = run_dir / rig_name if rig.layer is not None else Path(rig.source).resolve()
        layers = [(n, run_dir / f"{n}.usdc") for n in names]
        written = compose_rig_shot(root_layer, shot, rig, rig_file, layers, bounds)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        raise
    for old in folder.iterdir():  # earlier runs no layer points at any more
        if old.is_dir() and old != run_dir:
            shutil.rmtree(old, ignore_errors=True)
    result.written = written
    result.sample_layers = [p for _, p in layers]
    result.rig_layer = rig_file if rig.layer is not None else None


class _CallableModule(types.ModuleType):
    """``scenic_usd.retarget(shot, rig, output)``, as ``scenic_usd.generate(...)`` is called."""

    def __call__(self, *args, **kwargs):
        return retarget(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
