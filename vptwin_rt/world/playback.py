"""`ReplayDriver`: a recorded episode log played back as if it were the robot (`vptwin up --robot replay
--replay-log LOG`), for dry runs of the whole stack without a rig.

Observations are the log's camera frames at their own times, in order, each with the joint state measured at
or last before it (the first one for frames older than every joint state) and, where the log has them, the
object poses at or last before it. `reset` gives the first frame, each `step` the next. Commands are taken and
not acted on (the safety layer in front checks each one against the replayed joint state, as on a rig);
`commands` keeps what arrived. Past the log's last frame the driver holds it, its clock going on one 1/15 s tick
per step, and says so once: a chunk longer than the recording still runs to its end.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from replay import open_log
from schemas import topics
from vptwin_rt.errors import VPTwinError
from vptwin_rt.world.driver import Observation
from vptwin_rt.world.families import Layout
from vptwin_rt.world.safety import TICK_S

TICK_NS = round(TICK_S * 1e9)


def _at_or_before(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the last of `times` at or before each of `t` (0 where none is)."""
    return np.maximum(np.searchsorted(times, t, side="right") - 1, 0)


class ReplayDriver:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        with open_log(self.path) as log:
            self.meta = log.meta
            self.times, self.frames = log.frames()
            if not len(self.times):
                raise VPTwinError(f"replay: {self.path} has no camera frames to play")
            tq, q = log.joint_states()
            if not len(tq):
                raise VPTwinError(f"replay: {self.path} has no joint states to play")
            self.joints = np.asarray(q, float)[_at_or_before(tq, self.times)]
            self.poses = None
            if topics.OBJECT_POSES.name in log.channels:
                tp, names, pos, quat = log.object_poses()
                at = _at_or_before(tp, self.times)
                self.poses = [(names, pos[i], quat[i]) for i in at]
        self.commands: list[np.ndarray] = []
        self.i = 0

    def reset(self, layout: Layout, seed: int | None = None) -> Observation:
        if layout.family != self.meta.family:
            raise VPTwinError(f"replay: {self.path.name} is a {self.meta.family} episode; the trial asks for "
                              f"{layout.family}")
        if (layout.placement, layout.variant) != (self.meta.placement, self.meta.variant):
            print(f"replay: {self.path.name} was recorded at {self.meta.placement} ({self.meta.variant}); the trial "
                  f"asks for {layout.placement} ({layout.variant}): the frames show the recording", file=sys.stderr,
                  flush=True)
        self.i, self.commands = 0, []
        return self._observe()

    def step(self, action14: np.ndarray) -> Observation:
        self.commands.append(np.array(action14, float))
        self.i += 1
        if self.i == len(self.times):
            print(f"replay: end of {self.path.name} after {len(self.times)} frames; holding its last frame",
                  file=sys.stderr, flush=True)
        return self._observe()

    def _observe(self) -> Observation:
        last = len(self.times) - 1
        k = min(self.i, last)
        t = int(self.times[k]) + max(self.i - last, 0) * TICK_NS
        return Observation(self.frames[k], self.joints[k].copy(), t, None if self.poses is None else self.poses[k])

    def close(self) -> None:
        pass  # everything was read at construction
