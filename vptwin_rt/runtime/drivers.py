"""The robot node's driver (`vptwin up --robot NAME`; the registry: `world/drivers.py`) and what a real rig's
driver takes from the bus.

The node makes its driver at every reset (a simulation) or once, as it starts (a rig: an arm that does not
answer stops the node before it is ready). A real rig's driver gets from the bus (`BusRig`) the camera node's
latest frame and the operator's go after a reset's homing (a line on the node's stdin, which `vptwin up` hands
a piper robot node, or any message on `/operator/layout_ready`: `vptwin bus layout-ready`); the node's emergency
stop trips on any message on `/safety/estop` (`vptwin bus estop`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial

import numpy as np
from google.protobuf.message import DecodeError

from schemas import messages as m
from schemas import topics
from schemas.codec import image_array
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.session import key_for
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime.robot import RobotService
from vptwin_rt.world.drivers import DRIVERS, OperatorConfirm
from vptwin_rt.world.safety import EmergencyStop, SafetyLimits, estop_reason

CAMERA_STALE_S = 1.0  # a camera frame older than this is no observation of now


def robot_service(options, publisher: BusPublisher, limits: SafetyLimits, *,
                  frames: Callable[[], np.ndarray] | None = None, confirm=None, estop: EmergencyStop | None = None,
                  rate_hz: float = topics.FPS) -> RobotService:
    """The robot node's service around the driver `options` (`config.common.RobotOptions`) names; a driver made
    once is made now."""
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


def layout_ready_by(payload: bytes) -> str:
    """Who a sample on `topics.LAYOUT_READY` says set out the layout: its `LayoutReady.operator`, or "" (any
    sample confirms: one that does not decode too)."""
    try:
        return m.LayoutReady.FromString(payload).operator.strip()
    except DecodeError:
        return ""


class BusRig:
    """What the robot node takes from the bus: the camera node's frames, the operator's go, and the emergency
    stop (Zenoh's thread only trips the latch: the driver is commanded on the node's thread, at its next poll or
    step)."""

    def __init__(self, session, bus: str, estop: EmergencyStop) -> None:
        self.frames, self.confirm = BusFrames(), OperatorConfirm(estop, session=bus)
        self._subs = [session.declare_subscriber(key_for(bus, topics.CAMERA.name), self.frames.put),
                      session.declare_subscriber(key_for(bus, topics.LAYOUT_READY.name), lambda sample: self.confirm.go(
                          layout_ready_by(sample.payload.to_bytes()))),
                      session.declare_subscriber(key_for(bus, topics.ESTOP.name), lambda sample: estop.trigger(
                          estop_reason(sample.payload.to_bytes())))]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
