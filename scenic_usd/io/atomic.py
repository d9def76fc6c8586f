"""Write files so that readers never see half of one: write a temporary sibling, then rename.

``os.replace`` is atomic on POSIX and Windows when both paths are on one file system, which a
sibling in the same folder guarantees.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` with the same suffix; rename it into place on
    success, delete it on any exception (including KeyboardInterrupt)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Same suffix so that format-by-extension writers (USD, numpy) pick the right format.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 (and some writers recreate the file): give it the permissions a
        # plain open() would have had.
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def staging_dir(parent: str | os.PathLike, prefix: str = ".staging.") -> Path:
    """A new empty folder in ``parent`` to fill and then rename into place, with the permissions
    ``mkdir`` would give it (``tempfile.mkdtemp`` makes it 0700: renamed into a shot, a render
    farm or another artist could not open what is inside)."""
    path = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(path, 0o777 & ~_umask())
    return path


def publish_dir(staging: str | os.PathLike, target: str | os.PathLike) -> bool:
    """Rename the filled ``staging`` folder to ``target`` (a name from its content's hash), or,
    when ``target`` already exists (the same content, written before), drop the staged copy.
    True when this call created ``target`` (so a failure before the caller's commit point may
    remove it: nothing refers to it yet)."""
    if Path(target).exists():
        shutil.rmtree(staging)
        return False
    os.replace(staging, target)
    return True


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def savez_atomic(path: str | os.PathLike, /, **arrays) -> Path:
    """``np.savez`` (uncompressed, so ``np.load(mmap_mode=...)`` can map its members) of ``arrays``
    to ``path``, atomically. It writes through an open file, so numpy appends no ``.npz``: the
    file is ``path`` whatever its suffix. Returns ``path``."""
    import numpy as np

    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return path
