"""The robot drivers the robot node runs, by name (`vptwin up --robot NAME`; docs/rig.md).

* `proxy-real` (`world.proxy_real.ProxyRealWorld`, the default): made at every reset, rendering at the size the
  reset asks for; its frames are its own, published by the robot node.
* `replay` (`world.playback.ReplayDriver`): made once, as the node starts (the log read then), and rewound at
  each reset; its frames are the log's, published by the robot node.
* `piper` (`world.piper.PiperDriver`): made once, as the node starts (an arm that does not answer stops the
  node before it is ready); its frames are the camera node's, off the bus, not published again.

A real rig's driver gets two things from the node (`BusRig`): the camera node's latest frame, and the
operator's go after a reset's homing (a line on the node's stdin, which `vptwin up` hands a piper robot node,
or any message on `CONFIRM_TOPIC`). `check` turns bad input into one line before any node starts.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import TextIO

import numpy as np

from schemas import messages as m
from schemas import topics
from schemas.codec import image_array
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.session import key_for
from vptwin_rt.config.up import RobotOptions
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime.robot import RobotService
from vptwin_rt.world.safety import EmergencyStop, SafetyLimits

# A control key outside the topic registry (no log records it): any sample on it says the layout is set out.
CONFIRM_TOPIC = "/operator/layout_ready"
CAMERA_STALE_S = 1.0  # a camera frame older than this is no observation of now


@dataclass(frozen=True)
class Driver:
    make: Callable  # (options, size, frames, confirm, estop) -> RobotDriver
    per_reset: bool  # a new driver at every reset, else one for the node's life
    own_camera: bool  # its frames are published by the robot node, else the camera node's
    operator: bool = False  # an operator sets out each layout and confirms it (the node reads the terminal)
    limits: Callable[[RobotOptions, SafetyLimits], SafetyLimits] = lambda options, limits: limits
    check: Callable[[RobotOptions], None] = lambda options: None


def _proxy_real(options: RobotOptions, size, frames, confirm, estop):
    from vptwin_rt.world.proxy_real import ProxyRealWorld  # lazy: mujoco

    return ProxyRealWorld(size=size)


def _replay(options: RobotOptions, size, frames, confirm, estop):
    from vptwin_rt.world.playback import ReplayDriver  # lazy: mujoco

    return ReplayDriver(options.replay_log)


def _piper(options: RobotOptions, size, frames, confirm, estop):
    from vptwin_rt.world.piper import PiperDriver  # lazy: mujoco, the optional piper_sdk

    return PiperDriver(frames, confirm, can_left=options.can_left, can_right=options.can_right,
                       dh_offset=not options.piper_old_zero, speed_percent=options.piper_speed,
                       interrupt=estop.check)


def _piper_limits(options: RobotOptions, limits: SafetyLimits) -> SafetyLimits:
    from vptwin_rt.world.piper import piper_limits  # lazy: mujoco

    return piper_limits(limits, dh_offset=not options.piper_old_zero)


def _check_piper(options: RobotOptions) -> None:
    """The SDK installed, and each arm's interface there, up and at 1 Mbit/s (the SDK's own check)."""
    from vptwin_rt.world.piper import sdk  # lazy: mujoco

    piper_sdk = sdk()
    for side, name in (("left", options.can_left), ("right", options.can_right)):
        try:
            piper_sdk.C_STD_CAN(name, "socketcan", 1_000_000, judge_flag=True, auto_init=False)
        except (ValueError, RuntimeError) as exc:
            raise VPTwinError(f"piper: the {side} arm's CAN interface {name!r}: {exc} Bring it up with `sudo ip "
                              f"link set {name} up type can bitrate 1000000` (docs/rig.md)") from None


def _check_replay(options: RobotOptions) -> None:
    _replay(options, None, None, None, None).close()


DRIVERS: dict[str, Driver] = {  # keyed by config.up.ROBOTS, the --robot choices
    "proxy-real": Driver(_proxy_real, per_reset=True, own_camera=True),
    "replay": Driver(_replay, per_reset=False, own_camera=True, check=_check_replay),
    "piper": Driver(_piper, per_reset=False, own_camera=False, operator=True, limits=_piper_limits,
                    check=_check_piper),
}


def check(options: RobotOptions) -> None:
    DRIVERS[options.robot].check(options)


def robot_service(options: RobotOptions, publisher: BusPublisher, limits: SafetyLimits, *,
                  frames: Callable[[], np.ndarray] | None = None, confirm=None, estop: EmergencyStop | None = None,
                  rate_hz: float = topics.FPS) -> RobotService:
    """The robot node's service around the driver `options` name; a driver made once is made now."""
    spec, estop = DRIVERS[options.robot], estop if estop is not None else EmergencyStop()
    make = partial(spec.make, options, frames=frames, confirm=confirm, estop=estop)
    service = RobotService(publisher, make_driver=make, rate_hz=rate_hz, limits=spec.limits(options, limits),
                           per_reset=spec.per_reset, own_camera=spec.own_camera, estop=estop)
    if not spec.per_reset:
        service.open()
    return service


