"""Scene colours by semantic class, so a preview tells the floor from the furniture on it.

A class name (``UsdSemantics`` label: Replica's "coffee table", Matterport's "kitchen_cabinet",
mpcat40's "chest_of_drawers", the terrains' "stairs") is matched to a group by its words,
the last word first (the head noun of an English compound: a "table lamp" is a lamp, a
"coffee table" a table). Walkable surfaces get a neutral light tone, walls and other
structure a pale one, each furniture group its own saturated colour (none close to the
previewer's blue body, orange goals and path or magenta trajectory); a labelled class that
no group knows is grey.
"""

from __future__ import annotations

Color = tuple[float, float, float]

FLOOR: Color = (0.80, 0.78, 0.73)
STRUCTURE: Color = (0.93, 0.92, 0.89)
UNKNOWN: Color = (0.58, 0.58, 0.58)

GROUPS: tuple[tuple[str, Color, frozenset[str]], ...] = tuple(
    (name, color, frozenset(words.split()))
    for name, color, words in (
        ("floor", FLOOR, "floor ground terrain stairs stair steps step slope ramp rug carpet mat landing"),
        ("structure", STRUCTURE, "wall ceiling column beam pillar door window blinds curtain railing "
                                 "board panel frame doorframe"),
        ("table", (0.12, 0.62, 0.55), "table desk counter worktop nightstand island"),
        ("sofa", (0.55, 0.30, 0.78), "sofa couch armchair seating cushion pillow ottoman"),
        ("chair", (0.93, 0.76, 0.10), "chair stool bench"),
        ("bed", (0.86, 0.33, 0.30), "bed mattress crib"),
        ("storage", (0.55, 0.36, 0.18), "cabinet cupboard wardrobe closet shelf shelves shelving bookshelf "
                                        "bookcase dresser drawers drawer chest sideboard"),
        ("appliance", (0.28, 0.33, 0.42), "tv monitor screen appliance appliances fridge refrigerator oven "
                                          "stove microwave sink toilet bathtub tub shower washer fireplace "
                                          "lamp light lighting chandelier"),
        ("plant", (0.36, 0.66, 0.22), "plant plants tree flower flowers"),
        ("obstacle", (0.60, 0.60, 0.16), "box boxes obstacle obstacles crate"),
    )
)


def class_group(label: str) -> str | None:
    """The group name of a class label ("Coffee_Table" -> "table"), or None when no group knows it."""
    words = label.lower().replace("_", " ").replace("-", " ").replace("/", " ").split()
    for w in reversed(words):
        for name, _, vocab in GROUPS:
            if w in vocab or (w.endswith("s") and w[:-1] in vocab):
                return name
    return None


def class_color(label: str) -> Color:
    """Display colour of a class label (grey when no group knows it)."""
    group = class_group(label)
    return next((c for name, c, _ in GROUPS if name == group), UNKNOWN)
