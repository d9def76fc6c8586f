"""Rebuild the shipped sample stages from their specs with the scenic-usd CLI.

    python samples/make_samples.py              # every sample
    python samples/make_samples.py room         # only the named ones (stairs, flat, rough, room, sit_room)
    python samples/make_samples.py --no-room    # all but the room

Each sample is made by the same commands a user would type, so the samples double as an
end-to-end check of ``convert`` and ``goals``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from scenic_usd.cli.main import main as scenic

HERE = Path(__file__).resolve().parent
SPECS = HERE / "specs"


def run(*args: str) -> None:
    try:
        scenic([str(a) for a in args])
    except SystemExit as exc:
        if exc.code:
            raise


def make_stairs() -> None:
    out = HERE / "stairs.usda"
    run("convert", SPECS / "stairs.json", "-o", out, "--force", "--start", "-3.0,0,0,0",
        "--goal", '0.0,0,1.02,0,"walk upstairs"',
        "--goal", '3.0,0,0,0,"walk down the stairs like a zombie"')


def make_flat() -> None:
    out = HERE / "flat.usda"
    run("convert", SPECS / "flat.json", "-o", out, "--force", "--start", "-2.5,0,0,0",
        "--goal", '0,0,0,0,"a person walks forward"',
        "--goal", '2.0,1.5,0,90,"a person walks forward"')


def make_rough() -> None:
    out = HERE / "rough.usda"
    run("convert", SPECS / "rough.json", "-o", out, "--force", "--start", "-3.0,-2.5,0,45")
    run("goals", "add", out, "--at", "0,0,0", "--heading", "45", "--text", "a person walks forward", "--snap")
    run("goals", "add", out, "--at", "2.5,-1.5,0", "--heading", "-30", "--text", "a person runs", "--snap")
    run("goals", "add", out, "--at", "3.0,2.5,0", "--heading", "90", "--text", "crouch and walk slowly", "--snap")


def make_room() -> None:
    from room import GOALS, SIT, SOFA, START, object_path, write_room_replica

    out = HERE / "room.usda"
    with tempfile.TemporaryDirectory() as tmp:
        write_room_replica(Path(tmp) / "room_0")
        cwd = os.getcwd()
        os.chdir(tmp)  # so the stage records the source as "room_0", not a temporary path
        try:
            run("convert", "room_0", "-o", out, "--force", "--start", ",".join(f"{v:g}" for v in START))
        finally:
            os.chdir(cwd)
    for x, y, heading, text in GOALS:
        run("goals", "add", out, "--at", f"{x:g},{y:g},0", "--heading", f"{heading:g}", "--text", text, "--snap")
    x, y, heading, text = SIT
    run("goals", "add", out, "--at", f"{x:g},{y:g},0", "--heading", f"{heading:g}", "--text", text,
        "--action", "sit", "--target", object_path(SOFA), "--snap")


def make_sit_room(out: Path = HERE / "sit_room.usda") -> None:
    """The sit / lie room: walk in, sit on the chair, stand up and walk, lie on the sofa. The
    sit and lie goals stand on the seat (its centre at seat height, no --snap) and name the
    chair's and the sofa's prims, as the converter labels them, as their targets."""
    from sit_room import GOALS, NAME, START, object_path, write_sit_room_replica

    out = Path(out).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        write_sit_room_replica(Path(tmp) / NAME)
        cwd = os.getcwd()
        os.chdir(tmp)  # so the stage records the source as "sit_room", not a temporary path
        try:
            run("convert", NAME, "-o", out, "--force", "--start", ",".join(f"{v:g}" for v in START))
        finally:
            os.chdir(cwd)
    for x, y, z, heading, text, action, target in GOALS:
        at = ["--at", f"{x:g},{y:g},{z:g}", "--heading", f"{heading:g}", "--text", text]
        if action:
            run("goals", "add", out, *at, "--action", action, "--target", object_path(target))
        else:
            run("goals", "add", out, *at, "--snap")


SAMPLES = {"stairs": make_stairs, "flat": make_flat, "rough": make_rough, "room": make_room,
           "sit_room": make_sit_room}


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    names = [a for a in sys.argv[1:] if not a.startswith("-")] or list(SAMPLES)
    unknown = sorted(set(names) - set(SAMPLES))
    if unknown:
        sys.exit(f"error: no sample {', '.join(unknown)}; the samples are {', '.join(SAMPLES)}")
    for name in names:
        if not (name == "room" and "--no-room" in sys.argv):
            SAMPLES[name]()
