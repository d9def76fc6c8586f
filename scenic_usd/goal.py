"""The goal value type: where the character should go, facing which way, moving how.

USD-free so the generator, the dataset tools and the converters share it; the stage layer
(``scenic_usd.stage.goals``) reads and writes it as ``ScenicGoalAPI`` prims.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from scenic_usd.errors import InputError

DEFAULT_TOLERANCE_M = 0.3
DEFAULT_MAX_STEP_M = 0.25  # the planner's step height: stairs yes, tables and boxes no


@dataclass(frozen=True)
class Goal:
    """A sub-goal in internal coordinates (metres, Z up).

    ``heading_deg`` is the facing direction in the ground plane, counter-clockwise from +X.
    ``text`` describes the motion on the way *to* this goal ("walk upstairs like a zombie").
    """

    position: tuple[float, float, float]
    heading_deg: float = 0.0
    text: str = "a person walks forward"
    action: str = ""
    tolerance_m: float = DEFAULT_TOLERANCE_M
    target: str = ""  # prim path of an object the action is about (a sofa to sit on)
    max_step_m: float = DEFAULT_MAX_STEP_M  # highest step the planned path to this goal may take
    name: str = field(default="", compare=False)

    def __post_init__(self):
        where = self.name or "goal"
        if len(self.position) != 3 or not all(math.isfinite(float(v)) for v in self.position):
            raise InputError(where, f"position must be 3 finite numbers, got {self.position!r}")
        if not math.isfinite(float(self.heading_deg)):
            raise InputError(where, f"heading must be a finite number, got {self.heading_deg!r}")
        if not (float(self.tolerance_m) > 0 and math.isfinite(float(self.tolerance_m))):
            raise InputError(where, f"tolerance must be a positive number of metres, got {self.tolerance_m!r}")
        if not isinstance(self.text, str) or not self.text.strip():
            raise InputError(where, "text prompt is empty")
        object.__setattr__(self, "position", tuple(float(v) for v in self.position))
        object.__setattr__(self, "heading_deg", float(self.heading_deg))
        object.__setattr__(self, "tolerance_m", float(self.tolerance_m))
        if not (float(self.max_step_m) > 0 and math.isfinite(float(self.max_step_m))):
            raise InputError(where, f"max step must be a positive number of metres, got {self.max_step_m!r}")
        object.__setattr__(self, "max_step_m", float(self.max_step_m))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "position": list(self.position),
            "heading_deg": self.heading_deg,
            "text": self.text,
            "action": self.action,
            "tolerance_m": self.tolerance_m,
            "target": self.target,
            "max_step_m": self.max_step_m,
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "goal") -> "Goal":
        try:
            return cls(
                position=tuple(d["position"]),
                heading_deg=float(d.get("heading_deg", d.get("heading", 0.0))),
                text=str(d.get("text", "a person walks forward")),
                action=str(d.get("action", "")),
                tolerance_m=float(d.get("tolerance_m", DEFAULT_TOLERANCE_M)),
                target=str(d.get("target", "")),
                max_step_m=float(d.get("max_step_m", DEFAULT_MAX_STEP_M)),
                name=str(d.get("name", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(where, f"malformed goal {d!r}: {exc}") from None


def parse_goal_option(text: str, where: str = "--goal") -> Goal:
    """Parse the CLI form ``X,Y,Z,HEADING_DEG,"text"`` (the text may contain commas)."""
    parts = text.split(",", 4)
    if len(parts) < 4:
        raise InputError(where, f"expected X,Y,Z,HEADING_DEG[,TEXT], got {text!r}")
    try:
        x, y, z, h = (float(p) for p in parts[:4])
    except ValueError:
        raise InputError(where, f"expected numbers in X,Y,Z,HEADING_DEG, got {text!r}") from None
    prompt = parts[4].strip().strip('"').strip("'") if len(parts) == 5 else "a person walks forward"
    return Goal(position=(x, y, z), heading_deg=h, text=prompt)
