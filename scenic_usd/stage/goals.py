"""Goals on a stage: ``ScenicGoalAPI`` Xforms under /World/Goals, visited in order.

Every function validates all of its input before it authors anything, so a failure never
leaves a half-written goal. Positions cross this boundary in internal coordinates (metres,
Z up); ``StageFrame`` converts to and from the stage's own units and up axis.
"""

from __future__ import annotations

import math

from pxr import Gf, Sdf, Usd, UsdGeom

from scenic_usd.errors import InputError
from scenic_usd.goal import DEFAULT_MAX_STEP_M, Goal
from scenic_usd.stage.apischemas import apply_api, has_api, schema_rel, set_attr
from scenic_usd.stage.contract import GOALS, StageFrame

API = "ScenicGoalAPI"
A_HEADING = "scenic:goal:headingDeg"
A_ORDER = "scenic:goal:order"
A_TOLERANCE = "scenic:goal:tolerance"
A_MAX_STEP = "scenic:goal:maxStep"
A_TEXT = "scenic:goal:text"
A_ACTION = "scenic:goal:action"
R_TARGET = "scenic:goal:target"
MARKER = "Marker"  # display-only child: an arrow along the heading, purpose guide


def goal_prims(stage: Usd.Stage) -> list[Usd.Prim]:
    """Prims with ScenicGoalAPI anywhere on the stage, in visiting order (then by path)."""
    prims = [p for p in stage.Traverse() if has_api(p, API)]

    def key(p):
        order = p.GetAttribute(A_ORDER).Get()
        return (order if order is not None else 1 << 30, str(p.GetPath()))

    return sorted(prims, key=key)


def read_goal(prim: Usd.Prim, frame: StageFrame | None = None) -> Goal:
    """Read one goal prim; a malformed one raises ``InputError`` naming the prim."""
    where = str(prim.GetPath())
    frame = frame or StageFrame.of(prim.GetStage())
    if not prim.IsA(UsdGeom.Xformable):
        raise InputError(where, "ScenicGoalAPI is applied to a prim that is not an Xform")
    values = {}
    for name, kind in ((A_HEADING, float), (A_TOLERANCE, float), (A_TEXT, str), (A_ORDER, int)):
        value = prim.GetAttribute(name).Get()
        if value is None:
            raise InputError(where, f"goal has no value for {name}")
        if kind is str and not isinstance(value, str):
            raise InputError(where, f"{name} must be a string")
        if kind is not str and (isinstance(value, (str, bool)) or not math.isfinite(float(value))):
            raise InputError(where, f"{name} must be a finite number, got {value!r}")
        values[name] = value
    action = prim.GetAttribute(A_ACTION).Get() or ""
    targets = prim.GetRelationship(R_TARGET).GetTargets() if prim.GetRelationship(R_TARGET) else []
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    t = m.ExtractTranslation()
    position = frame.to_internal([t[0], t[1], t[2]])
    try:
        return Goal(
            position=tuple(position.tolist()),
            heading_deg=float(values[A_HEADING]),
            text=values[A_TEXT],
            action=str(action),
            tolerance_m=float(values[A_TOLERANCE]),
            max_step_m=_max_step(prim),
            target=str(targets[0]) if targets else "",
            name=where,
        )
    except InputError as exc:
        raise InputError(where, exc.problem) from None


def _max_step(prim: Usd.Prim) -> float:
    """The goal's step limit; stages written before it existed have none: the planner's default."""
    attr = prim.GetAttribute(A_MAX_STEP)
    value = attr.Get() if attr else None
    return DEFAULT_MAX_STEP_M if value is None else float(value)


def read_goals(stage: Usd.Stage) -> list[Goal]:
    frame = StageFrame.of(stage)
    return [read_goal(p, frame) for p in goal_prims(stage)]


