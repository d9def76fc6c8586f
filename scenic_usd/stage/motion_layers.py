"""Composing generated samples into a stage: a ``motionSample`` variant set on the character,
each variant a payload of one sample layer.

Two modes (schemas/README.md):
- in place: the stage's own root layer gains the variant set and the time range; nothing
  else in it changes. It is rewritten atomically.
- shot: a new root layer (``-o SHOT.usda``) sublayers the input, which stays untouched.

Sample layers live beside the root layer in ``<root stem>.motion/<run id>/sample_NNN.usdc``
(the run id is a hash of the layers' bytes). Re-running replaces the variant set and
removes the earlier runs' folders.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Sdf, Vt

from scenic_usd.stage.contract import CHARACTER, author_root_metadata, export_layer
from scenic_usd.stage.skel_writer import CHARACTER_ROOT
from scenic_usd.stage.summary import MOTION_VARIANT_SET


def sample_name(i: int) -> str:
    return f"sample_{i:03d}"


def samples_folder(root_layer_path: Path) -> Path:
    return root_layer_path.with_name(root_layer_path.stem + ".motion")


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


def compose_samples(
    input_stage_path: Path,
    sample_layers: list[Path],
    num_frames: int,
    output_path: Path | None = None,
    character_path: Sdf.Path = CHARACTER,
    guide=None,
) -> Path:
    """Author the variant set into the input's root layer (``output_path`` None) or into a new
    shot layer that sublayers the input. Returns the path of the layer written.

    guide: (N, 3) points of the planned path (stage axes and units), authored beside the
    variant set as ``<character>/PlannedPath``, a linear ``BasisCurves`` of purpose guide that
    ignores the character's transform (``!resetXformStack!``), so any viewer shows the route."""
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
    if MOTION_VARIANT_SET in spec.variantSets:
        del spec.variantSets[MOTION_VARIANT_SET]
    vset = Sdf.VariantSetSpec(spec, MOTION_VARIANT_SET)
    for i, sample in enumerate(sample_layers):
        variant = Sdf.VariantSpec(vset, sample_name(i))
        rel = os.path.relpath(Path(sample).resolve(), target.parent)
        variant.primSpec.payloadList.explicitItems = [Sdf.Payload(rel, CHARACTER_ROOT)]
    spec.variantSetNameList.explicitItems = [MOTION_VARIANT_SET]
    spec.variantSelections[MOTION_VARIANT_SET] = sample_name(0)
    path_spec = character_path.AppendChild(PLANNED_PATH)
    if layer.GetPrimAtPath(path_spec):
        layer.GetPrimAtPath(character_path).RemoveNameChild(layer.GetPrimAtPath(path_spec))
    if guide is not None and len(guide) >= 2:
        _author_guide_curve(layer, path_spec, np.asarray(guide, dtype=np.float32))

    export_layer(layer, target)
    existing = Sdf.Layer.Find(str(target))
    if existing:
        existing.Reload()
    return target
