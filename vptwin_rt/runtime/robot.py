"""The robot node's service: any `RobotDriver` (the proxy-real world by default; by name:
`world/drivers.py`) behind a queryable, every command through the safety layer (`world.safety.SafeDriver`:
limits, workspace, watchdog, emergency stop).

`reset` puts the driver in a layout and replies with the first observation (`observe`: with the current one, for
a closed-loop controller such as the open-loop policy); `execute` runs an action chunk,
publishing each step on the bus as it happens (camera frame, the action the driver got, joint state, object
poses, stamped with the driver's own clock) at 15 Hz of wall time at most (the proxy-real world may be slower
on a busy machine), then acknowledges with the executed episode's outcome (`unlabelled` where the driver
measures no object poses: a real rig's outcome is the operator's to label); `hold` publishes the current
observation with a hold action (what a trial that executes nothing logs). Once the emergency stop has tripped,
every request gets an error reply.

A driver is made at every reset (`per_reset`: the proxy-real world renders at the size the reset asks for) or
once for the node's life (a real rig: `open()` connects it as the node starts, a reset homes it). Frames of
another size than the reset asks for (a camera's, a log's) are cropped to its aspect and scaled to it. A driver
without its own camera (`own_camera=False`: its frames are the camera node's) has them in the replies but does
not publish them again.
"""

from __future__ import annotations

import time

import numpy as np

from schemas import messages as m
from schemas import topics
from schemas.codec import encode_joint_states
from schemas.records import UNLABELLED
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime import wire
from vptwin_rt.runtime.services import _rows
from vptwin_rt.world.drivers import fit_frame
from vptwin_rt.world.label import NO_POSES
from vptwin_rt.world.safety import EmergencyStop, SafeDriver, SafetyLimits, rig_limits

DEFAULT_SIZE = 64  # a reset that names no image size


def frame_transforms(t_ns: int, poses) -> m.FrameTransforms:
    names, pos, quat = poses
    ts = m.timestamp(t_ns)
    return m.FrameTransforms(transforms=[
        m.FrameTransform(timestamp=ts, parent_frame_id="table", child_frame_id=n,
                         translation=m.Vector3(x=p[0], y=p[1], z=p[2]),
                         rotation=m.Quaternion(w=q[0], x=q[1], y=q[2], z=q[3]))
        for n, p, q in zip(names, np.asarray(pos, float), np.asarray(quat, float))])


def observation_items(obs, action: np.ndarray | None = None) -> list:
    """The registry messages of one observation (and the action taken at it)."""
    items = [(topics.CAMERA, m.raw_image(obs.frame, obs.time_ns))]
    if action is not None:
        items.append((topics.ACTION, encode_joint_states(obs.time_ns, action, topics.ACTION.name)))
    items.append((topics.JOINT_STATE, encode_joint_states(obs.time_ns, obs.joint_state, topics.JOINT_STATE.name)))
    if obs.object_poses is not None:
        items.append((topics.OBJECT_POSES, frame_transforms(obs.time_ns, obs.object_poses)))
    return items


