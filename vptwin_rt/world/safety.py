"""Safety, the same for every robot driver: `SafeDriver` wraps any `RobotDriver` and passes each command through
the rig's limits before the driver sees it.

Per command, in this order (each change is an event: printed as one `safety:` line and counted):

* joint speed: a joint moves at most `max_speed` x the time since the previous command (the driver's own clock,
  at least one 1/15 s tick) away from that command; clipped;
* jump: at most `max_jump` away from the measured joint state; clipped;
* joint limits: the rig model's joint ranges and the gripper's travel; clipped;
* workspace: an arm whose gripper TCP (forward kinematics of the clipped command) would leave the box over
  the table is refused: that arm holds its previous command; the other arm goes on.

Clipping, not refusing, for the first three: a clipped command still moves toward its target, at the allowed
pace, and the stream of commands goes on. A command that is not 14 finite numbers is refused with an error.

Watchdog: while commands stream in, `poll()` (the driver's owner calls it between commands; drivers are not
thread-safe) holds the measured position once when none came for `watchdog_s`; `idle()` says the stream ended
on purpose (a chunk executed in full), so nothing is held then. Emergency stop: an `EmergencyStop` latch
(tripped by SIGINT / SIGTERM or a message on `topics.ESTOP`); the next `step` or `poll` holds the measured
position, then disables the driver (its `disable()` where it has one, else `close()`), and every later command
raises `EmergencyStopped`.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from google.protobuf.message import DecodeError

from schemas import messages as m
from schemas import topics
from vptwin_rt.errors import VPTwinError

if TYPE_CHECKING:  # the world package loads MuJoCo
    from vptwin_rt.world.driver import Observation, RobotDriver

TICK_S = 1.0 / topics.FPS
# The defaults are wide enough for the scripted demonstrations, whose wrist flips move joints 4 and 6 by up to
# 3.01 rad in one tick (grasp_cup relocate, the drawer families); the Piper's datasheet speeds are 3-4 rad/s,
# so a real arm wants tighter ones (docs/rig.md).
MAX_JOINT_JUMP = math.pi  # rad from the measured position, per command
MAX_JOINT_SPEED = MAX_JOINT_JUMP / TICK_S  # rad/s
WATCHDOG_S = 0.5
# The workspace box around the table top (world frame, m): this far past the table's sides, behind the arm
# bases and beyond the far edge, from just under the table top (a gripper pressing on it) to this high above it.
BOX_SIDE_MARGIN = 0.05
BOX_BEHIND_BASES = 0.15
BOX_BEYOND_FAR_EDGE = 0.15
BOX_BELOW_TABLE = 0.02
BOX_HEIGHT = 0.60

_WHAT = {"speed": "faster than the joint speed limit", "jump": "too far from the measured position",
         "limit": "outside the joint limits"}


@dataclass(frozen=True, eq=False)
class SafetyLimits:
    """Per joint of the 14-D command (rad; m for the grippers) and the box the gripper TCPs stay in."""

    lower: np.ndarray
    upper: np.ndarray
    max_speed: np.ndarray  # per second
    max_jump: np.ndarray  # from the measured state, per command
    box_lo: np.ndarray  # (3,) world frame, m
    box_hi: np.ndarray
    watchdog_s: float | None  # None: no watchdog
    arms: tuple[str, ...]  # 7 command entries each, in order
    tcp: Callable[[str, np.ndarray], np.ndarray]  # (arm, its 6 joint angles) -> world TCP position


def rig_limits(max_joint_speed: float = MAX_JOINT_SPEED, max_joint_jump: float = MAX_JOINT_JUMP,
               watchdog_s: float | None = WATCHDOG_S) -> SafetyLimits:
    """The rig's limits: joint ranges from its model (the MJCF `world.rig` generates for MuJoCo, read through
    the arm kinematics that also give the TCP), the gripper's travel, the box over the table."""
    from vptwin_rt.world import rig  # lazy: mujoco
    from vptwin_rt.world.ik import ArmKinematics  # lazy: pinocchio

    kinematics = {arm: ArmKinematics(arm) for arm in rig.ARMS}
    grip = rig.GRIPPER_MAX_OPENING

    def per_arm(joints: float, gripper: float) -> np.ndarray:
        return np.tile(np.r_[np.full(6, joints), gripper], len(rig.ARMS))

    base_y = min(pos[1] for pos in rig.ARM_BASES.values())
    half_x, half_y = rig.TABLE_SIZE[0] / 2, rig.TABLE_SIZE[1] / 2
    return SafetyLimits(
        lower=np.concatenate([np.r_[kinematics[arm].lower, 0.0] for arm in rig.ARMS]),
        upper=np.concatenate([np.r_[kinematics[arm].upper, grip] for arm in rig.ARMS]),
        max_speed=per_arm(max_joint_speed, grip / TICK_S), max_jump=per_arm(max_joint_jump, grip),
        box_lo=np.array([-half_x - BOX_SIDE_MARGIN, base_y - BOX_BEHIND_BASES, rig.TABLE_TOP_Z - BOX_BELOW_TABLE]),
        box_hi=np.array([half_x + BOX_SIDE_MARGIN, half_y + BOX_BEYOND_FAR_EDGE, rig.TABLE_TOP_Z + BOX_HEIGHT]),
        watchdog_s=watchdog_s, arms=rig.ARMS, tcp=lambda arm, q6: kinematics[arm].fk(q6)[0])


