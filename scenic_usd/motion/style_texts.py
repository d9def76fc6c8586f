"""Content x style labels and texts for stylised motion (Bandai Namco Research datasets 1 and 2).

A Bandai file is named ``dataset-<N>_<content>_<style>_<take>`` (hyphens inside the fields,
never underscores), with a ``<stem>.json`` such as ``{"content": 6, "style": 11}`` holding the
0-based lines of ``cfg/content_label.txt`` / ``cfg/style_label.txt``; the two agree in every
file (data README), and ``bandai_fields`` checks that they do when the json is there.

* ``CONTENTS``: content -> (class, verb phrase, gerund phrase). The class is one of
  ``labels.LABELS`` (walk, run, turn, wave, or "other" for bows, punches, dances...).
* ``STYLES``: style -> (canonical style, adjective, adverbial). Synonyms of the two datasets
  share a canonical name (old/elderly, tired/exhausted, masculinity/masculine) so statistics
  and text conditioning see one style.
* ``style_texts(content, style)``: the phrasings of one pair, e.g. "a person walks backwards
  proudly", "a proud person walks backwards", "walking backwards proudly"; the plain style
  ``normal`` gives unstyled sentences. A clip takes one of them, chosen by an rng seeded from
  its path, so rebuilds give the same texts and different takes different phrasings.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from scenic_usd.errors import InputError

__all__ = ["CONTENTS", "STYLES", "bandai_fields", "style_texts", "canonical_style"]

# content -> (class, "a person <verb phrase>", "<gerund phrase>")
CONTENTS: dict[str, tuple[str, str, str]] = {
    "walk": ("walk", "walks forward", "walking forward"),
    "run": ("run", "runs forward", "running forward"),
    "dash": ("run", "dashes forward", "dashing forward"),
    "walk-back": ("walk", "walks backwards", "walking backwards"),
    "walk-left": ("walk", "walks sideways to the left", "walking sideways to the left"),
    "walk-right": ("walk", "walks sideways to the right", "walking sideways to the right"),
    "walk-turn-left": ("turn", "walks and turns left", "walking and turning left"),
    "walk-turn-right": ("turn", "walks and turns right", "walking and turning right"),
    "bow": ("other", "bows", "bowing"),
    "bye": ("wave", "waves goodbye", "waving goodbye"),
    "byebye": ("wave", "waves goodbye with both hands", "waving goodbye with both hands"),
    "wave-both-hands": ("wave", "waves both hands", "waving both hands"),
    "wave-left-hand": ("wave", "waves the left hand", "waving the left hand"),
    "wave-right-hand": ("wave", "waves the right hand", "waving the right hand"),
    "guide": ("other", "gestures to show someone the way", "showing someone the way"),
    "respond": ("other", "responds with a gesture", "responding with a gesture"),
    "call": ("other", "calls someone over", "calling someone over"),
    "raise-up-both-hands": ("other", "raises both hands", "raising both hands"),
    "raise-up-left-hand": ("other", "raises the left hand", "raising the left hand"),
    "raise-up-right-hand": ("other", "raises the right hand", "raising the right hand"),
    "punch": ("other", "punches", "punching"),
    "kick": ("other", "kicks", "kicking"),
    "slash": ("other", "slashes with a sword", "slashing with a sword"),
    "dance-short": ("other", "dances", "dancing"),
    "dance-long": ("other", "dances", "dancing"),
}

# style -> (canonical style, adjective for "a/an <adj> person", adverbial after the verb)
STYLES: dict[str, tuple[str, str, str]] = {
    "normal": ("normal", "", ""),
    "happy": ("happy", "happy", "happily"),
    "sad": ("sad", "sad", "sadly"),
    "angry": ("angry", "angry", "angrily"),
    "proud": ("proud", "proud", "proudly"),
    "not-confident": ("not-confident", "timid", "without confidence"),
    "masculinity": ("masculine", "masculine", "in a masculine way"),
    "masculine": ("masculine", "masculine", "in a masculine way"),
    "feminine": ("feminine", "feminine", "in a feminine way"),
    "childish": ("childish", "childish", "like a child"),
    "old": ("elderly", "elderly", "like an elderly person"),
    "elderly": ("elderly", "elderly", "like an elderly person"),
    "tired": ("exhausted", "exhausted", "like an exhausted person"),
    "exhausted": ("exhausted", "exhausted", "like an exhausted person"),
    "active": ("active", "energetic", "energetically"),
    "youthful": ("youthful", "youthful", "in a youthful way"),
    "musical": ("musical", "theatrical", "like in a musical"),
    "giant": ("giant", "giant", "like a giant"),
    "chimpira": ("chimpira", "thuggish", "like a street thug"),
}

_NAME = re.compile(r"^dataset-(\d)_([a-z-]+)_([a-z-]+)_(\d{3})$")


def canonical_style(style: str) -> str:
    return STYLES[style][0] if style in STYLES else style


def _cfg_line(cfg: Path, index) -> str | None:
    try:
        lines = cfg.read_text(encoding="utf-8").split()
        return lines[int(index)].split("_", 1)[1]
    except (OSError, IndexError, ValueError, TypeError):
        return None


def bandai_fields(path: str | os.PathLike) -> dict:
    """{"dataset", "content", "style", "take"} of a Bandai file (``.bvh`` or ``.bvh.gz``).

    InputError for a name outside the scheme, an unknown content or style, or a ``.json``
    label that disagrees with the name.
    """
    p = Path(path)
    stem = p.name.split(".")[0]
    m = _NAME.match(stem)
    if not m:
        raise InputError(p, "not a Bandai Namco file name (dataset-N_<content>_<style>_<take>)")
    ds, content, style, take = m.groups()
    if content not in CONTENTS:
        raise InputError(p, f"unknown Bandai content {content!r}")
    if style not in STYLES:
        raise InputError(p, f"unknown Bandai style {style!r}")
    label = p.parent / f"{stem}.json"
    if label.is_file():
        try:
            ids = json.loads(label.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(label, f"unreadable label file ({e})") from None
        cfg = p.parent.parent / "cfg"
        for key, want in (("content", content), ("style", style)):
            got = _cfg_line(cfg / f"{key}_label.txt", ids.get(key))
            if got is not None and got != want:
                raise InputError(label, f"{key} {got!r} disagrees with the file name ({want!r})")
    return {"dataset": int(ds), "content": content, "style": canonical_style(style), "take": int(take),
            "class": CONTENTS[content][0]}


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def style_texts(content: str, style: str) -> tuple[str, ...]:
    """The phrasings of a content in a style (a style of "normal" gives unstyled ones)."""
    _, verb, gerund = CONTENTS[content]
    _, adj, adv = STYLES.get(style, (style, style, f"in a {style} way"))
    if not adj:
        return (f"a person {verb}", f"someone {verb}", gerund, f"a person is {gerund}")
    return (f"a person {verb} {adv}", f"{_article(adj)} {adj} person {verb}", f"someone {verb} {adv}",
            f"{gerund} {adv}")


def stand_texts(style: str) -> tuple[str, ...]:
    """Standing still in a style (the frames before and after a stylised walk)."""
    _, adj, adv = STYLES.get(style, (style, style, f"in a {style} way"))
    if not adj:
        return ("a person stands still", "standing in place")
    return (f"{_article(adj)} {adj} person stands still", f"a person stands {adv}")
