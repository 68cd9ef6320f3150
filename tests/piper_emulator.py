"""A CAN-level emulator of one AgileX Piper arm on python-can's in-process virtual bus, for tests without the
hardware: the SDK, given the same channel name with `bustype="virtual"`, talks to it as to an arm.

It decodes what it receives with its own struct layouts (not the SDK's parser), keeps every frame in
`received`, and answers at `rate_hz` with what the SDK waits for: the status 0x2A1, the joint feedback
0x2A5-0x2A7 (int32 big-endian, 0.001 degree, two joints per frame), the gripper 0x2A8 (int32 0.001 mm, int16
effort, status byte whose bit 6 is "enabled") and, every `low_speed_every` ticks, the driver frames 0x261-0x266
(bit 6 of byte 5: the motor is enabled). Like the arm, it moves only while all six motors are enabled and the
motion mode (0x151) is CAN control + MOVE J, toward the last joint targets (0x155-0x157) at `max_speed` x the
commanded speed percentage; the gripper (0x159) moves while its own enable code is on. With `firmware_dh_offset`
(0 or 1) it also sends the end pose 0x2A2-0x2A4 its controller would compute, by the SDK's DH table for that
firmware (the calibration check reads it). For teleoperation, a `leader` and a `follower` on one channel play
AgileX's master-slave linkage: the leader sends its position as control frames, the follower follows them.
"""

from __future__ import annotations

import struct
import threading
import time

import can
import numpy as np
from piper_sdk import C_PiperForwardKinematics

JOINT_CTRL = (0x155, 0x156, 0x157)
JOINT_FEEDBACK = (0x2A5, 0x2A6, 0x2A7)
MOTION_CTRL_2, GRIPPER_CTRL, ENABLE_CTRL = 0x151, 0x159, 0x471
STATUS, GRIPPER_FEEDBACK = 0x2A1, 0x2A8
END_POSE = (0x2A2, 0x2A3, 0x2A4)
LOW_SPEED = tuple(range(0x261, 0x267))
ENABLED_BIT = 1 << 6


