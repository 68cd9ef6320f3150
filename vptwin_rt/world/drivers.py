"""The robot drivers by name (`--robot NAME` of `vptwin up`, `record` and `plan`; docs/rig.md), and a driver by
name for in-process use (`Robot`: `vptwin record`, `vptwin plan`, the open-loop policy).

* `proxy-real` (`world.proxy_real.ProxyRealWorld`, the default): made at every reset, rendering at the size the
  reset asks for; its frames are its own; it measures object poses, so its outcomes are measured.
* `replay` (`world.playback.ReplayDriver`): made once (the log read then) and rewound at each reset; its frames
  and object poses (where the log has them) are the log's.
* `piper` (`world.piper.PiperDriver`): made once (an arm that does not answer stops the run before it starts);
  its frames are the rig camera's; it measures no object poses, so an outcome is the operator's to label.

A driver's `make(options, size, frames, confirm, estop, linked)` takes the robot options
(`config.common.RobotOptions`), the reset's frame size, and for a real rig the camera's latest frame
(`frames()`), the operator's go after a reset's homing (`confirm(layout)`), the emergency-stop latch, and
whether leader arms move it (`linked`: a Piper follower in teleoperation, which takes no commands).
`check(options)` turns bad input into one line before anything starts.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.world import realsense
from vptwin_rt.world.label import Terminal
from vptwin_rt.world.safety import EmergencyStop, SafeDriver, SafetyLimits, print_event, rig_limits

if TYPE_CHECKING:  # the world package loads MuJoCo
    from vptwin_rt.world.driver import Observation
    from vptwin_rt.world.families import Layout


@dataclass(frozen=True)
class Driver:
    make: Callable  # (options, size, frames, confirm, estop, linked) -> RobotDriver
    per_reset: bool  # a new driver at every reset, else one for the run's life
    own_camera: bool  # its frames are its own (a robot node publishes them), else the rig camera's
    simulated: bool = False  # a simulation: in-process trials and recordings run it bare, as they always have
    operator: bool = False  # an operator sets out each layout and confirms it (on the terminal)
    leader_arms: bool = False  # leader arms can move it by themselves (`linked`: teleoperation) and be read
    limits: Callable[[Any, SafetyLimits], SafetyLimits] = lambda options, limits: limits
    check: Callable[[Any], None] = lambda options: None


def _proxy_real(options, size, frames, confirm, estop, linked=False):
    from vptwin_rt.world.proxy_real import ProxyRealWorld  # lazy: mujoco

    return ProxyRealWorld(size=size)


def _replay(options, size, frames, confirm, estop, linked=False):
    from vptwin_rt.world.playback import ReplayDriver  # lazy: mujoco

    return ReplayDriver(options.replay_log)


def _piper(options, size, frames, confirm, estop, linked=False):
    from vptwin_rt.world.piper import PiperDriver  # lazy: mujoco, the optional piper_sdk

    return PiperDriver(frames, confirm, can_left=options.can_left, can_right=options.can_right,
                       dh_offset=not options.piper_old_zero, speed_percent=options.piper_speed,
                       interrupt=estop.check, linked=linked)


def _piper_limits(options, limits: SafetyLimits) -> SafetyLimits:
    from vptwin_rt.world.piper import piper_limits  # lazy: mujoco

    return piper_limits(limits, dh_offset=not options.piper_old_zero)


def check_can(options) -> None:
    """The SDK installed, and each arm's interface there, up and at 1 Mbit/s (the SDK's own check)."""
    from vptwin_rt.world.piper import sdk  # lazy: mujoco

    piper_sdk = sdk()
    for side, name in (("left", options.can_left), ("right", options.can_right)):
        try:
            piper_sdk.C_STD_CAN(name, "socketcan", 1_000_000, judge_flag=True, auto_init=False)
        except (ValueError, RuntimeError) as exc:
            raise VPTwinError(f"piper: the {side} arm's CAN interface {name!r}: {exc} Bring it up with `sudo ip "
                              f"link set {name} up type can bitrate 1000000` (docs/rig.md)") from None


def _check_replay(options) -> None:
    _replay(options, None, None, None, None).close()


DRIVERS: dict[str, Driver] = {
    "proxy-real": Driver(_proxy_real, per_reset=True, own_camera=True, simulated=True),
    "replay": Driver(_replay, per_reset=False, own_camera=True, check=_check_replay),
    "piper": Driver(_piper, per_reset=False, own_camera=False, operator=True, leader_arms=True,
                    limits=_piper_limits, check=check_can),
}
ROBOTS: tuple[str, ...] = tuple(DRIVERS)  # the --robot choices


def check(options) -> None:
    DRIVERS[options.robot].check(options)


def fit_frame(obs: Observation, size: tuple[int, int]) -> Observation:
    """`obs` with its frame at `size` (h, w): centre-cropped to its aspect, then scaled (a camera's or a log's
    frames at a trial's size); unchanged when it has that size."""
    h, w = size
    frame = obs.frame
    if frame.shape[:2] == (h, w):
        return obs
    import cv2  # lazy: cv2

    fh, fw = frame.shape[:2]
    ch, cw = min(fh, round(fw * h / w)), min(fw, round(fh * w / h))
    top, left = (fh - ch) // 2, (fw - cw) // 2
    crop = frame[top:top + ch, left:left + cw]
    return dataclasses.replace(obs, frame=cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA))