class RobotService:
    def __init__(self, publisher: BusPublisher, make_driver=None, rate_hz: float = topics.FPS,
                 limits: SafetyLimits | None = None, *, per_reset: bool = True, own_camera: bool = True,
                 estop: EmergencyStop | None = None) -> None:
        """`make_driver(size)`; `limits`: the safety layer's (default: the rig's, `safety.rig_limits()`, built
        when the first driver is)."""
        self.publisher, self.rate_hz = publisher, rate_hz
        self._make_driver = make_driver or _proxy_real
        self._per_reset, self._own_camera = per_reset, own_camera
        self._limits = limits
        # shared by every driver this node makes: a stop outlives the episode
        self.estop = estop if estop is not None else EmergencyStop()
        self.driver: SafeDriver | None = None
        self.obs = None
        self._size = (DEFAULT_SIZE, DEFAULT_SIZE)
        self._cmd: m.RobotCommand | None = None
        self._samples: list = []

    def handle(self, data: bytes) -> bytes:
        self.poll()
        self.estop.check()
        items = wire.decode_batch(data)
        if not items or items[0][0] is not topics.ROBOT_SERVICE:
            raise VPTwinError("robot: expected a RobotCommand first")
        cmd = items[0][1]
        if cmd.op == "reset":
            return self._reset(cmd)
        if self.obs is None:
            raise VPTwinError(f"robot: {cmd.op!r} before a reset")
        if cmd.op == "hold":
            return self._ack(cmd, [self._publish(self.obs, self.obs.joint_state)])
        if cmd.op == "observe":  # a closed-loop controller's next input: nothing commanded, nothing published
            return self._observation(cmd)
        if cmd.op == "execute":
            chunks = [msg for t, msg in items if t is topics.ACTION_CHUNK]
            if len(chunks) != 1:
                raise VPTwinError("robot: execute needs one ActionChunk")
            return self._execute(cmd, _rows(chunks[0].values, "robot chunk"))
        raise VPTwinError(f"robot: unknown op {cmd.op!r} (reset, execute, hold, observe)")

    def open(self, size: tuple[int, int] | None = None) -> None:
        """Make the driver now (a driver for the node's life: a real rig connects here)."""
        self.close()
        self._size = size or self._size
        self._limits = self._limits or rig_limits()
        self.driver = SafeDriver(self._make_driver(self._size), self._limits, estop=self.estop)

    def _reset(self, cmd: m.RobotCommand) -> bytes:
        from vptwin_rt.world.families import make_layout  # lazy: mujoco

        size = (int(cmd.height) or DEFAULT_SIZE, int(cmd.width) or DEFAULT_SIZE)
        if self._per_reset or self.driver is None:
            self.open(size)
        self._size = size
        layout = make_layout(cmd.family, cmd.placement, cmd.variant or None)
        self.obs = self._fit(self.driver.reset(layout, seed=int(cmd.seed)))
        self._cmd, self._samples = cmd, []
        return self._observation(cmd)

    def _observation(self, cmd: m.RobotCommand) -> bytes:
        """The acknowledgement with the current observation."""
        return wire.encode([(topics.ROBOT_ACK, m.RobotAck(trial_id=cmd.trial_id, op=cmd.op, time_ns=self.obs.time_ns)),
                            *observation_items(self.obs)])

    def _fit(self, obs):
        return fit_frame(obs, self._size)

    def _execute(self, cmd: m.RobotCommand, actions: np.ndarray) -> bytes:
        from vptwin_rt.world.outcomes import PoseTrajectory, check_outcome  # lazy: mujoco

        period, next_tick = 1.0 / self.rate_hz, time.monotonic()
        steps = []
        for action in actions:  # frame i is observed before action i, as in the in-process trial
            if self.estop.reason is not None:  # tripped mid-chunk: hold (published), disable, refuse the rest
                self.poll()
                self.estop.check()
            before, self.obs = self.obs, self._fit(self.driver.step(action))
            steps.append(self._publish(before, self.driver.sent))  # what the driver got, after the safety layer
            self._samples.append(before.object_poses)
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing to the robot's 15 Hz, not waiting for anything
        self.driver.idle()  # the chunk is done: no command now is no reason to hold
        samples = [*self._samples, self.obs.object_poses]
        if any(poses is None for poses in samples):
            return self._ack(cmd, steps, reason=NO_POSES, failure_mode=UNLABELLED)
        outcome = check_outcome(self._cmd.family, self._cmd.variant, PoseTrajectory.from_samples(samples))
        return self._ack(cmd, steps, outcome)

    def _publish(self, obs, action) -> list:
        """Put one step on the bus; returns its items (the acknowledgement carries them back too)."""
        items = observation_items(obs, np.asarray(action, float))
        for topic, msg in items:
            if topic is topics.CAMERA and not self._own_camera:
                continue  # the camera node published it, at its capture time
            payload = msg if isinstance(msg, bytes) else msg.SerializeToString(deterministic=True)
            self.publisher.put(topic.name, topic.schema_name, obs.time_ns, payload)
        return items

    def _ack(self, cmd: m.RobotCommand, steps: list, outcome=None, reason: str = "", failure_mode: str = "") -> bytes:
        """The acknowledgement, followed by every executed step (what the caller's trial log records)."""
        ack = m.RobotAck(trial_id=cmd.trial_id, op=cmd.op, steps=len(steps), time_ns=self.obs.time_ns, reason=reason,
                         failure_mode=failure_mode)
        if outcome is not None:
            ack.success, ack.failure_mode, ack.reason = outcome.success, outcome.failure_mode, outcome.reason
        return wire.encode([(topics.ROBOT_ACK, ack), *(item for step in steps for item in step)])

    def poll(self) -> None:
        """While no request is being served: a tripped emergency stop or a lapsed watchdog holds the robot (the
        hold is published like any step)."""
        held = self.driver.poll() if self.driver is not None else None
        if held is not None:
            command, before = held
            self._publish(self._fit(before), command)
            self.obs = self._fit(self.driver.obs)

    def emergency_stop(self, reason: str) -> None:
        """Hold, then disable the driver; every later request is refused."""
        self.estop.trigger(reason)
        self.poll()

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()
            self.driver = None


def _proxy_real(size: tuple[int, int]):
    from vptwin_rt.world.proxy_real import ProxyRealWorld  # lazy: mujoco

    return ProxyRealWorld(size=size)
