"""The character root: ``ScenicCharacterAPI`` on /World/Character (where it starts, which body)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pxr import Gf, Sdf, Usd, UsdGeom

from scenic_usd.errors import InputError
from scenic_usd.stage.apischemas import apply_api, has_api, set_attr
from scenic_usd.stage.contract import CHARACTER, StageFrame

API = "ScenicCharacterAPI"
A_START = "scenic:character:startPosition"
A_HEADING = "scenic:character:startHeadingDeg"
A_BODY = "scenic:character:bodyModel"
A_BODY_FILE = "scenic:character:bodyModelFile"
A_SEED = "scenic:character:seed"
BODY_MODELS = ("proxy", "smpl")


@dataclass(frozen=True)
class CharacterStart:
    """Start of the character in internal coordinates (metres, Z up)."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    body_model: str = "proxy"
    body_model_file: str = ""
    seed: int = 0

    def __post_init__(self):
        if len(self.position) != 3 or not all(math.isfinite(float(v)) for v in self.position):
            raise InputError("character", f"start position must be 3 finite numbers, got {self.position!r}")
        if self.body_model not in BODY_MODELS:
            raise InputError("character", f"body model must be one of {BODY_MODELS}, got {self.body_model!r}")
        if self.body_model == "smpl" and not self.body_model_file:
            raise InputError("character", "body model 'smpl' needs a model file")

    def to_dict(self) -> dict:
        return {
            "position": list(self.position),
            "heading_deg": self.heading_deg,
            "body_model": self.body_model,
            "body_model_file": self.body_model_file,
            "seed": self.seed,
        }


def define_character(stage: Usd.Stage, start: CharacterStart, path: Sdf.Path = CHARACTER) -> Usd.Prim:
    frame = StageFrame.of(stage)
    prim = UsdGeom.Xform.Define(stage, path).GetPrim()
    apply_api(prim, API)
    p = frame.from_internal(start.position)
    set_attr(prim, A_START, Gf.Vec3f(*p.tolist()))
    set_attr(prim, A_HEADING, float(start.heading_deg))
    set_attr(prim, A_BODY, start.body_model)
    set_attr(prim, A_BODY_FILE, Sdf.AssetPath(start.body_model_file))
    set_attr(prim, A_SEED, int(start.seed))
    return prim


def character_prim(stage: Usd.Stage) -> Usd.Prim | None:
    prim = stage.GetPrimAtPath(CHARACTER)
    if has_api(prim, API):
        return prim
    for p in stage.Traverse():
        if has_api(p, API):
            return p
    return None


def read_character(stage: Usd.Stage) -> CharacterStart | None:
    prim = character_prim(stage)
    if prim is None:
        return None
    where = str(prim.GetPath())
    frame = StageFrame.of(stage)
    start = prim.GetAttribute(A_START).Get()
    heading = prim.GetAttribute(A_HEADING).Get()
    if start is None or heading is None:
        raise InputError(where, "character has no start position or heading")
    body_file = prim.GetAttribute(A_BODY_FILE).Get()
    try:
        return CharacterStart(
            position=tuple(frame.to_internal(list(start)).tolist()),
            heading_deg=float(heading),
            body_model=str(prim.GetAttribute(A_BODY).Get() or "proxy"),
            body_model_file=(body_file.resolvedPath or body_file.path) if body_file else "",
            seed=int(prim.GetAttribute(A_SEED).Get() or 0),
        )
    except InputError as exc:
        raise InputError(where, exc.problem) from None
