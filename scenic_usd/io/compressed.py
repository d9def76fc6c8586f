"""Read a file that may be gzip-compressed (``.bvh.gz``, ``.gait.gz``, ``.glb.gz``) as bytes.

The data folders store motion byte-for-byte inside gzip, so every reader takes both forms.
Compression is detected from the two magic bytes, not the name: a renamed file still reads.
A truncated or corrupt gzip stream is an ``InputError`` naming the file, never a traceback.
"""

from __future__ import annotations

import gzip
import os
import zlib
from pathlib import Path

from scenic_usd.errors import InputError

__all__ = ["read_bytes", "read_text", "is_gzip", "strip_gz"]

_MAGIC = b"\x1f\x8b"


def is_gzip(data: bytes) -> bool:
    return data[:2] == _MAGIC


def read_bytes(path: str | os.PathLike, what: str = "file") -> bytes:
    """The (decompressed) bytes of ``path``."""
    where = os.fspath(path)
    try:
        raw = Path(where).read_bytes()
    except OSError as e:
        raise InputError(where, f"cannot read {what}: {e.strerror or e}") from None
    if not is_gzip(raw):
        return raw
    try:
        return gzip.decompress(raw)
    except (OSError, EOFError, zlib.error) as e:
        raise InputError(where, f"corrupt or truncated gzip ({e})") from None


def read_text(path: str | os.PathLike, what: str = "file") -> str:
    """The (decompressed) text of ``path``, UTF-8 with replacement; CRLF is left to ``splitlines``."""
    return read_bytes(path, what).decode("utf-8", errors="replace")


def strip_gz(name: str) -> str:
    """``walk.bvh.gz`` -> ``walk.bvh``; other names unchanged."""
    return name[:-3] if name.lower().endswith(".gz") else name
