"""``scenic_usd.convert``: a scene source in, a contract stage with a baked surface field out.

The in-process API behind ``scenic-usd convert`` and ``scenic-usd batch convert``, so both
detect formats, read converter options, cache and write the same way. The output is skipped
when the stage there records the hash of the same input bytes, converter config, goals, start
and cell size (``scenic:scene:contentHash``); it is written atomically otherwise.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from scenic_usd import converters
from scenic_usd.errors import InputError
from scenic_usd.goal import Goal, parse_goal_option
from scenic_usd.stage.character import CharacterStart
from scenic_usd.stage.contract import USD_SUFFIXES
from scenic_usd.stage.scene_writer import DEFAULT_CELL_M, WriteOptions, write_scene_stage


@dataclass
class ConvertResult:
    output: Path
    format: str
    key: str  # the content hash recorded in the stage
    skipped: bool  # the output was already up to date


def convert(
    source: str | os.PathLike,
    output: str | os.PathLike,
    *,
    fmt: str | None = None,
    goals: Sequence[Goal] = (),
    start: CharacterStart | None = None,
    cell: float = DEFAULT_CELL_M,
    options: Sequence[str] = (),
    trust_pickle: bool = False,
    force: bool = False,
    log: Callable[[str], None] | None = None,
) -> ConvertResult:
    """Convert ``source`` into the stage ``output`` unless it is up to date (``force`` redoes it).

    ``options`` are the converter's ``key=value`` pairs (``--option``); ``log`` receives one
    line before the (possibly long) read.
    """
    src, out = Path(source), Path(output)
    if out.suffix.lower() not in USD_SUFFIXES:
        raise InputError(out, f"output must end in one of {', '.join(USD_SUFFIXES)}")
    if not (0.005 <= cell <= 1.0):
        raise InputError("--cell", "must be between 0.005 and 1 metre")
    cls = converters.get(fmt) if fmt else converters.detect(src)
    if not src.exists():
        raise InputError(src, "no such file or folder")
    config = converter_options(cls, options)
    if trust_pickle:
        if not hasattr(config, "trust_pickle"):
            raise InputError("--trust-pickle", f"the {cls.name} format reads no pickles")
        config.trust_pickle = True
    converter = cls(config)
    key = options_key(converter.cache_key(src), goals, start, cell)
    if not force and up_to_date(out, key):
        return ConvertResult(out, cls.name, key, skipped=True)
    if log:
        log(f"reading {src} as {cls.name} ...")
    data = converter.read(src)
    data.goals.extend(goals)
    write_scene_stage(data, out, WriteOptions(cell_m=cell, start=start, content_hash=key))
    return ConvertResult(out, cls.name, key, skipped=False)


def collect_goals(goals_file: str | os.PathLike | None, goal_specs: Sequence[str]) -> list[Goal]:
    """The goals of ``--goals FILE`` followed by each ``--goal X,Y,Z,HEADING,"text"``."""
    found = read_goals_file(goals_file) if goals_file else []
    return found + [parse_goal_option(g) for g in goal_specs]


def read_goals_file(path: str | os.PathLike) -> list[Goal]:
    """``goals.json``: a list of goals, or {"goals": [...]}; each {position, heading_deg, text, ...}."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(p, "no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(p, f"not valid JSON ({exc})") from None
    items = data.get("goals") if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise InputError(p, "expected a list of goals or {\"goals\": [...]}")
    for i, g in enumerate(items):
        if not isinstance(g, dict):
            raise InputError(p, f"goal {i} is not an object")
    return [Goal.from_dict(g, where=f"{p}: goal {i}") for i, g in enumerate(items)]


def parse_start(text: str) -> CharacterStart:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise InputError("--start", f"expected X,Y,Z,HEADING_DEG, got {text!r}")
    return CharacterStart(position=tuple(values[:3]), heading_deg=values[3])


def converter_options(cls, pairs: Sequence[str]):
    """``key=value`` pairs into the converter's Config dataclass, typed by its fields."""
    import dataclasses
    import types
    import typing

    hints = typing.get_type_hints(cls.Config)
    names = [f.name for f in dataclasses.fields(cls.Config)]
    values = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or key not in names:
            raise InputError("--option", f"{pair!r}: {cls.name} options are {', '.join(names) or 'none'}")
        hint = hints[key]
        is_union = isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union
        kinds = list(typing.get_args(hint)) if is_union else [hint]
        values[key] = _coerce(raw, kinds, pair)
    return cls.Config(**values)


def _coerce(raw: str, kinds: list, pair: str):
    import typing

    if type(None) in kinds and raw.lower() in ("none", ""):
        return None
    kinds = [k for k in kinds if k is not type(None)]
    for kind in kinds:
        if kind is bool:
            if raw.lower() in ("1", "true", "yes", "0", "false", "no"):
                return raw.lower() in ("1", "true", "yes")
            continue
        if kind in (int, float, str):
            try:
                return kind(raw)
            except ValueError:
                continue
        if kind is tuple or typing.get_origin(kind) is tuple:
            try:
                return tuple(float(v) for v in raw.split(","))
            except ValueError:
                continue
    raise InputError("--option", f"{pair!r}: expected {' or '.join(getattr(k, '__name__', str(k)) for k in kinds)}")


def options_key(key: str, goal_list: Sequence[Goal], start: CharacterStart | None, cell: float) -> str:
    """The converter's input hash extended by what the writer adds (goals, start, cell)."""
    extra = json.dumps([[g.to_dict() for g in goal_list], start.to_dict() if start else None, cell], sort_keys=True)
    return hashlib.sha256((key + extra).encode()).hexdigest()


def up_to_date(out: Path, key: str) -> bool:
    """Whether the stage at ``out`` records ``key`` as the hash of what made it."""
    if not out.exists():
        return False
    from pxr import Sdf

    from scenic_usd.stage.contract import SCENE
    from scenic_usd.stage.scene import A_HASH

    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(out))
    except Exception:
        return False
    spec = layer.GetAttributeAtPath(SCENE.AppendProperty(A_HASH)) if layer else None
    return bool(spec) and spec.default == key