class PiperEmulator:
    def __init__(self, channel: str, joints_mdeg=(0, 0, 0, 0, 0, 0), gripper_um: int = 0, rate_hz: float = 100.0,
                 max_speed: float = 3.0, low_speed_every: int = 5, firmware_dh_offset: int | None = None,
                 role: str = "arm") -> None:
        """`max_speed`: rad/s of each joint at 100 % (the gripper: 0.1 m/s). `role`: "arm" (answers the SDK),
        "leader" (a teaching arm in AgileX's master-slave linkage: it only sends its position as the control
        frames 0x155-0x157 and 0x159, for the follower on its bus), or "follower" (the motion arm of that
        linkage: enabled and in CAN control by the linkage, it follows those frames by itself)."""
        self.role = role
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.joints = np.asarray(joints_mdeg, float)  # 0.001 degree
        self.gripper = float(gripper_um)  # 0.001 mm
        self.targets: np.ndarray | None = None
        self.gripper_target: float | None = None
        self.enabled = np.zeros(6, bool)
        self.gripper_enabled = False
        self.mode = (0x00, 0x00, 0)  # ctrl_mode, move_mode, speed percentage
        self.received: list[tuple[float, int, bytes]] = []
        self.moved_while_disabled = 0  # joint targets that came while a motor was off
        self.hold_still = False  # an arm held where it is (by hand, or stalled): it does not move
        self._period, self._max_speed, self._low_every = 1.0 / rate_hz, max_speed, low_speed_every
        self._fk = None if firmware_dh_offset is None else C_PiperForwardKinematics(firmware_dh_offset)
        if role == "follower":
            self.enabled[:], self.gripper_enabled, self.mode = True, True, (0x01, 0x01, 100)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"piper-emulator-{channel}")
        self._thread.start()

    # -- what the test reads and sets ------------------------------------------------------------------------
    def frames(self, arbitration_id: int) -> list[bytes]:
        with self._lock:
            return [data for _, i, data in self.received if i == arbitration_id]

    def index(self, arbitration_id: int, data: bytes | None = None, last: bool = False) -> int:
        """Position in `received` of the first (or last) frame with this id (and payload); -1 if none."""
        with self._lock:
            hits = [k for k, (_, i, d) in enumerate(self.received)
                    if i == arbitration_id and (data is None or d == data)]
        return (hits[-1] if last else hits[0]) if hits else -1

    def last_joint_targets(self) -> list[int]:
        """The six joint targets of the last 0x155-0x157 frames, 0.001 degree, decoded here."""
        return [v for i in JOINT_CTRL for v in struct.unpack(">ii", self.frames(i)[-1])]

    def set_state(self, joints_mdeg, gripper_um: int) -> None:
        """Put the arm there (as a hand would, or a test): the next feedback reports it."""
        with self._lock:
            self.joints, self.gripper = np.asarray(joints_mdeg, float), float(gripper_um)
            self.targets, self.gripper_target = None, None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()

    # -- the arm ---------------------------------------------------------------------------------------------------
    def _handle(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        with self._lock:
            self.received.append((time.monotonic(), msg.arbitration_id, data))
            if msg.arbitration_id == ENABLE_CTRL:
                motor, flag = data[0], data[1]
                motors = range(6) if motor == 7 else [motor - 1]
                for k in motors:
                    self.enabled[k] = flag == 0x02
            elif msg.arbitration_id == MOTION_CTRL_2:
                self.mode = (data[0], data[1], data[2])
            elif msg.arbitration_id in JOINT_CTRL:
                k = 2 * JOINT_CTRL.index(msg.arbitration_id)
                if self.targets is None:
                    self.targets = self.joints.copy()
                self.targets[k:k + 2] = struct.unpack(">ii", data)
                if not self.enabled.all():
                    self.moved_while_disabled += 1
            elif msg.arbitration_id == GRIPPER_CTRL:
                angle, _effort, code, _zero = struct.unpack(">iHBB", data)
                self.gripper_enabled = code in (0x01, 0x03)
                self.gripper_target = float(angle)

    def _move(self, dt: float) -> None:
        if self.hold_still:
            return
        moving = self.enabled.all() and self.mode[:2] == (0x01, 0x01)
        fraction = self.mode[2] / 100.0
        if moving and self.targets is not None:
            reach = np.degrees(self._max_speed * fraction * dt) * 1000
            self.joints += np.clip(self.targets - self.joints, -reach, reach)
        if self.gripper_enabled and self.gripper_target is not None:
            reach = 0.1 * fraction * dt * 1e6
            self.gripper += float(np.clip(self.gripper_target - self.gripper, -reach, reach))

    def _feedback(self, tick: int) -> list[can.Message]:
        q = [round(v) for v in self.joints]
        if self.role == "leader":  # what a teaching arm tells its follower: joint and gripper targets
            out = [(fid, struct.pack(">ii", q[2 * k], q[2 * k + 1])) for k, fid in enumerate(JOINT_CTRL)]
            out.append((GRIPPER_CTRL, struct.pack(">iHBB", round(self.gripper), 1000, 0x01, 0)))
            return [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in out]
        out = [(STATUS, bytes([self.mode[0], 0x00, self.mode[1], 0x00, 0x00, 0x00, 0x00, 0x00]))]
        out += [(fid, struct.pack(">ii", q[2 * k], q[2 * k + 1])) for k, fid in enumerate(JOINT_FEEDBACK)]
        grip_status = ENABLED_BIT if self.gripper_enabled else 0
        out.append((GRIPPER_FEEDBACK, struct.pack(">ihBB", round(self.gripper), 0, grip_status, 0)))
        if self._fk is not None:  # mm and degrees -> 0.001 mm and 0.001 degree
            pose = [round(v * 1000) for v in self._fk.CalFK(list(np.radians(self.joints / 1000)))[5]]
            out += [(fid, struct.pack(">ii", pose[2 * k], pose[2 * k + 1])) for k, fid in enumerate(END_POSE)]
        if tick % self._low_every == 0:  # 24.0 V, 30 C driver, 30 C motor, status, 0 A
            out += [(fid, struct.pack(">hhBBH", 240, 30, 30, ENABLED_BIT if self.enabled[k] else 0, 0))
                    for k, fid in enumerate(LOW_SPEED)]
        return [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in out]

    def _run(self) -> None:
        tick, next_t = 0, time.monotonic()
        while not self._stop.is_set():
            if time.monotonic() >= next_t:  # the tick first: a stream of frames on the bus never delays it
                with self._lock:
                    self._move(self._period)
                    frames = self._feedback(tick)
                for frame in frames:
                    self.bus.send(frame)
                tick, next_t = tick + 1, max(next_t + self._period, time.monotonic() - self._period)
            msg = self.bus.recv(timeout=max(next_t - time.monotonic(), 0.0))
            if msg is not None:
                self._handle(msg)
