"""A small on-disk cache of network features (real-data Inception / I3D features are costly on a CPU).

One `.npz` file per (extractor, frames) pair, named by a SHA-256 over the extractor's identity (network,
weights-file hash, preprocessing) and the frames' shape, dtype and bytes. Changing the weights, the
protocol or a single pixel gives a new key, so a stale entry is never read. Files are written to a temporary
name and renamed, so a crash leaves no half-written entry; an unreadable entry is recomputed.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


class FeatureCache:
    def __init__(self, directory: Path | str) -> None:
        self.directory = Path(directory).expanduser()

    @staticmethod
    def key(extractor_id: str, frames: np.ndarray) -> str:
        digest = hashlib.sha256()
        digest.update(extractor_id.encode())
        digest.update(f"|{frames.shape}|{frames.dtype.str}|".encode())
        digest.update(np.ascontiguousarray(frames).data)
        return digest.hexdigest()

    def path_for(self, key: str) -> Path:
        return self.directory / f"{key}.npz"

    def load(self, key: str) -> np.ndarray | None:
        path = self.path_for(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as stored:
                return stored["features"]
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            warnings.warn(f"ignoring unreadable feature-cache entry {path}: {exc}", stacklevel=2)
            return None

    def store(self, key: str, features: np.ndarray) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=self.directory, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as out:
                np.savez(out, features=features)
            os.replace(temporary, self.path_for(key))
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise

    def get_or_compute(
        self, extractor_id: str, frames: np.ndarray, compute: Callable[[np.ndarray], np.ndarray]
    ) -> np.ndarray:
        key = self.key(extractor_id, frames)
        cached = self.load(key)
        if cached is not None:
            return cached
        features = compute(frames)
        self.store(key, features)
        return features