class OperatorConfirm:
    """`confirm(layout)` for a real rig: prints what to set out, then waits for a line on the terminal (`stdin`,
    or a `world.label.Terminal` shared with other prompts) or `go()` (a message on `topics.LAYOUT_READY`: `vptwin
    bus layout-ready`); an emergency stop while it waits ends the wait with its error."""

    def __init__(self, estop: EmergencyStop, stdin: TextIO | None = None, poll_s: float = 0.1, *,
                 terminal: Terminal | None = None, session: str | None = None) -> None:
        """`session`: the bus session on which a message confirms too (the robot node's); None: only the
        terminal confirms (a run in process)."""
        self.estop, self._poll_s, self._session = estop, poll_s, session
        self.terminal = terminal or Terminal(stdin)
        self._ready = threading.Event()
        self._by = ""

    def go(self, by: str = "") -> None:
        """The go from the bus; `by`: who gave it (the message's operator)."""
        self._by = by
        self._ready.set()

    def __call__(self, layout: Layout) -> None:
        self._ready.clear()  # a go given before the arms were home does not count
        self.terminal.discard()
        bus = f" or run `vptwin bus layout-ready --session {self._session}`" if self._session is not None else ""
        print(f"robot: the arms are home. Set out {layout.family} at the {layout.placement} marker "
              f"({layout.variant}), then press Enter here{bus}", file=sys.stderr, flush=True)
        on_terminal = False  # each line is a go; without a terminal only the bus confirms
        while not (on_terminal or self._ready.is_set()):
            on_terminal = self.terminal.line(self._poll_s) is not None
            self.estop.check()
        self.estop.check()
        how = "" if on_terminal else f" on the bus{f' by {self._by}' if self._by else ''}"
        print(f"robot: layout confirmed{how}", file=sys.stderr, flush=True)


class LocalCamera:
    """`frames()` for a real rig run in process: the camera opened here (`open_camera`: a device index, a file,
    a stream URL or a RealSense; `vptwin up` runs a camera node instead). A device or a stream is read on its
    own thread and the newest frame taken; a file gives its frames one per call, in order, holding its last
    one."""

    def __init__(self, source: str) -> None:
        self.capture, self.from_file = open_camera(source)
        self.source = source
        self._latest: np.ndarray | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        if not self.from_file:
            self._thread = threading.Thread(target=self._read, daemon=True, name="camera")
            self._thread.start()

    def _grab(self) -> np.ndarray | None:
        ok, bgr = self.capture.read()
        return bgr[..., ::-1].copy() if ok else None  # OpenCV's BGR -> rgb8

    def _read(self) -> None:
        while not self._stop.is_set():
            frame = self._grab()
            if frame is not None:
                with self._lock:
                    self._latest = frame

    def __call__(self) -> np.ndarray:
        if self.from_file:
            frame = self._grab()
            if frame is not None:  # past its end a file holds its last frame
                self._latest = frame
        with self._lock:
            latest = self._latest
        if latest is None:
            raise VPTwinError(f"camera {self.source!r}: no frame yet (it opened but delivers nothing)")
        return latest

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.capture.release()


