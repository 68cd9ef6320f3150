"""Shared fixtures: small synthetic episode logs written through the real writer."""

from __future__ import annotations

import vptwin_rt  # noqa: F401  (first: it pins numpy's CPU kernels before numpy loads)

# isort: split
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def frame_time(i: int, t0: int = 1_000_000_000, fps: float = 15.0) -> int:
    return t0 + round(i * 1e9 / fps)


def synthetic_frame(i: int, size: int = 32, seed: int = 0) -> np.ndarray:
    """A deterministic, per-frame distinct image (so decode errors would show)."""
    rng = np.random.default_rng(seed * 100_003 + i)
    return rng.integers(0, 256, (size, size, 3), dtype=np.uint8)


@dataclass
class FakeBytes:
    """A Zenoh payload or attachment, as a sample hands it over."""

    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class FakeSample:
    """A Zenoh sample for a node's or the recorder's decisions without a network."""

    key_expr: str
    payload: FakeBytes
    attachment: FakeBytes | None


def write_episode(path: Path, *, n: int = 20, size: int = 32, seeds: int = 0, family: str = "grasp_cup",
                  episode_id: str | None = None, outcome: str = "success") -> Path:
    from recorder import EpisodeWriter
    from schemas.records import EpisodeMeta, SeedParams

    meta = EpisodeMeta(episode_id or path.stem, family, placement="centre", split="train")
    with EpisodeWriter(path, meta) as w:
        for i in range(n):
            t = frame_time(i)
            w.add_frame(t, synthetic_frame(i, size))
            w.add_action(t, np.full(14, i * 0.01))
            w.add_joint_state(t, np.full(14, i * 0.01 - 0.005))
            for k in range(seeds):
                params = SeedParams(k, setting="measured-catalog", physics={"cup_mass": 0.1 + k}) if i == 0 else None
                w.add_seed_frame(k, t, synthetic_frame(i, size, seed=k + 1), params)
        w.meta.outcome = outcome
    return path


def vptwin_exe() -> list[str]:
    exe = Path(sys.executable).with_name("vptwin")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "vptwin_rt.cli"]


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*vptwin_exe(), *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


@pytest.fixture
def episode(tmp_path: Path) -> Path:
    return write_episode(tmp_path / "ep.mcap", seeds=3)


@pytest.fixture(scope="session")
def has_rerun_cli() -> bool:
    return shutil.which("rerun", path=str(Path(sys.executable).parent)) is not None
