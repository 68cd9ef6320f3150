"""The robot-driver interface: what a physical bimanual rig's driver and the proxy-real world both provide."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from vptwin_rt.world.families import Layout


@dataclass
class Observation:
    """One 15 Hz tick: the third-view frame, the measured 14-D joint state and its time stamp.

    `object_poses` is (names, positions (n, 3), quaternions wxyz (n, 4)) where the driver can measure them
    (the proxy-real world's ground truth; a motion-capture rig); None on a plain robot.
    """

    frame: np.ndarray  # (H, W, 3) uint8
    joint_state: np.ndarray  # (14,) float
    time_ns: int
    object_poses: tuple[list[str], np.ndarray, np.ndarray] | None = None


@runtime_checkable
class RobotDriver(Protocol):
    """reset to a layout, take 14-D joint-position actions at 15 Hz, close."""

    def reset(self, layout: Layout, seed: int | None = None) -> Observation: ...

    def step(self, action14: np.ndarray) -> Observation: ...

    def close(self) -> None: ...
