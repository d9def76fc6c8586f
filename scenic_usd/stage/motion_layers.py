"""Composing generated samples into a stage: a ``motionSample`` variant set on the character,
each variant a payload of one sample layer.

Two modes (schemas/README.md):
- in place: the stage's own root layer gains the variant set and the time range; nothing
  else in it changes. It is rewritten atomically.
- shot: a new root layer (``-o SHOT.usda``) sublayers the input, which stays untouched.

Sample layers live beside the root layer in ``<root stem>.motion/<run id>/sample_NNN.usdc``
(the run id is a hash of the layers' bytes). Re-running replaces the variant set and
removes the earlier runs' folders; with ``keep`` (``generate --keep``) the earlier samples stay
variants (``kept_samples``) and the new ones are added after them, so takes can be compared.

The character becomes a model (kind ``component``) with an ``extentsHint`` in the root layer,
the union of the samples' own hints, and each variant records where its sample's motion ends
(``customData.scenic_usd.motionEndTimeCode``); shorter samples hold their last pose to the
shot's end (the sample layers carry the hold, ``skel_writer.write_motion_layer(hold_until=)``).
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Iterator

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; writers are not serialised there
    fcntl = None

import numpy as np
from pxr import Gf, Kind, Sdf, Vt

from scenic_usd.errors import InputError
from scenic_usd.stage.contract import CHARACTER, author_root_metadata, export_layer
from scenic_usd.stage.skel_writer import CHARACTER_ROOT
from scenic_usd.stage.summary import MOTION_VARIANT_SET


def sample_name(i: int) -> str:
    return f"sample_{i:03d}"


def samples_folder(root_layer_path: Path) -> Path:
    return root_layer_path.with_name(root_layer_path.stem + ".motion")


LOCK_TIMEOUT_S = 120.0  # how long a writer waits for another writing the same root layer


def lock_path(root_layer_path: Path) -> Path:
    return Path(str(root_layer_path) + ".lock")


@contextlib.contextmanager
def writer_lock(root_layer_path: Path, timeout_s: float | None = None) -> Iterator[None]:
    """Hold the advisory lock beside ``root_layer_path`` (``<layer>.lock``, ``fcntl.flock``)
    while writing its samples, so two runs on one stage write one after the other instead of
    interleaving (one run's cleanup deleting the other's payloads). Waits up to ``timeout_s``
    (default ``LOCK_TIMEOUT_S``), then raises an ``InputError`` naming the layer. The lock file
    stays (removing it would race a waiter); the lock goes with the process if it dies."""
    timeout_s = LOCK_TIMEOUT_S if timeout_s is None else timeout_s
    if fcntl is None:
        yield
        return
    path = lock_path(Path(root_layer_path))
    path.parent.mkdir(parents=True, exist_ok=True)  # a new shot's folder may not exist yet
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise InputError(root_layer_path, f"another run has been writing to it for over {timeout_s:g} s "
                                                      f"(lock {path.name}); nothing written") from None
                time.sleep(0.05)
        yield
    finally:
        os.close(fd)  # releases the lock


PLANNED_PATH = "PlannedPath"
GUIDE_COLOR = (1.0, 0.55, 0.0)


def _author_guide_curve(layer: Sdf.Layer, path: Sdf.Path, points: np.ndarray) -> None:
    """A linear BasisCurves of purpose guide, written with Sdf (no stage needed)."""
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = "BasisCurves"
    t = Sdf.ValueTypeNames
    uniform = Sdf.VariabilityUniform
    for name, tname, value, var in (
        ("points", t.Point3fArray, Vt.Vec3fArray.FromNumpy(points), Sdf.VariabilityVarying),
        ("curveVertexCounts", t.IntArray, Vt.IntArray([len(points)]), Sdf.VariabilityVarying),
        ("type", t.Token, "linear", uniform),
        ("purpose", t.Token, "guide", uniform),
        ("xformOpOrder", t.TokenArray, Vt.TokenArray(["!resetXformStack!"]), uniform),
        ("widths", t.FloatArray, Vt.FloatArray([0.03]), Sdf.VariabilityVarying),
        ("primvars:displayColor", t.Color3fArray, Vt.Vec3fArray([GUIDE_COLOR]), Sdf.VariabilityVarying),
    ):
        Sdf.AttributeSpec(spec, name, tname, var).default = value
    spec.attributes["widths"].SetInfo("interpolation", "constant")
    spec.attributes["primvars:displayColor"].SetInfo("interpolation", "constant")


def sample_facts(sample: Path) -> tuple[float | None, np.ndarray | None]:
    """(the sample's own last frame, its (2, 3) extentsHint) from the sample layer's character
    prim, read with Sdf (no stage, no payload loads); None where the layer does not say."""
    layer = Sdf.Layer.FindOrOpen(str(sample))
    if layer is None:
        return None, None
    prim = layer.GetPrimAtPath(CHARACTER_ROOT)  # what the variant's payload targets
    if prim is None:
        return None, None
    end = prim.customData.get("scenic_usd", {}).get("motionEndTimeCode")
    hint = prim.attributes.get("extentsHint")
    bound = None
    if hint is not None and hint.default is not None and len(hint.default) >= 2:
        bound = np.array(hint.default, dtype=np.float64)[:2]
    return (float(end) if end is not None else None), bound


def kept_samples(root_layer_path: Path, character_path: Sdf.Path = CHARACTER) -> list[Path]:
    """The sample layers the root layer's ``motionSample`` variants hold, in variant order
    (absolute paths; read with Sdf, no stage). Empty when the layer or the set does not exist;
    a variant whose layer is gone is left out."""
    path = Path(root_layer_path)
    layer = Sdf.Layer.FindOrOpen(str(path)) if path.is_file() else None
    spec = layer.GetPrimAtPath(character_path) if layer is not None else None
    if spec is None or MOTION_VARIANT_SET not in spec.variantSets:
        return []
    out = []
    for variant in sorted(spec.variantSets[MOTION_VARIANT_SET].variants.values(), key=lambda v: v.name):
        for payload in variant.primSpec.payloadList.explicitItems:
            sample = (path.parent / payload.assetPath).resolve()
            if sample.is_file():
                out.append(sample)
    return out


def _author_extents_hint(layer: Sdf.Layer, spec: Sdf.PrimSpec, bounds: list[np.ndarray]) -> None:
    """The character's extentsHint in the root layer: the union of every sample's, so a stage
    opened with payloads unloaded still has a bound there (default purpose only)."""
    old = spec.attributes.get("extentsHint")
    if old is not None:
        spec.RemoveProperty(old)
    if not bounds:
        return
    lo = np.min([b[0] for b in bounds], axis=0)
    hi = np.max([b[1] for b in bounds], axis=0)
    attr = Sdf.AttributeSpec(spec, "extentsHint", Sdf.ValueTypeNames.Float3Array)
    attr.default = Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())])


def compose_samples(
    input_stage_path: Path,
    sample_layers: list[Path],
    num_frames: int,
    output_path: Path | None = None,
    character_path: Sdf.Path = CHARACTER,
    guide=None,
    select: int = 0,
) -> Path:
    """Author the variant set into the input's root layer (``output_path`` None) or into a new
    shot layer that sublayers the input. Returns the path of the layer written.

    guide: (N, 3) points of the planned path (stage axes and units), authored beside the
    variant set as ``<character>/PlannedPath``, a linear ``BasisCurves`` of purpose guide that
    ignores the character's transform (``!resetXformStack!``), so any viewer shows the route.
    select: the index of the sample the variant selection starts on."""
    input_stage_path = Path(input_stage_path).resolve()
    target = Path(output_path).resolve() if output_path else input_stage_path
    if output_path:
        layer = Sdf.Layer.CreateAnonymous(target.suffix)
        layer.subLayerPaths.append(os.path.relpath(input_stage_path, target.parent))
        default = Sdf.Layer.FindOrOpen(str(input_stage_path)).defaultPrim
        if default:
            layer.defaultPrim = default
    else:
        layer = Sdf.Layer.OpenAsAnonymous(str(input_stage_path))  # edit a copy; rename over at the end
    author_root_metadata(layer, 0, max(num_frames - 1, 0))

    spec = Sdf.CreatePrimInLayer(layer, character_path)
    if spec.specifier != Sdf.SpecifierDef:
        spec.specifier = Sdf.SpecifierOver
    spec.kind = Kind.Tokens.component  # a model, so bounds and hints apply with payloads unloaded
    if MOTION_VARIANT_SET in spec.variantSets:
        del spec.variantSets[MOTION_VARIANT_SET]
    vset = Sdf.VariantSetSpec(spec, MOTION_VARIANT_SET)
    bounds = []
    for i, sample in enumerate(sample_layers):
        variant = Sdf.VariantSpec(vset, sample_name(i))
        rel = os.path.relpath(Path(sample).resolve(), target.parent)
        variant.primSpec.payloadList.explicitItems = [Sdf.Payload(rel, CHARACTER_ROOT)]
        end, bound = sample_facts(Path(sample))
        if end is not None:
            variant.primSpec.SetInfo("customData", {"scenic_usd": {"motionEndTimeCode": end}})
        if bound is not None:
            bounds.append(bound)
    spec.variantSetNameList.explicitItems = [MOTION_VARIANT_SET]
    _author_extents_hint(layer, spec, bounds)
    spec.variantSelections[MOTION_VARIANT_SET] = sample_name(min(max(select, 0), max(len(sample_layers) - 1, 0)))
    path_spec = character_path.AppendChild(PLANNED_PATH)
    if layer.GetPrimAtPath(path_spec):  # an earlier run's route (PrimSpec has no RemoveNameChild in Python)
        edit = Sdf.BatchNamespaceEdit()
        edit.Add(path_spec, Sdf.Path.emptyPath)
        if not layer.Apply(edit):
            raise OSError(f"{target}: could not remove the earlier {path_spec}")
    if guide is not None and len(guide) >= 2:
        _author_guide_curve(layer, path_spec, np.asarray(guide, dtype=np.float32))

    export_layer(layer, target)
    existing = Sdf.Layer.Find(str(target))
    if existing:
        existing.Reload()
    return target
