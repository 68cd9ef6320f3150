"""File helpers shared by every part: the one content hash of the project, and atomic publication."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from schemas.artifacts import PARTIAL_SUFFIX


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (logs and weights can be large)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def content_key(parts: Mapping[str, Any]) -> str:
    """The one definition of a job's identity: hex sha256 over the canonical JSON of everything that determines
    its output (parameters, and the content hashes of its inputs). `vptwin replay` stores it in each
    prediction log's PredictionInfo (`replay_key`); `vptwin bench` stores it in each step's stamp. A job whose
    stored key equals the key computed now, and whose outputs are whole, is done."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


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