def add_goal(stage: Usd.Stage, goal: Goal, order: int | None = None) -> Usd.Prim:
    """Append (or insert at ``order``) a goal under /World/Goals and return its prim."""
    frame = StageFrame.of(stage)
    existing = goal_prims(stage)
    for p in existing:  # a broken goal list stays broken: refuse before authoring anything
        read_goal(p, frame)
    if goal.target and not stage.GetPrimAtPath(goal.target):
        raise InputError(goal.target, "goal target prim does not exist")
    if order is None:
        order = len(existing)
    if not 0 <= order <= len(existing):
        raise InputError("--order", f"must be between 0 and {len(existing)}")
    path = _free_goal_path(stage)
    # All checks passed: author.
    UsdGeom.Xform.Define(stage, GOALS)
    for p in existing:
        o = p.GetAttribute(A_ORDER).Get()
        if o >= order:
            set_attr(p, A_ORDER, int(o) + 1)
    prim = UsdGeom.Xform.Define(stage, path).GetPrim()
    apply_api(prim, API)
    set_attr(prim, A_ORDER, int(order))
    _author_goal(prim, goal, frame)
    return prim


def move_goal(stage: Usd.Stage, prim_path: str, goal: Goal) -> Usd.Prim:
    """Replace position, heading, text, action, tolerance and target of an existing goal."""
    prim = stage.GetPrimAtPath(prim_path)
    if not has_api(prim, API):
        raise InputError(prim_path, "no goal prim at this path")
    if goal.target and not stage.GetPrimAtPath(goal.target):
        raise InputError(goal.target, "goal target prim does not exist")
    _author_goal(prim, goal, StageFrame.of(stage))
    return prim


def remove_goal(stage: Usd.Stage, prim_path: str) -> None:
    prim = stage.GetPrimAtPath(prim_path)
    if not has_api(prim, API):
        raise InputError(prim_path, "no goal prim at this path")
    stage.RemovePrim(prim.GetPath())
    _renumber(stage)


def clear_goals(stage: Usd.Stage) -> int:
    prims = goal_prims(stage)
    for p in prims:
        stage.RemovePrim(p.GetPath())
    return len(prims)


def _renumber(stage: Usd.Stage) -> None:
    for i, p in enumerate(goal_prims(stage)):
        set_attr(p, A_ORDER, i)


def _free_goal_path(stage: Usd.Stage) -> Sdf.Path:
    i = 0
    while stage.GetPrimAtPath(GOALS.AppendChild(f"Goal_{i:03d}")):
        i += 1
    return GOALS.AppendChild(f"Goal_{i:03d}")


def _author_goal(prim: Usd.Prim, goal: Goal, frame: StageFrame) -> None:
    """Author every value explicitly: a viewer without our plugin sees no schema fallbacks."""
    xf = UsdGeom.Xformable(prim)
    position = frame.from_internal(goal.position)
    xf.ClearXformOpOrder()
    xf.AddTranslateOp().Set(Gf.Vec3d(*position.tolist()))
    set_attr(prim, A_HEADING, goal.heading_deg)
    set_attr(prim, A_TOLERANCE, goal.tolerance_m)
    set_attr(prim, A_MAX_STEP, goal.max_step_m)
    set_attr(prim, A_TEXT, goal.text)
    set_attr(prim, A_ACTION, goal.action)
    schema_rel(prim, R_TARGET).SetTargets([Sdf.Path(goal.target)] if goal.target else [])
    _author_marker(prim, goal, frame)


def _author_marker(prim: Usd.Prim, goal: Goal, frame: StageFrame) -> None:
    """A small arrow along the heading so goals are visible in any viewer (purpose guide)."""
    stage = prim.GetStage()
    size = 0.25 / frame.meters_per_unit
    marker = UsdGeom.Xform.Define(stage, prim.GetPath().AppendChild(MARKER))
    marker.ClearXformOpOrder()
    if frame.up_axis == "Y":
        marker.AddRotateYOp().Set(goal.heading_deg)
    else:
        marker.AddRotateZOp().Set(goal.heading_deg)
    UsdGeom.Imageable(marker).CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    cone = UsdGeom.Cone.Define(stage, marker.GetPath().AppendChild("Arrow"))
    cone.CreateAxisAttr().Set(UsdGeom.Tokens.x)
    cone.CreateHeightAttr().Set(size)
    cone.CreateRadiusAttr().Set(size * 0.3)
    cone.CreateDisplayColorAttr().Set([Gf.Vec3f(1.0, 0.45, 0.1)])
    cone.CreateExtentAttr().Set(
        [Gf.Vec3f(-size / 2, -size * 0.3, -size * 0.3), Gf.Vec3f(size / 2, size * 0.3, size * 0.3)]
    )
    cone.ClearXformOpOrder()
    cone.AddTranslateOp().Set(Gf.Vec3d(size / 2, 0, 0))
