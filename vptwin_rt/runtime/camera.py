"""The camera node's capture: OpenCV (`cv2.VideoCapture`) from a device index, a video file or a stream URL, or a
RealSense camera (`world/realsense.py`, the `realsense` extra), publishing the camera channel at the rig's 15 Hz
with capture timestamps.

* A device or a stream is stamped with the wall clock when its frame was grabbed, a RealSense with its frame's
  own time; a file is played at its own pace (the wall-clock start plus each frame's time in the file), as a
  camera would deliver it.
* A source faster than the rig is thinned to it: a frame is published once 3/4 of a tick has passed since the
  last one published (the rest are grabbed and never decoded).
* A frame the device drops leaves a hole in the 15 Hz grid. The node counts it, prints the gap (how many
  frames, between which capture times) and numbers its samples by grid slot rather than one by one, so
  `vptwin bus record` writes the hole as a `/bus/gap` record (`vptwin log validate` and `log info` show it),
  as it does a frame lost on the bus.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from schemas import messages as m
from schemas import topics
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.session import Stamp
from vptwin_rt.errors import VPTwinError
from vptwin_rt.world.drivers import open_camera  # noqa: F401  (re-exported: the camera node opens its source so)

THIN_BELOW = 0.75  # of a tick: a frame this soon after the last published one is not published
MAX_FAILED_GRABS = 30  # in a row, from a device or stream: it has stopped delivering


@dataclass
class CameraStats:
    published: int = 0
    dropped: int = 0  # frames missing from the 15 Hz grid
    gaps: list[tuple[int, int, int]] = field(default_factory=list)  # (capture ns before, after, frames missing)

    def summary(self) -> str:
        return f"{self.published} frame(s) published, {self.dropped} dropped in {len(self.gaps)} gap(s)"


class CameraNode:
    """Publishes what `capture` delivers on the camera topic through `publisher` (its id and epoch). `capture` is
    what `open_camera` opens: `grab()`, `retrieve()` (a BGR frame) and, from a file, `get(CAP_PROP_POS_MSEC)`,
    as a cv2.VideoCapture has them; a capture with `capture_ns()` (a RealSense's) stamps its frames itself."""

    def __init__(self, capture, publisher: BusPublisher, *, from_file: bool, rate_hz: float = topics.FPS,
                 wall_ns: Callable[[], int] = time.time_ns, sleep: Callable[[float], None] = time.sleep,
                 on_gap: Callable[[str], None] | None = None) -> None:
        self.capture, self.from_file = capture, from_file
        self._own_times = hasattr(capture, "capture_ns")
        self.period_ns = 1e9 / rate_hz
        self.stats = CameraStats()
        self._publisher = publisher
        self._wall_ns, self._sleep = wall_ns, sleep
        self._on_gap = on_gap or (lambda line: print(line, file=sys.stderr, flush=True))

    def run(self) -> CameraStats:
        """Until the file ends; a device or stream that stops delivering raises."""
        import cv2  # lazy: OpenCV

        out = self._publisher.publisher(topics.CAMERA.name, topics.CAMERA.schema_name)
        start_ns = self._wall_ns()
        first_ns = last_ns = None
        slot = failed = 0
        while True:
            if not self.capture.grab():
                if self.from_file:
                    return self.stats
                failed += 1
                if failed >= MAX_FAILED_GRABS:
                    raise VPTwinError(f"no frame in {failed} tries: the camera has stopped delivering")
                continue
            failed = 0
            if self.from_file:  # the file's own clock, played in real time
                t_ns = start_ns + round(self.capture.get(cv2.CAP_PROP_POS_MSEC) * 1e6)
                delay = (t_ns - self._wall_ns()) / 1e9
                if delay > 0:
                    self._sleep(delay)  # pacing a file to its frame times, not waiting for anything
            else:
                t_ns = self.capture.capture_ns() if self._own_times else self._wall_ns()
            ticks = 0  # grid slots since the last frame published
            if last_ns is not None:
                if t_ns - last_ns < THIN_BELOW * self.period_ns:
                    continue
                ticks = max(1, round((t_ns - last_ns) / self.period_ns))
            ok, bgr = self.capture.retrieve()
            if not ok:
                continue  # grabbed but not decodable: the next frame shows the hole
            if ticks > 1:
                self._gap(last_ns, t_ns, ticks - 1, first_ns)
            slot += ticks
            frame = m.raw_image(bgr[..., ::-1], t_ns)  # OpenCV's BGR -> the channel's rgb8
            # Numbered by grid slot, not by sample: a dropped frame is a sequence gap the recorder records.
            out.put(frame.SerializeToString(),
                    attachment=Stamp(t_ns, slot, self._publisher.publisher_id, self._publisher.epoch_ns).to_bytes())
            self.stats.published += 1
            first_ns = t_ns if first_ns is None else first_ns
            last_ns = t_ns

    def _gap(self, before_ns: int, after_ns: int, missing: int, first_ns: int) -> None:
        self.stats.dropped += missing
        self.stats.gaps.append((before_ns, after_ns, missing))
        self._on_gap(f"camera: {missing} frame(s) dropped between {(before_ns - first_ns) / 1e9:.3f} s and "
                     f"{(after_ns - first_ns) / 1e9:.3f} s (capture times {before_ns} .. {after_ns} ns)")
