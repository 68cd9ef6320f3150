"""Counterfactual failure perturbations (Appendix "Fail-dest construction"): the sampler and the action rewrite.

This module is pure math over arrays. Kinematics come in as callables (`fk(arm, q6) -> xyz`,
`ik(arm, xyz, q_init) -> q6`) so the rules are testable without a simulator; `synth.py` wires them to the rig.

* Onset: grasp and never-open keep the demonstration until five frames before the first gripper-open event;
  fail-close keeps the pull-and-release and starts five frames after the release. Demonstrations whose gripper
  is already open when the arm sets off (every scripted one) have no such event: the arrival at the pre-grasp
  pose (the fingertip within PREGRASP_RADIUS_M of where it closes, to stay) takes its place (docs/twin.md).
* A plan is kept only if its outcome fails the way the mode says and the camera shows it (`shows_motion`).
* Cartesian displacements of the active arm's fingertip after onset get axis signs with Pr(s_x=-1)=Pr(s_z=-1)=0.7,
  Pr(s_y=+1)=0.7 (s_x=s_z=+1 is turned into s_x=-1), a scale U(0.75,1.25), plus a wandering term of amplitude
  U(2,6) cm and period U(12,28) frames.
* Gripper: inversion / held-open / held-closed / toggling with probabilities 0.25/0.20/0.20/0.35, toggling
  intervals 6-16 frames.
* Fingertip targets are clipped to x in [-0.22,0.22] m, z in [0.78,1.28] m above the floor and the original y range
  widened by 0.08 m each end; the joints are clipped to their limits.
* Some drawer modes hold the other arm fixed from the onset (the sign-flip frame) on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from vptwin_rt.errors import VPTwinError

MODES = ("grasp", "never_open", "fail_close")
MODE_FAMILIES = {"grasp": "grasp_cup", "never_open": "open_close_drawer", "fail_close": "open_close_drawer"}
ONSET_LEAD_FRAMES = 5
# The scripted approach pauses ~11 cm from the grasp point before its final descent: inside this radius the arm
# is at its pre-grasp pose, where a teleoperator opens the gripper (the paper's onset event).
PREGRASP_RADIUS_M = 0.12
# A failure the camera does not show can neither teach nor test a video model: a plan whose seed-0 video never
# changes after the onset by this mean squared difference (8-bit levels) is drawn again. An arm in view moves a
# 64 px frame by 150-5000, a twin render with the arm out of view by 0-5.
VISIBLE_MSE = 20.0
PR_SX_NEG = 0.7
PR_SY_POS = 0.7
PR_SZ_NEG = 0.7
SCALE_RANGE = (0.75, 1.25)
WANDER_AMPLITUDE_M = (0.02, 0.06)
WANDER_PERIOD_FRAMES = (12.0, 28.0)
GRIPPER_MODES = ("inversion", "held_open", "held_closed", "toggling")
GRIPPER_MODE_PROBS = (0.25, 0.20, 0.20, 0.35)
TOGGLE_INTERVAL_FRAMES = (6, 16)
PR_HOLD_OTHER_ARM = 0.5  # "some drawer modes": half of the drawer plans hold the passive arm
FINGERTIP_X_M = (-0.22, 0.22)
FINGERTIP_Z_FLOOR_M = (0.78, 1.28)
FINGERTIP_Y_MARGIN_M = 0.08

Kinematics = Callable[[str, np.ndarray], np.ndarray]  # (arm, q6) -> fingertip xyz
InverseKinematics = Callable[[str, int, np.ndarray, np.ndarray], np.ndarray]  # (arm, frame, xyz, q_init) -> q6
ARM_SLICES = {"left": slice(0, 6), "right": slice(7, 13)}
GRIPPER_INDEX = {"left": 6, "right": 13}


@dataclass(frozen=True)
class FailurePlan:
    """Everything random about one failure: recorded with the failure episode."""

    mode: str
    onset: int
    arm: str
    signs: tuple[int, int, int]
    scale: float
    wander_amplitude_m: float
    wander_period_frames: float
    wander_direction: tuple[float, float, float]
    gripper_mode: str
    toggle_intervals: tuple[int, ...]
    hold_other_arm: bool

    def record(self) -> dict[str, str]:
        return {f"failure.{k}": str(v) for k, v in asdict(self).items()}


def crossings(gripper: np.ndarray) -> tuple[list[int], list[int]]:
    """Frames where the gripper command crosses the middle of its range upward (open) and downward (close)."""
    g = np.asarray(gripper, dtype=float)
    lo, hi = float(g.min()), float(g.max())
    if hi - lo < 1e-4:
        return [], []
    mid = 0.5 * (lo + hi)
    above = g > mid
    opens = [int(t) for t in np.flatnonzero(~above[:-1] & above[1:]) + 1]
    closes = [int(t) for t in np.flatnonzero(above[:-1] & ~above[1:]) + 1]
    return opens, closes


def pregrasp_frame(tip: np.ndarray, close: int) -> int:
    """First frame from which the fingertip stays within PREGRASP_RADIUS_M of its position at `close`."""
    distance = np.linalg.norm(tip[: close + 1] - tip[close], axis=1)
    outside = np.flatnonzero(distance > PREGRASP_RADIUS_M)
    return int(outside[-1]) + 1 if outside.size else 0


def active_arm(actions: np.ndarray) -> str:
    """The arm that does the task: the longer joint-space path."""
    length = {arm: float(np.abs(np.diff(actions[:, s], axis=0)).sum()) for arm, s in ARM_SLICES.items()}
    return max(length, key=length.get)


def onset_frame(mode: str, actions: np.ndarray, arm: str, fk: Kinematics | None = None) -> int:
    """The first perturbed frame of `mode` (Appendix rules). `fk` (arm, q6) -> fingertip xyz is needed only for a
    demonstration that starts with an open gripper. Raises VPTwinError when the episode lacks the event."""
    if mode not in MODES:
        raise VPTwinError(f"unknown failure mode {mode!r}; expected one of {', '.join(MODES)}")
    g = actions[:, GRIPPER_INDEX[arm]]
    opens, closes = crossings(g)
    if mode == "fail_close":
        # The release is the first opening after the gripper closed on the handle.
        if not closes:
            raise VPTwinError("fail_close: the active gripper never closes in this episode")
        releases = [t for t in opens if t > closes[0]]
        if not releases:
            raise VPTwinError("fail_close: the active gripper never releases after closing")
        onset = releases[0] + ONSET_LEAD_FRAMES
    else:
        before_close = [t for t in opens if not closes or t < closes[0]]
        if before_close:
            event = before_close[0]
        else:
            # Open from the start: perturbing from the first motion sent the whole approach astray, often above
            # or beside the camera's view, so that half the grasp failures never showed the arm.
            if not closes:
                raise VPTwinError(f"{mode}: the active gripper neither opens nor closes in this episode")
            if fk is None:
                raise VPTwinError(f"{mode}: the gripper is open from the start; the pre-grasp onset needs kinematics")
            tip = np.stack([fk(arm, q) for q in actions[:, ARM_SLICES[arm]]])
            event = pregrasp_frame(tip, closes[0])
        onset = max(0, event - ONSET_LEAD_FRAMES)
    if not 0 <= onset < len(actions) - 1:
        raise VPTwinError(f"{mode}: onset frame {onset} is outside the episode (0..{len(actions) - 1})")
    return onset


def shows_motion(frames: np.ndarray, onset: int) -> bool:
    """Whether some frame after `onset` differs from the onset frame by VISIBLE_MSE (frames: N x H x W x 3)."""
    after = np.asarray(frames[onset + 1 :], dtype=np.float32)
    if not len(after):
        return False
    reference = np.asarray(frames[onset], dtype=np.float32)
    return bool(((after - reference) ** 2).mean(axis=(1, 2, 3)).max() >= VISIBLE_MSE)


def sample_signs(rng: np.random.Generator) -> tuple[int, int, int]:
    sx = -1 if rng.random() < PR_SX_NEG else 1
    sy = 1 if rng.random() < PR_SY_POS else -1
    sz = -1 if rng.random() < PR_SZ_NEG else 1
    if sx == 1 and sz == 1:
        sx = -1
    return sx, sy, sz


def sample_toggle_intervals(n_frames: int, rng: np.random.Generator) -> tuple[int, ...]:
    lo, hi = TOGGLE_INTERVAL_FRAMES
    out, total = [], 0
    while total < n_frames:
        out.append(int(rng.integers(lo, hi + 1)))
        total += out[-1]
    return tuple(out)


def sample_plan(mode: str, actions: np.ndarray, rng: np.random.Generator,
                fk: Kinematics | None = None) -> FailurePlan:
    arm = active_arm(actions)
    onset = onset_frame(mode, actions, arm, fk)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    gripper_mode = GRIPPER_MODES[int(rng.choice(len(GRIPPER_MODES), p=GRIPPER_MODE_PROBS))]
    return FailurePlan(
        mode=mode,
        onset=onset,
        arm=arm,
        signs=sample_signs(rng),
        scale=float(rng.uniform(*SCALE_RANGE)),
        wander_amplitude_m=float(rng.uniform(*WANDER_AMPLITUDE_M)),
        wander_period_frames=float(rng.uniform(*WANDER_PERIOD_FRAMES)),
        wander_direction=tuple(float(v) for v in direction),
        gripper_mode=gripper_mode,
        toggle_intervals=sample_toggle_intervals(len(actions) - onset, rng) if gripper_mode == "toggling" else (),
        hold_other_arm=mode != "grasp" and bool(rng.random() < PR_HOLD_OTHER_ARM),
    )


def perturb_fingertip(tip: np.ndarray, plan: FailurePlan) -> np.ndarray:
    """Signed, scaled displacements from the onset position plus the wandering term; frames before onset unchanged."""
    out = np.array(tip, dtype=float, copy=True)
    t0 = plan.onset
    tau = np.arange(len(tip) - t0, dtype=float)
    displacement = (tip[t0:] - tip[t0]) * np.asarray(plan.signs, dtype=float) * plan.scale
    wander = plan.wander_amplitude_m * np.sin(2 * np.pi * tau / plan.wander_period_frames)[:, None]
    out[t0:] = tip[t0] + displacement + wander * np.asarray(plan.wander_direction)
    return out


def fingertip_box(tip_original: np.ndarray, floor_z_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the fingertip box in a world frame whose floor is at z = `floor_z_m` (the rig's floor is z = 0)."""
    y = tip_original[:, 1]
    lo = np.array([FINGERTIP_X_M[0], y.min() - FINGERTIP_Y_MARGIN_M, FINGERTIP_Z_FLOOR_M[0] + floor_z_m])
    hi = np.array([FINGERTIP_X_M[1], y.max() + FINGERTIP_Y_MARGIN_M, FINGERTIP_Z_FLOOR_M[1] + floor_z_m])
    return lo, hi


