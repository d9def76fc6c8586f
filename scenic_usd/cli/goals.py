"""``scenic-usd goals add|list|move|remove|clear``: edit the goal list of a stage in place.

Coordinates on the command line are always metres with Z up, whatever the stage's own units
and up axis (they are converted on write and read). The stage file is rewritten atomically and
only after every argument has been checked, so a bad call leaves it untouched.
"""

from __future__ import annotations

import json

import click

from scenic_usd.errors import InputError
from scenic_usd.goal import DEFAULT_MAX_STEP_M, DEFAULT_TOLERANCE_M, Goal
from scenic_usd.stage import goals as stage_goals
from scenic_usd.stage.contract import open_stage, save_stage


def parse_xyz(text: str, where: str = "--at") -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(where, f"expected X,Y,Z in metres, got {text!r}") from None
    if len(values) != 3:
        raise InputError(where, f"expected X,Y,Z in metres, got {text!r}")
    return values


@click.group()
def goals():
    """Add, list, move, remove or clear the goals of a stage.

    \b
    Example:
      scenic-usd goals add room.usda --at 2,1,0 --heading 90 --text "walk to the sofa" \\
          --action sit --target /World/Scene/Geometry/sofa
      scenic-usd goals list room.usda
    """


def _goal_options(f):
    f = click.option("--target", default="", help="Prim the action is about, e.g. /World/Scene/Geometry/sofa.")(f)
    f = click.option("--action", default="", help="Action on arrival: walk, sit, lie, ...")(f)
    f = click.option("--tolerance", type=float, default=DEFAULT_TOLERANCE_M, show_default=True,
                     help="Arrival radius in metres.")(f)
    f = click.option("--max-step", "max_step", type=float, default=DEFAULT_MAX_STEP_M, show_default=True,
                     help="Highest step (m) the planned path to this goal may take; raise it for "
                          "'climb onto the box'.")(f)
    f = click.option("--text", default="a person walks forward", show_default=True,
                     help="Text prompt for the motion on the way to this goal.")(f)
    f = click.option("--heading", type=float, default=0.0, show_default=True,
                     help="Facing on arrival, degrees counter-clockwise from +X.")(f)
    f = click.option("--at", "at", required=True, help="Goal position X,Y,Z in metres (Z up).")(f)
    f = click.option("--snap", is_flag=True, help="Move Z onto the walkable surface below the point.")(f)
    return f


def _build_goal(stage, at, heading, text, tolerance, action, target, snap, max_step=DEFAULT_MAX_STEP_M) -> Goal:
    position = parse_xyz(at)
    if snap:
        from scenic_usd.stage.surface import snap_to_surface

        position = snap_to_surface(stage, position)
    return Goal(position=position, heading_deg=heading, text=text, action=action,
                tolerance_m=tolerance, target=target, max_step_m=max_step, name="--at")


@goals.command("add")
@click.argument("stage_path", metavar="STAGE")
@_goal_options
@click.option("--order", type=int, default=None, help="Insert at this position (default: append).")
def add(stage_path, at, heading, text, tolerance, max_step, action, target, snap, order):
    """Append a goal (or insert it with --order).

    \b
    Example:
      scenic-usd goals add stairs.usda --at 4,0,0 --heading 0 --text "walk upstairs" --snap
    """
    stage = open_stage(stage_path)
    goal = _build_goal(stage, at, heading, text, tolerance, action, target, snap, max_step)
    prim = stage_goals.add_goal(stage, goal, order=order)
    save_stage(stage)
    click.echo(f"added {prim.GetPath()}")


@goals.command("move")
@click.argument("stage_path", metavar="STAGE")
@click.argument("prim_path", metavar="GOAL_PRIM")
@_goal_options
def move(stage_path, prim_path, at, heading, text, tolerance, max_step, action, target, snap):
    """Replace position, heading, text and action of an existing goal.

    \b
    Example:
      scenic-usd goals move stairs.usda /World/Goals/Goal_001 --at 5,0,0 --text "hop"
    """
    stage = open_stage(stage_path)
    goal = _build_goal(stage, at, heading, text, tolerance, action, target, snap, max_step)
    stage_goals.move_goal(stage, prim_path, goal)
    save_stage(stage)
    click.echo(f"moved {prim_path}")


@goals.command("remove")
@click.argument("stage_path", metavar="STAGE")
@click.argument("prim_path", metavar="GOAL_PRIM")
def remove(stage_path, prim_path):
    """Remove one goal; the others keep their order.

    \b
    Example:
      scenic-usd goals remove stairs.usda /World/Goals/Goal_001
    """
    stage = open_stage(stage_path)
    stage_goals.remove_goal(stage, prim_path)
    save_stage(stage)
    click.echo(f"removed {prim_path}")


@goals.command("clear")
@click.argument("stage_path", metavar="STAGE")
def clear(stage_path):
    """Remove every goal.

    \b
    Example:
      scenic-usd goals clear stairs.usda
    """
    stage = open_stage(stage_path)
    n = stage_goals.clear_goals(stage)
    save_stage(stage)
    click.echo(f"removed {n} goals")


@goals.command("list")
@click.argument("stage_path", metavar="STAGE")
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
def list_cmd(stage_path, as_json):
    """List the goals in visiting order (metres, Z up).

    \b
    Example:
      scenic-usd goals list stairs.usda --json
    """
    found = stage_goals.read_goals(open_stage(stage_path))
    if as_json:
        click.echo(json.dumps([g.to_dict() for g in found], indent=2))
        return
    for i, g in enumerate(found):
        x, y, z = g.position
        click.echo(f"{i}: {g.name} ({x:.3f}, {y:.3f}, {z:.3f}) heading {g.heading_deg:g} \"{g.text}\""
                   + (f" action {g.action}" if g.action else ""))
