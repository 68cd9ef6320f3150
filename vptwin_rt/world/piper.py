"""The AgileX Piper driver: the rig's two arms through `piper_sdk` over CAN, behind the `RobotDriver` interface.

One CAN interface per arm (`vptwin up --robot piper --can-left can0 --can-right can1`), each an SDK
`C_PiperInterface_V2`. Ours <-> the SDK's, per arm (the 14-D vectors are left 1..6, gripper, right 1..6, gripper):

* joints: rad <-> 0.001 degree, the SDK's joint_1..6 in the same order and sign as our joint1..6 (commands
  0x155-0x157, feedback 0x2A5-0x2A7, two int32 big-endian per frame);
* gripper: the jaw opening in metres (the rig model's gripper value: both fingers together) <-> 0.001 mm
  (command 0x159, feedback 0x2A8);
* zero: firmware that needs the SDK's `dh_is_offset` (S-V1.6-3 and later, the SDK's default) counts joint 2
  two degrees lower and joint 3 two degrees higher than the rig model, whose zero is the older firmware's
  (`DH_ZERO_SHIFT`; the SDK's forward kinematics of the arm's feedback and the model's agree within 1.5 mm
  either way, tests/test_piper.py). `python -m vptwin_rt.world.piper check` says which one an arm uses.

Each tick (`step`): the motion mode (0x151: CAN control, MOVE J, `speed_percent`), the six joint targets and the
gripper target go out, then the driver waits out the 1/15 s tick and reads the feedback the SDK's thread keeps
(a frame older than `FEEDBACK_TIMEOUT_S` is an error: the arm or its cable is gone). `reset` enables the motors
(0x471, then waits for the driver status frames 0x261-0x266 to say so), homes both arms to `rig.home_q14()`
at `HOME_SPEED_PERCENT`, then asks the operator to set out the layout (`confirm`). `disable` switches the
motors off (the arms drop: see docs/rig.md), `close` disables what it enabled and closes the CAN ports.

Teleoperation (`linked`): each follower sits on one CAN bus with a leader arm in AgileX's master-slave linkage
(the leader set as the teaching arm, 0xFA; the follower as the motion arm, 0xFC), and follows it by itself. The
driver then sends nothing: `reset` only waits for the operator's go, `observe` reads the follower's feedback
each tick, and `leader()` reads the leader's joint and gripper targets off the same bus (frames 0x155-0x157,
0x159: what the follower is told) as the 14-D action a demonstration records.

Joint ranges: the tighter of the rig model's and AgileX's published ones (`piper_limits`, applied by the
safety layer, which logs a clipped command); the driver clips again to the published ranges before it encodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable

import numpy as np

from schemas.topics import JOINT_NAMES
from vptwin_rt.errors import VPTwinError
from vptwin_rt.world import rig
from vptwin_rt.world.driver import Observation
from vptwin_rt.world.families import Layout
from vptwin_rt.world.safety import TICK_S, SafetyLimits

INSTALL_HINT = "pip install 'vptwin-rt[piper]'"
# AgileX's published joint ranges (rad; the SDK's JointCtrl table and C_PiperParamManager) and gripper range (m).
PIPER_LOWER = np.array([-2.618, 0.0, -2.967, -1.745, -1.22, -2.094])
PIPER_UPPER = np.array([2.618, 3.14, 0.0, 1.745, 1.22, 2.094])
PIPER_GRIPPER_MAX = 0.07
DH_ZERO_SHIFT = np.radians([0.0, -2.0, 2.0, 0.0, 0.0, 0.0])  # the arm's angle minus the model's, with dh_is_offset
MDEG_PER_RAD = 180_000 / math.pi
UM_PER_M = 1e6
GRIPPER_EFFORT = 1000  # 0.001 N m: the SDK demos' 1 N m
FEEDBACK_TIMEOUT_S = 0.5
CONNECT_TIMEOUT_S = 3.0
ENABLE_TIMEOUT_S = 5.0
HOME_TIMEOUT_S = 20.0
HOME_SPEED_PERCENT = 20
HOME_TOLERANCE = np.r_[np.full(6, 0.02), 0.003]  # rad per joint, m for the gripper
ENABLE, DISABLE, ALL_MOTORS = 0x02, 0x01, 7  # EnableArm / DisableArm flags (0x471)
CAN_CONTROL, MOVE_J, POSITION_MODE = 0x01, 0x01, 0x00  # MotionCtrl_2 (0x151)
GRIPPER_ON, GRIPPER_OFF = 0x01, 0x00


def sdk():
    """The `piper_sdk` module, or one line naming the extra that installs it."""
    try:
        import piper_sdk  # lazy: the optional [piper] extra
    except ImportError:
        raise VPTwinError(f"--robot piper needs the AgileX Piper SDK: {INSTALL_HINT}") from None
    return piper_sdk


def zero_shift(dh_offset: bool) -> np.ndarray:
    return DH_ZERO_SHIFT if dh_offset else np.zeros(6)


def to_sdk(q7: np.ndarray, dh_offset: bool) -> tuple[list[int], int]:
    """One arm's 6 joint angles (rad, the model's zero) and gripper opening (m) in the SDK's units, clipped to
    the published ranges."""
    q = np.clip(np.asarray(q7[:6], float) + zero_shift(dh_offset), PIPER_LOWER, PIPER_UPPER)
    grip = float(np.clip(q7[6], 0.0, PIPER_GRIPPER_MAX))
    return [round(v * MDEG_PER_RAD) for v in q], round(grip * UM_PER_M)


def from_sdk(joints_mdeg, gripper_um: int, dh_offset: bool) -> np.ndarray:
    """One arm's 7 entries of our joint state from the SDK's feedback units."""
    return np.r_[np.asarray(joints_mdeg, float) / MDEG_PER_RAD - zero_shift(dh_offset), gripper_um / UM_PER_M]


def piper_limits(limits: SafetyLimits, dh_offset: bool = True) -> SafetyLimits:
    """The rig's safety limits narrowed to AgileX's published ranges, joint by joint (the model's are wider on
    joints 1-5; joint 6's 1.75 rad is the model's; the gripper opens 70 mm, not the model's 80)."""
    arm_lo = np.r_[PIPER_LOWER - zero_shift(dh_offset), 0.0]
    arm_hi = np.r_[PIPER_UPPER - zero_shift(dh_offset), PIPER_GRIPPER_MAX]
    n = len(limits.arms)
    return dataclasses.replace(limits, lower=np.maximum(limits.lower, np.tile(arm_lo, n)),
                               upper=np.minimum(limits.upper, np.tile(arm_hi, n)))


class PiperArm:
    """One arm on its CAN interface: connected at construction, feedback read from the SDK's thread."""

    def __init__(self, side: str, can_name: str, *, interface: str = "socketcan", judge: bool = True,
                 dh_offset: bool = True) -> None:
        """`interface`: python-can's bus type (`virtual` for the emulator); `judge`: the SDK's check that the
        interface exists, is up and runs at 1 Mbit/s (off where there is no OS interface)."""
        piper_sdk = sdk()
        self.side, self.can_name, self.dh_offset = side, can_name, dh_offset
        # One SDK object per CAN name and process (the SDK keeps them): its feedback can predate this connection,
        # so only frames stamped after `_since` count.
        self.sdk = piper_sdk.C_PiperInterface_V2(can_name, judge_flag=judge, can_auto_init=False,
                                                 dh_is_offset=int(dh_offset), logger_level=piper_sdk.LogLevel.SILENT)
        try:
            self.sdk.CreateCanBus(can_name, bustype=interface, judge_flag=judge)
        except ConnectionError as exc:
            reason = exc.__context__ or exc  # the SDK's own reason, under its generic ConnectionError
            raise VPTwinError(f"piper: the {side} arm's CAN interface {can_name!r} did not open ({reason}); bring "
                              f"it up with `sudo ip link set {can_name} up type can bitrate 1000000` (docs/rig.md)"
                              ) from None
        self._since = time.time()
        self.sdk.ConnectPort()
        self.enabled = False
        self._wait(lambda: self._fresh(self.sdk.GetArmJointMsgs()) and self._fresh(self.sdk.GetArmGripperMsgs()),
                   CONNECT_TIMEOUT_S, "sent no joint feedback: is it powered, and its CAN cable on this interface?")

    def _fresh(self, msg, max_age: float | None = None) -> bool:
        return msg.time_stamp >= self._since and (max_age is None or time.time() - msg.time_stamp <= max_age)

    def _wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                raise VPTwinError(f"piper: the {self.side} arm ({self.can_name}) {what} (waited {timeout_s:g} s)")
            time.sleep(0.01)

    def enable(self) -> None:
        """Switch the motors on and wait until all six report it (the SDK's EnablePiper loop, bounded)."""
        self._since = time.time()

        def on() -> bool:
            self.sdk.EnableArm(ALL_MOTORS, ENABLE)
            return self._fresh(self.sdk.GetArmLowSpdInfoMsgs()) and all(self.sdk.GetArmEnableStatus())

        self._wait(on, ENABLE_TIMEOUT_S, f"did not report its motors enabled ({self.sdk.GetArmEnableStatus()})")
        self.sdk.GripperCtrl(self.state()[1], GRIPPER_EFFORT, GRIPPER_ON, 0)
        self.enabled = True

    def command(self, q7: np.ndarray, speed_percent: int) -> None:
        joints, grip = to_sdk(q7, self.dh_offset)
        self.sdk.MotionCtrl_2(CAN_CONTROL, MOVE_J, speed_percent, POSITION_MODE)  # the arm may have left CAN mode
        self.sdk.JointCtrl(*joints)
        self.sdk.GripperCtrl(grip, GRIPPER_EFFORT, GRIPPER_ON, 0)

    def state(self) -> tuple[list[int], int]:
        """(joints in 0.001 degree, gripper opening in 0.001 mm) of the latest feedback."""
        joint_msg, grip_msg = self.sdk.GetArmJointMsgs(), self.sdk.GetArmGripperMsgs()
        js = joint_msg.joint_state
        return [js.joint_1, js.joint_2, js.joint_3, js.joint_4, js.joint_5, js.joint_6], \
            grip_msg.gripper_state.grippers_angle

    def joint_state(self) -> np.ndarray:
        """Our 7 entries of this arm from its feedback, which must be fresh."""
        for what, msg in (("joint", self.sdk.GetArmJointMsgs()), ("gripper", self.sdk.GetArmGripperMsgs())):
            if not self._fresh(msg, FEEDBACK_TIMEOUT_S):
                age = time.time() - msg.time_stamp
                raise VPTwinError(f"piper: no {what} feedback from the {self.side} arm ({self.can_name}) for "
                                  f"{age:.2f} s (limit {FEEDBACK_TIMEOUT_S:g} s)")
        joints, grip = self.state()
        return from_sdk(joints, grip, self.dh_offset)

    LEADER_HINT = "is the leader powered, set as the teaching arm (0xFA) and on this CAN bus? (docs/rig.md)"

    def wait_for_leader(self) -> None:
        """Until the leader arm's targets come (they are not awaited at connection: no leader, no teleoperation)."""
        self._wait(lambda: self._fresh(self.sdk.GetArmJointCtrl()) and self._fresh(self.sdk.GetArmGripperCtrl()),
                   CONNECT_TIMEOUT_S, f"has no leader arm sending it targets: {self.LEADER_HINT}")

    def leader_state(self) -> np.ndarray:
        """Our 7 entries of the leader arm on this interface: the joint and gripper targets it sends the follower
        (frames 0x155-0x157, 0x159, which the SDK parses as `GetArmJointCtrl` / `GetArmGripperCtrl`)."""
        joint_msg, grip_msg = self.sdk.GetArmJointCtrl(), self.sdk.GetArmGripperCtrl()
        for what, msg in (("joint", joint_msg), ("gripper", grip_msg)):
            if not self._fresh(msg, FEEDBACK_TIMEOUT_S):
                raise VPTwinError(f"piper: no {what} targets from the leader arm on {self.can_name} (the "
                                  f"{self.side} side) for {time.time() - msg.time_stamp:.2f} s (limit "
                                  f"{FEEDBACK_TIMEOUT_S:g} s): {self.LEADER_HINT}")
        jc = joint_msg.joint_ctrl
        joints = [jc.joint_1, jc.joint_2, jc.joint_3, jc.joint_4, jc.joint_5, jc.joint_6]
        return from_sdk(joints, grip_msg.gripper_ctrl.grippers_angle, self.dh_offset)

    def disable(self) -> None:
        self.sdk.DisableArm(ALL_MOTORS, DISABLE)
        self.sdk.GripperCtrl(self.state()[1], 0, GRIPPER_OFF, 0)
        self.enabled = False

    def close(self) -> None:
        self.sdk.DisconnectPort()


class PiperDriver:
    """Both arms as one `RobotDriver` (see the module's docstring). `frames()`: the rig camera's latest frame
    (the camera node's, off the bus); `confirm(layout)`: returns once the operator has set the layout out;
    `interrupt()`: raises to end the homing early (the node's emergency stop)."""

    def __init__(self, frames: Callable[[], np.ndarray], confirm: Callable[[Layout], None], *,
                 can_left: str = "can0", can_right: str = "can1", interface: str = "socketcan", judge: bool = True,
                 dh_offset: bool = True, speed_percent: int = 100,
                 interrupt: Callable[[], None] = lambda: None, linked: bool = False) -> None:
        """`linked`: each follower follows a leader arm on its CAN bus (AgileX's master-slave linkage, for
        teleoperation): the driver sends nothing, neither enabling nor homing; it observes (`observe`)."""
        self.frames, self.confirm, self.interrupt, self.speed_percent = frames, confirm, interrupt, speed_percent
        self.linked = linked
        self.arms: list[PiperArm] = []
        try:
            for side, name in zip(rig.ARMS, (can_left, can_right)):
                self.arms.append(PiperArm(side, name, interface=interface, judge=judge, dh_offset=dh_offset))
        except BaseException:
            self.close()
            raise
        self._due = time.monotonic()

    def reset(self, layout: Layout, seed: int | None = None) -> Observation:
        """Enable, home both arms, then wait for the operator to set out `layout` (`seed` has no say here);
        linked to leaders: only the operator's go (they bring the leaders, and so the followers, home)."""
        if self.linked:
            self.confirm(layout)
            for arm in self.arms:
                arm.wait_for_leader()
            return self.observe()
        for arm in self.arms:
            if not arm.enabled:
                arm.enable()
        home = rig.home_q14()
        deadline = time.monotonic() + HOME_TIMEOUT_S
        while True:
            self.interrupt()
            self._send(home, HOME_SPEED_PERCENT)
            q = self._joint_state()
            off = np.abs(q - home) - np.tile(HOME_TOLERANCE, len(self.arms))
            if np.all(off <= 0):
                break
            if time.monotonic() > deadline:
                worst = int(np.argmax(off))
                raise VPTwinError(f"piper: the arms did not reach home within {HOME_TIMEOUT_S:g} s "
                                  f"({JOINT_NAMES[worst]} is at {q[worst]:+.3f}, home {home[worst]:+.3f})")
        self.confirm(layout)
        return self._observe()

    def step(self, action14: np.ndarray) -> Observation:
        if self.linked:
            raise VPTwinError("piper: the followers follow their leader arms; the driver sends them nothing")
        self._send(np.asarray(action14, float), self.speed_percent)
        return self._observe()

    def observe(self) -> Observation:
        """The next tick's observation without a command (linked followers move with their leaders)."""
        wait = self._due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        return self._observe()

    def leader(self) -> np.ndarray:
        """The 14-D joint state of the leader arms (one on each follower's CAN bus): a teleoperation's action."""
        return np.concatenate([arm.leader_state() for arm in self.arms])

    def _send(self, q14: np.ndarray, speed_percent: int) -> None:
        for k, arm in enumerate(self.arms):
            arm.command(q14[7 * k: 7 * k + 7], speed_percent)
        wait = self._due - time.monotonic()
        if wait > 0:
            time.sleep(wait)  # the rest of the tick: the feedback read next shows this command under way

    def _joint_state(self) -> np.ndarray:
        q = np.concatenate([arm.joint_state() for arm in self.arms])
        self._due = time.monotonic() + TICK_S
        return q

    def _observe(self) -> Observation:
        return Observation(self.frames(), self._joint_state(), time.time_ns())

    def disable(self) -> None:
        for arm in self.arms:
            arm.disable()

    def close(self) -> None:
        for arm in self.arms:
            if arm.enabled:
                arm.disable()
            arm.close()
        self.arms = []


# -- the calibration check: `python -m vptwin_rt.world.piper check --can-left can0 --can-right can1` ----------------
AGREE_MM = 3.0  # the model's flange within this of the arm's own end pose: the zero convention matches


def flange_pose(kin, q6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's link6 flange in the arm's base frame (m, 3x3): what the arm's end-pose feedback reports."""
    import pinocchio as pin  # lazy: pinocchio

    pin.framesForwardKinematics(kin.model, kin.data, np.r_[q6, np.zeros(kin.model.nq - 6)])
    frame = kin.data.oMf[kin.model.getFrameId("link6")]
    return frame.translation.copy(), frame.rotation.copy()


def end_pose(arm: PiperArm) -> tuple[np.ndarray, np.ndarray]:
    """The arm's own end pose (its controller's forward kinematics, frames 0x2A2-0x2A4) in m and a rotation."""
    from scipy.spatial.transform import Rotation  # lazy: scipy

    msg = arm.sdk.GetArmEndPoseMsgs()
    if not arm._fresh(msg, FEEDBACK_TIMEOUT_S):
        raise VPTwinError(f"piper: the {arm.side} arm ({arm.can_name}) sends no end-pose feedback")
    p = msg.end_pose
    xyz = np.array([p.X_axis, p.Y_axis, p.Z_axis]) / UM_PER_M
    rpy = np.array([p.RX_axis, p.RY_axis, p.RZ_axis]) / 1000
    return xyz, Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()


def calibration(arm: PiperArm) -> dict:
    """The arm's measured pose against the rig model's: the flange from its own end-pose feedback and from the
    model at its joint feedback, read with either zero convention; the TCP's world position by the model."""
    from vptwin_rt.world.ik import ArmKinematics  # lazy: pinocchio

    kin = ArmKinematics(arm.side)
    joints, grip = arm.state()
    measured, rot = end_pose(arm)
    out = {"arm": arm.side, "can": arm.can_name, "gripper_m": grip / UM_PER_M}
    for name, dh_offset in (("new_zero", True), ("old_zero", False)):
        q = from_sdk(joints, grip, dh_offset)[:6]
        pos, model_rot = flange_pose(kin, q)
        turn = np.degrees(np.arccos(np.clip((np.trace(rot.T @ model_rot) - 1) / 2, -1.0, 1.0)))
        out[name] = {"q": q.round(4).tolist(), "flange_mm": float(np.linalg.norm(pos - measured) * 1000),
                     "rotation_deg": float(turn), "tcp_world": kin.fk(q)[0].round(4).tolist()}
    return out


def check_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vptwin_rt.world.piper check",
                                description="Compare each arm's own end pose with the rig model's (docs/rig.md)")
    p.add_argument("command", choices=["check"])
    p.add_argument("--can-left", default="can0")
    p.add_argument("--can-right", default="can1")
    args = p.parse_args(argv)
    arms: list[PiperArm] = []
    try:
        for side, name in zip(rig.ARMS, (args.can_left, args.can_right)):
            arms.append(PiperArm(side, name, dh_offset=True))
        time.sleep(0.2)  # the end-pose frames come at their own pace
        for arm in arms:
            r = calibration(arm)
            print(f"{r['arm']} arm ({r['can']}): gripper open {r['gripper_m'] * 1000:.1f} mm")
            for name, flag in (("new_zero", "(the default)"), ("old_zero", "(--piper-old-zero)")):
                c = r[name]
                verdict = "agrees" if c["flange_mm"] <= AGREE_MM else "disagrees"
                print(f"  {name} {flag}: joints {c['q']} rad; the model's flange is {c['flange_mm']:.1f} mm and "
                      f"{c['rotation_deg']:.2f} deg from the arm's own end pose: {verdict}; the model's TCP at "
                      f"{c['tcp_world']} m (world)")
    except VPTwinError as exc:
        print(exc, file=sys.stderr)
        return 1
    finally:
        for arm in arms:
            arm.close()
    return 0


if __name__ == "__main__":
    sys.exit(check_main())
