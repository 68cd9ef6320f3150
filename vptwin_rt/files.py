"""File helpers shared by every part: the one content hash of the project, and atomic publication."""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

from schemas.artifacts import PARTIAL_SUFFIX


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (logs and weights can be large)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a `.partial` name beside `path` to write to; on success it replaces `path` in one rename, on any
    error or interrupt it is removed, so a reader never sees a half-written report, plot or USD twin."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}{PARTIAL_SUFFIX}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
