"""An Intel RealSense camera as the rig's camera (`--camera realsense`, or `realsense:SERIAL` to name one; the
optional `realsense` extra, pyrealsense2): its colour stream in rgb8 at the rig's 15 Hz, each frame stamped with
its own capture time, behind the part of `cv2.VideoCapture` the camera node and `LocalCamera` use (grab,
retrieve, read, release) and `capture_ns()`, the grabbed frame's time.

* The device: the one connected, or the one with the serial number the source names (one line if it is not
  there, or if several are and none is named).
* The stream: the first sensor with a colour stream in rgb8 at 15 fps, at 640x480 where it has that size
  (OpenCV's usual one for a device), else at the largest. The sensor is opened and started directly, not
  through `rs.pipeline`: the same calls then drive a `rs.software_device`, which the tests feed.
* Times: librealsense stamps a frame in milliseconds in one of three domains. Global time (the device's clock
  mapped onto the host's, which is turned on where the sensor has the option: the D400s' and D500s' default)
  and system time (the host's clock when the frame arrived) are the host's wall clock, taken as they are to the
  microsecond. A bare hardware clock (a device without global time) counts from its own zero: it is anchored to
  the wall clock at the first frame, and again should it run backwards (its 32-bit microsecond counter wraps
  every 71.6 minutes).
* Frames wait in a queue of `QUEUE_FRAMES`; one the node has not taken when the queue is full is lost, and
  shows as a gap like a frame the device dropped.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from schemas import topics
from vptwin_rt.errors import VPTwinError

INSTALL_HINT = "pip install 'vptwin-rt[realsense]'"
PREFIX = "realsense"
PREFERRED_SIZE = (640, 480)  # width, height
QUEUE_FRAMES = 16  # about a second at 15 Hz
GRAB_TIMEOUT_S = 0.2  # a grab that waits longer fails (the camera node gives up after 30 in a row: 6 s)


def is_realsense(source: str) -> bool:
    return source == PREFIX or source.startswith(PREFIX + ":")


def sdk(source: str):
    """The `pyrealsense2` module, or one line naming the extra that installs it (or what stops it loading)."""
    try:
        import pyrealsense2  # lazy: the optional [realsense] extra
    except ModuleNotFoundError as exc:
        if exc.name != "pyrealsense2":
            raise
        raise VPTwinError(f"camera {source!r} needs the RealSense SDK: {INSTALL_HINT}") from None
    except ImportError as exc:  # installed, but a library it links is not (libusb)
        hint = ": install libusb (Debian, Ubuntu: apt install libusb-1.0-0)" if "libusb" in str(exc) else ""
        raise VPTwinError(f"camera {source!r}: pyrealsense2 does not load ({exc}){hint}") from None
    return pyrealsense2


def open_realsense(source: str) -> RealSenseCapture:
    """The camera `source` (`realsense` or `realsense:SERIAL`) names, streaming."""
    rs = sdk(source)
    return RealSenseCapture(rs, pick_device(rs, list(rs.context().query_devices()), source), source)


def pick_device(rs, devices: list, source: str):
    """The device `source` names among those connected (its serial number, or the only one)."""
    serial = source.partition(":")[2]
    serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
    if not devices:
        raise VPTwinError(f"camera {source!r}: no RealSense camera is connected")
    if serial:
        if serial not in serials:
            raise VPTwinError(f"camera {source!r}: no RealSense camera with serial number {serial} is connected "
                              f"(connected: {', '.join(serials)})")
        return devices[serials.index(serial)]
    if len(devices) > 1:
        raise VPTwinError(f"camera {source!r}: {len(devices)} RealSense cameras are connected ({', '.join(serials)})"
                          ": name one, --camera realsense:SERIAL")
    return devices[0]


def colour_stream(rs, device, source: str):
    """(the sensor, its rgb8 colour profile at the rig's rate): see the module doc."""
    fps = round(topics.FPS)
    for sensor in device.query_sensors():
        profiles = [p.as_video_stream_profile() for p in sensor.get_stream_profiles()
                    if p.stream_type() == rs.stream.color and p.format() == rs.format.rgb8 and p.fps() == fps]
        if profiles:
            preferred = [p for p in profiles if (p.width(), p.height()) == PREFERRED_SIZE]
            return sensor, preferred[0] if preferred else max(profiles, key=lambda p: p.width() * p.height())
    name = device.get_info(rs.camera_info.name) if device.supports(rs.camera_info.name) else "RealSense"
    raise VPTwinError(f"camera {source!r} ({name}) has no colour stream in rgb8 at {fps} fps")


class RealSenseCapture:
    """The colour stream of `device`, started (see the module doc)."""

    def __init__(self, rs, device, source: str, *, wall_ns: Callable[[], int] = time.time_ns,
                 grab_timeout_s: float = GRAB_TIMEOUT_S, queue_frames: int = QUEUE_FRAMES) -> None:
        self._rs, self._wall_ns, self._timeout_ms = rs, wall_ns, max(1, round(grab_timeout_s * 1000))
        self.sensor, self.profile = colour_stream(rs, device, source)
        if self.sensor.supports(rs.option.global_time_enabled):
            self.sensor.set_option(rs.option.global_time_enabled, 1)
        self._queue = rs.frame_queue(queue_frames, keep_frames=True)
        self._frame = None
        self._t_ns = self._last_hw_ns = self._hw_offset_ns = None
        try:
            self.sensor.open(self.profile)
            self.sensor.start(self._queue)
        except RuntimeError as exc:  # busy (another process streams it), unplugged meanwhile
            raise VPTwinError(f"camera {source!r} does not open ({exc})") from None
        self._streaming = True

    def grab(self) -> bool:
        ok, frame = self._queue.try_wait_for_frame(self._timeout_ms)
        if not ok:
            return False
        self._frame = frame.as_video_frame()
        self._t_ns = self._stamp(self._frame)
        return True

    def retrieve(self) -> tuple[bool, np.ndarray]:
        rgb = np.asanyarray(self._frame.get_data())
        return True, rgb[..., ::-1]  # BGR, as OpenCV's retrieve gives it (the camera node turns it back to rgb8)

    def read(self) -> tuple[bool, np.ndarray | None]:
        return self.retrieve() if self.grab() else (False, None)

    def capture_ns(self) -> int:
        """The grabbed frame's capture time (wall-clock ns)."""
        return self._t_ns

    def _stamp(self, frame) -> int:
        t_ns = round(frame.get_timestamp() * 1000) * 1000  # ms as a double: exact to the device's microsecond
        if frame.get_frame_timestamp_domain() != self._rs.timestamp_domain.hardware_clock:
            return t_ns  # global or system time: the host's wall clock already
        if self._last_hw_ns is None or t_ns <= self._last_hw_ns:  # the first frame, or the counter wrapped
            self._hw_offset_ns = self._wall_ns() - t_ns
        self._last_hw_ns = t_ns
        return t_ns + self._hw_offset_ns

    def release(self) -> None:
        if self._streaming:
            self._streaming = False
            self.sensor.stop()
            self.sensor.close()
