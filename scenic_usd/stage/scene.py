"""The scene root: ``ScenicSceneAPI`` provenance and the baked walkable-surface field,
``ScenicTextAnnotationAPI`` texts, and semantic labels (UsdSemantics.LabelsAPI)."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdSemantics, Vt

from scenic_usd.errors import InputError
from scenic_usd.stage.apischemas import apply_api, has_api, set_attr

API = "ScenicSceneAPI"
TEXT_API = "ScenicTextAnnotationAPI"
A_DATASET = "scenic:scene:sourceDataset"
A_FORMAT = "scenic:scene:sourceFormat"
A_FILE = "scenic:scene:sourceFile"
A_HASH = "scenic:scene:contentHash"
A_VERSION = "scenic:scene:converterVersion"
A_ORIGIN = "scenic:surface:origin"
A_CELL = "scenic:surface:cellSize"
A_SHAPE = "scenic:surface:shape"
A_HEIGHTS = "scenic:surface:heights"
A_TEXTS = "scenic:text:texts"
A_RANGES = "scenic:text:frameRanges"
A_SUBJECTS = "scenic:text:subjects"


def scene_prim(stage: Usd.Stage) -> Usd.Prim | None:
    """The prim with ScenicSceneAPI (normally /World/Scene), or None."""
    for p in stage.Traverse():
        if has_api(p, API):
            return p
    return None


def author_scene_info(prim: Usd.Prim, dataset: str, fmt: str, source: str, content_hash: str, version: str) -> None:
    apply_api(prim, API)
    set_attr(prim, A_DATASET, dataset)
    set_attr(prim, A_FORMAT, fmt)
    set_attr(prim, A_FILE, str(source))
    set_attr(prim, A_HASH, content_hash)
    set_attr(prim, A_VERSION, version)
    author_surface_arrays(prim, None)


def author_surface_arrays(prim: Usd.Prim, arrays: dict | None) -> None:
    """Bake a surface field given as ``SurfaceField.to_arrays()`` (None: author an empty one)."""
    if arrays is None:
        origin, cell, heights = (0.0, 0.0), 0.0, np.zeros((0, 0, 0), np.float32)
    else:
        origin, cell = arrays["origin"], float(arrays["cell"])
        heights = np.ascontiguousarray(arrays["heights"], dtype=np.float32)
    if heights.ndim != 3:
        raise ValueError("surface heights must be (rows, columns, layers)")
    set_attr(prim, A_ORIGIN, Gf.Vec2f(float(origin[0]), float(origin[1])))
    set_attr(prim, A_CELL, cell)
    set_attr(prim, A_SHAPE, Gf.Vec3i(*[int(s) for s in heights.shape]))
    set_attr(prim, A_HEIGHTS, Vt.FloatArray.FromNumpy(heights.reshape(-1)))


def read_surface_arrays(prim: Usd.Prim) -> dict | None:
    """The baked field as arrays, or None when none is baked. Malformed → InputError."""
    where = str(prim.GetPath())
    cell = prim.GetAttribute(A_CELL).Get()
    if not cell:
        return None
    shape = prim.GetAttribute(A_SHAPE).Get()
    origin = prim.GetAttribute(A_ORIGIN).Get()
    heights = prim.GetAttribute(A_HEIGHTS).Get()
    if shape is None or origin is None or heights is None:
        raise InputError(where, "surface field is incomplete (origin, shape or heights missing)")
    shape = tuple(int(s) for s in shape)
    heights = np.asarray(heights, dtype=np.float32)
    if heights.size != int(np.prod(shape)) or min(shape) <= 0:
        raise InputError(where, f"surface field has {heights.size} heights for shape {shape}")
    return {"origin": np.array(origin, dtype=np.float64), "cell": float(cell), "heights": heights.reshape(shape)}


def author_texts(prim: Usd.Prim, texts: list[str], ranges: list[tuple[int, int]], subjects: list[str]) -> None:
    if not (len(texts) == len(ranges) == len(subjects)):
        raise ValueError("texts, ranges and subjects must have the same length")
    apply_api(prim, TEXT_API)
    set_attr(prim, A_TEXTS, Vt.StringArray(list(texts)))
    set_attr(prim, A_RANGES, Vt.Vec2iArray([Gf.Vec2i(int(a), int(b)) for a, b in ranges]))
    set_attr(prim, A_SUBJECTS, Vt.StringArray(list(subjects)))


def read_texts(prim: Usd.Prim) -> list[dict]:
    if not has_api(prim, TEXT_API):
        return []
    texts = list(prim.GetAttribute(A_TEXTS).Get() or [])
    ranges = list(prim.GetAttribute(A_RANGES).Get() or [])
    subjects = list(prim.GetAttribute(A_SUBJECTS).Get() or [])
    out = []
    for i, t in enumerate(texts):
        r = ranges[i] if i < len(ranges) else (0, -1)
        out.append({"text": t, "frames": [int(r[0]), int(r[1])], "subject": subjects[i] if i < len(subjects) else ""})
    return out


def author_labels(prim: Usd.Prim, labels: dict[str, list[str]]) -> None:
    """Semantic labels per taxonomy, e.g. {"class": ["sofa"], "mpcat40": ["sofa"]}."""
    for taxonomy, values in labels.items():
        api = UsdSemantics.LabelsAPI.Apply(prim, taxonomy)
        api.CreateLabelsAttr().Set(Vt.TokenArray([str(v) for v in values]))


def read_labels(prim: Usd.Prim) -> dict[str, list[str]]:
    out = {}
    for taxonomy in UsdSemantics.LabelsAPI.GetDirectTaxonomies(prim):
        attr = UsdSemantics.LabelsAPI(prim, taxonomy).GetLabelsAttr()
        out[str(taxonomy)] = [str(v) for v in (attr.Get() or [])]
    return out