@dataclass(frozen=True)
class SafetyEvent:
    kind: str  # speed, jump, limit, workspace, watchdog, estop
    time_ns: int  # the driver's time of the observation the command was issued at (0 before a reset)
    detail: str


class EmergencyStopped(VPTwinError):
    pass


class EmergencyStop:
    """A latch: tripped once (a signal, a bus message, from any thread), it stays so; the first reason is kept."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._reason: str | None = None

    def trigger(self, reason: str) -> None:
        with self._lock:
            if self._reason is None:
                self._reason = reason

    @property
    def reason(self) -> str | None:
        return self._reason

    def check(self) -> None:
        if self._reason is not None:
            raise EmergencyStopped(f"emergency stop ({self._reason}): the robot was held and disabled; start it "
                                   "again to go on")


def estop_reason(payload: bytes) -> str:
    """The reason a sample on `topics.ESTOP` gives: its `EmergencyStop.reason`, or its bytes as text where they
    do not decode (any sample stops: it is never refused)."""
    try:
        text = m.EmergencyStop.FromString(payload).reason.strip()
    except DecodeError:
        text = payload.decode(errors="replace").strip()
    return f"bus message: {text}" if text else "bus message"


def print_event(event: SafetyEvent) -> None:
    print(f"safety: {event.detail}", file=sys.stderr, flush=True)


class SafeDriver:
    """A `RobotDriver` whose commands pass the rig's limits first (see the module's docstring)."""

    def __init__(self, driver: RobotDriver, limits: SafetyLimits, *, estop: EmergencyStop | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_event: Callable[[SafetyEvent], None] = print_event) -> None:
        self.driver, self.limits = driver, limits
        self.estop = estop or EmergencyStop()
        self.counts: Counter[str] = Counter()  # events by kind
        self.obs: Observation | None = None  # the driver's latest observation
        self.sent: np.ndarray | None = None  # the last command the driver got (after a reset: where the arm was)
        self._sent_ns = 0  # the driver's time when it got it
        self._clock, self._on_event = clock, on_event
        self._last_command_s: float | None = None  # on `clock`; None: the watchdog is not armed
        self._halted = self._closed = False

    # -- RobotDriver ------------------------------------------------------------------------------------------
    def reset(self, layout, seed: int | None = None) -> Observation:
        self._refuse_if_stopped()
        self.obs = self.driver.reset(layout, seed=seed)
        self.sent, self._sent_ns = np.asarray(self.obs.joint_state, float).copy(), self.obs.time_ns
        self._last_command_s = None
        return self.obs

    def step(self, action14: np.ndarray) -> Observation:
        self._refuse_if_stopped()
        if self.obs is None:
            raise VPTwinError("robot: a command before the first reset")
        return self._send(self.check(action14), arm_watchdog=True)

    def observe(self) -> Observation:
        """The next observation without a command (a follower moved by its leader arm, not by us)."""
        self._refuse_if_stopped()
        self.obs = self.driver.observe()
        self.sent, self._sent_ns = np.asarray(self.obs.joint_state, float).copy(), self.obs.time_ns
        return self.obs

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.driver.close()

    # -- the checks -------------------------------------------------------------------------------------------
    def check(self, action14: np.ndarray) -> np.ndarray:
        """The command the driver would get for `action14` now (events for what had to change)."""
        command = np.asarray(action14, float)
        if command.shape != (topics.ACTION_DIM,) or not np.all(np.isfinite(command)):
            raise VPTwinError(f"safety: a command is {topics.ACTION_DIM} finite numbers, not {command.shape} "
                              f"{np.array2string(command.ravel()[:16], precision=3)}; refused")
        lim, t_ns = self.limits, self.obs.time_ns
        measured = np.asarray(self.obs.joint_state, float)
        reach = lim.max_speed * max((t_ns - self._sent_ns) / 1e9, TICK_S)
        command = self._clip("speed", command, self.sent - reach, self.sent + reach, t_ns)
        command = self._clip("jump", command, measured - lim.max_jump, measured + lim.max_jump, t_ns)
        command = self._clip("limit", command, lim.lower, lim.upper, t_ns)
        for k, arm in enumerate(lim.arms):
            part = slice(7 * k, 7 * k + 7)
            tcp = lim.tcp(arm, command[part][:6])
            if np.all(tcp >= lim.box_lo) and np.all(tcp <= lim.box_hi):
                continue
            command[part] = self.sent[part]
            self._event("workspace", t_ns, f"the {arm} gripper would leave the workspace box (TCP at "
                                           f"{np.array2string(tcp, precision=3)} m): that arm holds its previous "
                                           "command")
        return command

    def _clip(self, kind: str, command: np.ndarray, lo: np.ndarray, hi: np.ndarray, t_ns: int) -> np.ndarray:
        clipped = np.clip(command, lo, hi)
        changed = np.flatnonzero(clipped != command)
        if changed.size:
            joints = ", ".join(f"{topics.JOINT_NAMES[i]} {command[i]:+.4f} -> {clipped[i]:+.4f}" for i in changed)
            self._event(kind, t_ns, f"command {_WHAT[kind]}, clipped: {joints}")
        return clipped

    # -- watchdog and emergency stop ----------------------------------------------------------------------------
    def poll(self) -> tuple[np.ndarray, Observation] | None:
        """Between commands: a tripped emergency stop holds and disables, a lapsed watchdog holds. Returns (the
        hold command, the observation it was issued at) when the driver was commanded, else None."""
        if self.estop.reason is not None:
            return self._halt()
        wait = self.limits.watchdog_s
        if self._last_command_s is None or wait is None:
            return None
        quiet = self._clock() - self._last_command_s
        if quiet <= wait:
            return None
        self._last_command_s = None  # once per stall: the next command arms it again
        self._event("watchdog", self.obs.time_ns, f"no command for {quiet:.2f} s (watchdog {wait:g} s): holding "
                                                  "at the measured position")
        return self._hold()

    def idle(self) -> None:
        """The commands stopped on purpose (a chunk done): the watchdog waits for the next one."""
        self._last_command_s = None

    def halt(self, reason: str) -> tuple[np.ndarray, Observation] | None:
        """Emergency stop now: hold at the measured position, then disable the driver."""
        self.estop.trigger(reason)
        return self._halt()

    def _halt(self) -> tuple[np.ndarray, Observation] | None:
        if self._halted or self._closed:
            return None
        self._halted = True
        t_ns = self.obs.time_ns if self.obs is not None else 0
        self._event("estop", t_ns, f"emergency stop ({self.estop.reason}): holding at the measured position, then "
                                   "disabling the driver")
        try:
            return self._hold() if self.obs is not None else None
        finally:
            disable = getattr(self.driver, "disable", None)  # a driver that can switch its motors off
            if disable is not None:
                disable()
            else:
                self.close()

    def _hold(self) -> tuple[np.ndarray, Observation]:
        before = self.obs
        command = np.clip(np.asarray(before.joint_state, float), self.limits.lower, self.limits.upper)
        self._send(command, arm_watchdog=False)
        return command, before

    def _refuse_if_stopped(self) -> None:
        if self.estop.reason is not None:
            self._halt()
            self.estop.check()

    def _send(self, command: np.ndarray, *, arm_watchdog: bool) -> Observation:
        issued_ns = self.obs.time_ns
        self.obs = self.driver.step(command)
        self.sent, self._sent_ns = command, issued_ns
        if arm_watchdog:
            self._last_command_s = self._clock()
        return self.obs

    def _event(self, kind: str, t_ns: int, detail: str) -> None:
        self.counts[kind] += 1
        self._on_event(SafetyEvent(kind, t_ns, detail))