def open_camera(source: str):
    """(an opened capture, whether it is a file) for a device index (`0`), a file or a stream URL (a
    cv2.VideoCapture), or a RealSense camera (`realsense[:SERIAL]`: a `world.realsense.RealSenseCapture`)."""
    import os

    if realsense.is_realsense(source):
        return realsense.open_realsense(source), False
    import cv2  # lazy: OpenCV

    from_file = not source.isdigit() and "://" not in source
    if from_file and not Path(source).is_file():
        raise VPTwinError(f"camera {source!r}: no such file (a source is a device index, a video file, a "
                          "stream URL or realsense[:SERIAL])")
    # A source that does not open is our one line: quiet OpenCV's and FFmpeg's own warnings (unless asked for).
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    if "OPENCV_LOG_LEVEL" not in os.environ:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened():
        raise VPTwinError(f"camera {source!r} does not open")
    return capture, from_file


class Robot:
    """The driver `options.robot` names, for a run in this process: made at each reset (a simulation, at the
    reset's size) or once, as the run starts (a rig); behind the safety layer unless it is a simulation (whose
    in-process results are pinned: the robot node of `vptwin up` runs it behind the layer like any driver);
    every observation's frame at the reset's size. A real rig's camera is opened here (`options.camera`) and
    its operator confirms each layout on this process's terminal."""

    def __init__(self, options=None, *, terminal=None, on_event=None, linked: bool = False) -> None:
        """`options`: the robot options (`config.common.RobotOptions`, its safety limits among them; None: the
        proxy-real world); `terminal`: where the operator answers (`world.label.Terminal`; default: stdin);
        `linked`: leader arms move the robot (teleoperation: `observe`, never `step`)."""
        self.spec, self.options = DRIVERS[options.robot if options is not None else "proxy-real"], options
        if linked and not self.spec.leader_arms:
            raise VPTwinError(f"--robot {options.robot} has no leader arms to follow")
        self.linked = linked
        self.estop = EmergencyStop()
        self.camera = None if self.spec.own_camera else LocalCamera(options.camera)
        self.terminal = terminal or Terminal()
        self.confirm = OperatorConfirm(self.estop, terminal=self.terminal) if self.spec.operator else None
        self._on_event = on_event
        self._make = partial(self.spec.make, options, frames=self.camera, confirm=self.confirm, estop=self.estop,
                             linked=linked)
        self.driver = None
        self.size: tuple[int, int] | None = None
        try:
            if not self.spec.per_reset:
                self.driver = self._open(None)
        except BaseException:
            self.close()
            raise

    @property
    def guarded(self) -> bool:
        return not self.spec.simulated

    def _open(self, size):
        driver = self._make(size)
        if not self.guarded:
            return driver
        limits = self.spec.limits(self.options, self.options.safety.limits() if self.options else rig_limits())
        return SafeDriver(driver, limits, estop=self.estop, on_event=self._on_event or print_event)

    def reset(self, layout: Layout, seed: int | None = None, size: tuple[int, int] = (64, 64)) -> Observation:
        if self.spec.per_reset:  # a simulation renders at the reset's size: a new one each time
            if self.driver is not None:
                self.driver.close()
                self.driver = None
            self.driver = self._open(size)
        self.size = size
        return fit_frame(self.driver.reset(layout, seed=seed), size)

    def step(self, action: np.ndarray) -> Observation:
        return fit_frame(self.driver.step(action), self.size)

    def observe(self) -> Observation:
        """The next observation of a robot its leader arms move (`linked`), commanding nothing."""
        return fit_frame(self.driver.observe(), self.size)

    def leader(self) -> np.ndarray:
        """The leader arms' 14-D joint state (`linked`): the action a teleoperated demonstration records."""
        driver = self.driver.driver if isinstance(self.driver, SafeDriver) else self.driver
        return driver.leader()

    @property
    def sent(self) -> np.ndarray | None:
        """The command the driver got last, after the safety layer (None for a bare simulation)."""
        return self.driver.sent if isinstance(self.driver, SafeDriver) else None

    def halt(self, reason: str) -> None:
        """Emergency stop (Ctrl-C, SIGTERM in process): a guarded driver holds, then is disabled."""
        if isinstance(self.driver, SafeDriver):
            self.driver.halt(reason)

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()
            self.driver = None
        if self.camera is not None:
            self.camera.close()
            self.camera = None