def perturb_gripper(g: np.ndarray, plan: FailurePlan, open_value: float, closed_value: float) -> np.ndarray:
    out = np.array(g, dtype=float, copy=True)
    t0 = plan.onset
    if plan.gripper_mode == "inversion":
        out[t0:] = open_value + closed_value - g[t0:]
    elif plan.gripper_mode == "held_open":
        out[t0:] = open_value
    elif plan.gripper_mode == "held_closed":
        out[t0:] = closed_value
    else:  # toggling: alternate, starting opposite to the command at onset
        state_open = g[t0] < 0.5 * (open_value + closed_value)
        t = t0
        for length in plan.toggle_intervals:
            out[t : t + length] = open_value if state_open else closed_value
            state_open = not state_open
            t += length
    return out




def apply_plan(
    actions: np.ndarray,
    plan: FailurePlan,
    fk: Kinematics,
    ik: InverseKinematics,
    joint_limits: tuple[np.ndarray, np.ndarray],
    gripper_limits: tuple[float, float],
    floor_z_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The perturbed 14-D action trajectory and the clipped fingertip targets of the active arm.

    `joint_limits` are (lower, upper) 6-vectors of one arm (both arms share them); `gripper_limits` (closed, open)."""
    a = np.array(actions, dtype=float, copy=True)
    arm, t0 = plan.arm, plan.onset
    s = ARM_SLICES[arm]
    tip = np.stack([fk(arm, q) for q in a[:, s]])
    lo, hi = fingertip_box(tip, floor_z_m)
    target = np.clip(perturb_fingertip(tip, plan), lo, hi)
    q = a[t0, s].copy()
    for t in range(t0, len(a)):
        q = np.clip(ik(arm, t, target[t], q), joint_limits[0], joint_limits[1])
        a[t, s] = q
    gi = GRIPPER_INDEX[arm]
    closed, opened = gripper_limits
    a[:, gi] = np.clip(perturb_gripper(a[:, gi], plan, opened, closed), closed, opened)
    if plan.hold_other_arm:
        other = "left" if arm == "right" else "right"
        held = np.r_[ARM_SLICES[other].start : ARM_SLICES[other].stop, GRIPPER_INDEX[other]]
        a[t0:, held] = a[t0, held]
    return a, target
