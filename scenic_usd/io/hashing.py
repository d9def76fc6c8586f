"""Content hashes of files, streamed in 1 MiB blocks (weights and scans do not fit in memory twice)."""

from __future__ import annotations

import hashlib
import os


def update_with_file(h, path: str | os.PathLike) -> None:
    """Feed the bytes of ``path`` into the hash object ``h``."""
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    update_with_file(h, path)
    return h.hexdigest()
