"""The robot node's service: any `RobotDriver` (the proxy-real world by default) behind a queryable, every
command through the safety layer (`world.safety.SafeDriver`: limits, workspace, watchdog, emergency stop).

`reset` puts the driver in a layout and replies with the first observation; `execute` runs an action chunk,
publishing each step on the bus as it happens (camera frame, the action the driver got, joint state, object
poses, stamped with the driver's own simulated clock) at 15 Hz of wall time at most (the proxy-real world may
be slower on a busy machine), then acknowledges with the executed episode's outcome; `hold` publishes the
current observation with a hold action (what a trial that executes nothing logs). Once the emergency stop has
tripped, every request gets an error reply.
"""

from __future__ import annotations

import time

import numpy as np

from schemas import messages as m
from schemas import topics
from schemas.codec import encode_joint_states
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime import wire
from vptwin_rt.runtime.services import _rows
from vptwin_rt.world.safety import EmergencyStop, SafeDriver, SafetyLimits, rig_limits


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
                 limits: SafetyLimits | None = None) -> None:
        """`limits`: the safety layer's (default: the rig's, `safety.rig_limits()`, built at the first reset)."""
        self.publisher, self.rate_hz = publisher, rate_hz
        self._make_driver = make_driver or _proxy_real
        self._limits = limits
        self.estop = EmergencyStop()  # shared by every driver this node makes: a stop outlives the episode
        self.driver: SafeDriver | None = None
        self.obs = None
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
        if cmd.op == "execute":
            chunks = [msg for t, msg in items if t is topics.ACTION_CHUNK]
            if len(chunks) != 1:
                raise VPTwinError("robot: execute needs one ActionChunk")
            return self._execute(cmd, _rows(chunks[0].values, "robot chunk"))
        raise VPTwinError(f"robot: unknown op {cmd.op!r} (reset, execute, hold)")

    def _reset(self, cmd: m.RobotCommand) -> bytes:
        from vptwin_rt.world.families import make_layout  # lazy: mujoco

        self.close()
        self._limits = self._limits or rig_limits()
        self.driver = SafeDriver(self._make_driver((int(cmd.height) or 64, int(cmd.width) or 64)), self._limits,
                                 estop=self.estop)
        self.obs = self.driver.reset(make_layout(cmd.family, cmd.placement, cmd.variant or None), seed=int(cmd.seed))
        self._cmd, self._samples = cmd, []
        return wire.encode([(topics.ROBOT_ACK, m.RobotAck(trial_id=cmd.trial_id, op="reset", time_ns=self.obs.time_ns)),
                            *observation_items(self.obs)])

    def _execute(self, cmd: m.RobotCommand, actions: np.ndarray) -> bytes:
        from vptwin_rt.world.outcomes import PoseTrajectory, check_outcome  # lazy: mujoco

        period, next_tick = 1.0 / self.rate_hz, time.monotonic()
        steps = []
        for action in actions:  # frame i is observed before action i, as in the in-process trial
            if self.estop.reason is not None:  # tripped mid-chunk: hold (published), disable, refuse the rest
                self.poll()
                self.estop.check()
            before, self.obs = self.obs, self.driver.step(action)
            steps.append(self._publish(before, self.driver.sent))  # what the driver got, after the safety layer
            self._samples.append(before.object_poses)
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing to the robot's 15 Hz, not waiting for anything
        self.driver.idle()  # the chunk is done: no command now is no reason to hold
        outcome = check_outcome(self._cmd.family, self._cmd.variant,
                                PoseTrajectory.from_samples([*self._samples, self.obs.object_poses]))
        return self._ack(cmd, steps, outcome)

    def _publish(self, obs, action) -> list:
        """Put one step on the bus; returns its items (the acknowledgement carries them back too)."""
        items = observation_items(obs, np.asarray(action, float))
        for topic, msg in items:
            payload = msg if isinstance(msg, bytes) else msg.SerializeToString(deterministic=True)
            self.publisher.put(topic.name, topic.schema_name, obs.time_ns, payload)
        return items

    def _ack(self, cmd: m.RobotCommand, steps: list, outcome=None) -> bytes:
        """The acknowledgement, followed by every executed step (what the caller's trial log records)."""
        ack = m.RobotAck(trial_id=cmd.trial_id, op=cmd.op, steps=len(steps), time_ns=self.obs.time_ns)
        if outcome is not None:
            ack.success, ack.failure_mode, ack.reason = outcome.success, outcome.failure_mode, outcome.reason
        return wire.encode([(topics.ROBOT_ACK, ack), *(item for step in steps for item in step)])

    def poll(self) -> None:
        """While no request is being served: a tripped emergency stop or a lapsed watchdog holds the robot (the
        hold is published like any step)."""
        held = self.driver.poll() if self.driver is not None else None
        if held is not None:
            command, before = held
            self._publish(before, command)
            self.obs = self.driver.obs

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