class BusFrames:
    """The latest camera frame seen on the bus (`put` is the subscriber's callback, on Zenoh's thread)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._latest: tuple[float, bytes] | None = None

    def put(self, sample) -> None:
        self._latest = (self._clock(), sample.payload.to_bytes())

    def __call__(self) -> np.ndarray:
        latest = self._latest
        if latest is None:
            raise VPTwinError(f"robot: no camera frame on {topics.CAMERA.name} yet: start a camera node beside the "
                              "robot (`vptwin up --nodes robot,camera,... --camera SOURCE`)")
        age = self._clock() - latest[0]
        if age > CAMERA_STALE_S:
            raise VPTwinError(f"robot: the last camera frame is {age:.1f} s old (the camera node stopped?)")
        return image_array(m.RawImage.FromString(latest[1]), topics.CAMERA.name)


class OperatorConfirm:
    """`confirm(layout)` for a real rig: prints what to set out, then waits for a line on `stdin` or `go()` (a
    message on CONFIRM_TOPIC); an emergency stop while it waits ends the wait with its error."""

    def __init__(self, estop: EmergencyStop, stdin: TextIO | None = None, poll_s: float = 0.1) -> None:
        self.estop, self._stdin, self._poll_s = estop, stdin if stdin is not None else sys.stdin, poll_s
        self._ready = threading.Event()
        self._reader: threading.Thread | None = None

    def go(self) -> None:
        self._ready.set()

    def _read(self) -> None:
        for _ in self._stdin:  # each line is a go; the end of the input (no terminal) leaves only the bus
            self._ready.set()

    def __call__(self, layout) -> None:
        self._ready.clear()  # a go given before the arms were home does not count
        print(f"robot: the arms are home. Set out {layout.family} at the {layout.placement} marker "
              f"({layout.variant}), then press Enter here or send any message on vptwin/<session>{CONFIRM_TOPIC}",
              file=sys.stderr, flush=True)
        if self._reader is None:
            self._reader = threading.Thread(target=self._read, daemon=True, name="operator-stdin")
            self._reader.start()
        while not self._ready.wait(self._poll_s):
            self.estop.check()
        self.estop.check()
        print("robot: layout confirmed", file=sys.stderr, flush=True)


class BusRig:
    """What a real rig's driver takes from the bus: the camera node's frames and the operator's go."""

    def __init__(self, session, bus: str, estop: EmergencyStop) -> None:
        self.frames, self.confirm = BusFrames(), OperatorConfirm(estop)
        self._subs = [session.declare_subscriber(key_for(bus, topics.CAMERA.name), self.frames.put),
                      session.declare_subscriber(key_for(bus, CONFIRM_TOPIC), lambda sample: self.confirm.go())]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
