"""Per-arm kinematics on Pinocchio: forward kinematics and damped-least-squares IK for the Piper TCP.

Pinocchio's MJCF parser keeps only the first kinematic tree, so each arm gets its own model, built from the same
generator as the MuJoCo arm (`rig.single_arm_xml`), and world targets are mapped into that arm's base frame.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from vptwin_rt.world import rig


def base_pose(arm: str) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of an arm's base_link frame."""
    c, s = np.cos(rig.ARM_YAW), np.sin(rig.ARM_YAW)
    return np.asarray(rig.ARM_BASES[arm], float), np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def tool_rotation(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """Tool frame (columns x, y, z) whose z is `approach` and whose y (finger travel) is closest to `closing`."""
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    y = np.asarray(closing, float) - z * (np.asarray(closing, float) @ z)
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def pitched_rotation(heading_xy: np.ndarray, pitch_deg: float, closing: np.ndarray | None = None) -> np.ndarray:
    """Tool pointing along the horizontal `heading_xy`, tilted `pitch_deg` down (90 = straight down).

    Fingers close horizontally across the heading unless `closing` is given.
    """
    h = np.r_[np.asarray(heading_xy, float)[:2], 0.0]
    h /= np.linalg.norm(h)
    t = np.radians(pitch_deg)
    z = np.cos(t) * h + np.array([0, 0, -np.sin(t)])
    y = np.cross([0, 0, 1.0], h) if closing is None else np.asarray(closing, float)
    return tool_rotation(z, y)


@dataclass
class IKResult:
    q: np.ndarray  # 6 joint angles
    ok: bool
    pos_err: float  # metres
    rot_err: float  # radians


class ArmKinematics:
    """Pinocchio model of one Piper arm placed at its rig base; targets and results are in the world frame."""

    def __init__(self, arm: str):
        if arm not in rig.ARMS:
            raise ValueError(f"unknown arm {arm!r}; expected one of {rig.ARMS}")
        self.arm = arm
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "piper_single.xml")
            with open(path, "w") as f:
                f.write(rig.single_arm_xml())
            self.model = pin.buildModelFromMJCF(path)
        self.data = self.model.createData()
        self.tcp_frame = self.model.getFrameId("tcp")
        self.lower = self.model.lowerPositionLimit[:6].copy()
        self.upper = self.model.upperPositionLimit[:6].copy()
        self.base_pos, self.base_rot = base_pose(arm)

    def _q_full(self, q6: np.ndarray) -> np.ndarray:
        return np.r_[np.asarray(q6, float), np.zeros(self.model.nq - 6)]

    def servo_droop(self, q6: np.ndarray) -> np.ndarray:
        """World TCP offset (3,) at which the rig's position servos hold still when commanded to q6: they have no
        gravity compensation, so each joint settles g(q) / rig.ARM_SERVO_KP short of its target (5-7 mm down at
        the cloth scripts' reach)."""
        q = self._q_full(q6)
        dq = -pin.computeGeneralizedGravity(self.model, self.data, q)[:6] / rig.ARM_SERVO_KP
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.tcp_frame, pin.LOCAL_WORLD_ALIGNED)[:3, :6]
        return self.base_rot @ (jac @ dq)

    def fk(self, q6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World TCP position (3,) and rotation (3, 3) at joint angles q6."""
        pin.framesForwardKinematics(self.model, self.data, self._q_full(q6))
        frame = self.data.oMf[self.tcp_frame]
        return self.base_pos + self.base_rot @ frame.translation, self.base_rot @ frame.rotation

    def ik(self, rot_world: np.ndarray, pos_world: np.ndarray, q_seed: np.ndarray, iters: int = 200,
           damping: float = 1e-4, tol_pos: float = 1e-3, tol_rot: float = 1e-2, rot_weight: float = 1.0) -> IKResult:
        """Damped least squares on the world-aligned 6-D error [dp, log3(R_target R^T)], clipped to limits."""
        rot_local = self.base_rot.T @ np.asarray(rot_world, float)
        pos_local = self.base_rot.T @ (np.asarray(pos_world, float) - self.base_pos)
        q = self._q_full(np.clip(q_seed, self.lower, self.upper))
        weights = np.r_[np.ones(3), np.full(3, rot_weight)]
        dp = dr = np.inf
        for _ in range(iters):
            pin.framesForwardKinematics(self.model, self.data, q)
            frame = self.data.oMf[self.tcp_frame]
            err = np.r_[pos_local - frame.translation, pin.log3(rot_local @ frame.rotation.T)]
            dp, dr = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
            if dp < tol_pos and dr < tol_rot:
                break
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.tcp_frame,
                                           pin.LOCAL_WORLD_ALIGNED)[:, :6] * weights[:, None]
            step = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err * weights)
            q[:6] = np.clip(q[:6] + step, self.lower, self.upper)
        return IKResult(q[:6].copy(), dp < tol_pos and dr < tol_rot, dp, dr)


def heading_seeds(kin: ArmKinematics, pos_world: np.ndarray, seed: np.ndarray) -> list[np.ndarray]:
    """The warm-start seed, then canonical postures with joint 1 turned toward the target (DLS escapes
    the local minima a far-off joint 1 leaves it in)."""
    local = kin.base_rot.T @ (np.asarray(pos_world, float) - kin.base_pos)
    q1 = float(np.arctan2(local[1], local[0]))
    seeds = [np.asarray(seed, float)]
    for posture in (rig.HOME_Q, np.array([0, 1.8, -1.2, 0, 0.3, 0]), np.array([0, 2.4, -1.8, 0, 0.5, 0]),
                    np.array([0, 1.5, -0.6, 0, -0.4, 0])):
        s = posture.copy()
        s[0] = q1
        seeds.append(s)
    return seeds


def solve(kin: ArmKinematics, rot_world: np.ndarray, pos_world: np.ndarray, seed: np.ndarray) -> IKResult:
    """IK from the warm start, falling back to heading-aligned seeds; the best result if none converges."""
    best: IKResult | None = None
    for s in heading_seeds(kin, pos_world, seed):
        res = kin.ik(rot_world, pos_world, s)
        if res.ok:
            return res
        if best is None or res.pos_err + 0.1 * res.rot_err < best.pos_err + 0.1 * best.rot_err:
            best = res
    return best


def reachable_pitch(kin: ArmKinematics, pos_world: np.ndarray, heading_xy: np.ndarray, seed: np.ndarray,
                    pitches=(45, 55, 35, 65, 25, 75, 15, 85, 5), closing: np.ndarray | None = None
                    ) -> tuple[float, IKResult] | None:
    """The first tool pitch (degrees down) from `pitches` at which `pos_world` is reachable."""
    for pitch in pitches:
        res = solve(kin, pitched_rotation(heading_xy, pitch, closing), pos_world, seed)
        if res.ok:
            return float(pitch), res
    return None
