"""ACTION-IK: symbolic waypoints -> a 15 Hz 14-D joint chunk (Pinocchio DLS IK, 2 cm Cartesian vias).

Every Cartesian segment is cut into linear pieces of at most `MAX_VIA_M` (orientation slerped); each via is
solved by damped least squares warm-started from the previous one, and the joint vias are played back on a
minimum-jerk profile over the waypoint's duration. The arm not named by a waypoint holds its joints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vptwin_rt.planner.skills import Waypoint
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.sim import CONTROL_HZ

MAX_VIA_M = 0.02


@dataclass
class Chunk:
    actions: np.ndarray  # (N, 14)
    phase_ends: list[int]  # row index of each waypoint's last frame
    vias: list[np.ndarray] = field(default_factory=list)  # per waypoint: Cartesian vias (k, 3) (empty for HOME)
    ik_failures: list[str] = field(default_factory=list)

    @property
    def end_q(self) -> np.ndarray:
        return self.actions[-1].copy()


def _min_jerk(t: np.ndarray) -> np.ndarray:
    return 10 * t**3 - 15 * t**4 + 6 * t**5


def cartesian_vias(start: np.ndarray, end: np.ndarray, max_step: float = MAX_VIA_M) -> np.ndarray:
    """(k, 3) points after `start` up to `end`, evenly spaced, no two consecutive more than max_step apart."""
    n = max(1, int(np.ceil(np.linalg.norm(end - start) / max_step)))
    return start + np.linspace(0, 1, n + 1)[1:, None] * (end - start)


def action_ik(waypoints: list[Waypoint], q14: np.ndarray, kin: dict[str, ikm.ArmKinematics]) -> Chunk:
    q14 = np.asarray(q14, float).copy()
    rows, ends, all_vias, failures = [], [], [], []
    for wp in waypoints:
        k = rig.ARMS.index(wp.arm)
        q_arm = q14[7 * k:7 * k + 6].copy()
        if wp.pos is None and wp.primitive != "HOME":  # hold the joints where they are
            qs, vias = [q_arm, q_arm], np.zeros((0, 3))
        elif wp.pos is None:  # HOME: a joint-space move
            steps = max(2, int(np.ceil(np.abs(rig.HOME_Q - q_arm).max() / 0.1)) + 1)
            qs = [q_arm + (rig.HOME_Q - q_arm) * s for s in np.linspace(0, 1, steps)]
            vias = np.zeros((0, 3))
        else:  # a Cartesian move in vias of at most 2 cm
            pos0, rot0 = kin[wp.arm].fk(q_arm)
            vias = cartesian_vias(pos0, np.asarray(wp.pos, float))
            slerp = Slerp([0, 1], Rotation.from_matrix(np.stack([rot0, wp.rot])))
            qs, q = [q_arm], q_arm
            for j, p in enumerate(vias):
                res = ikm.solve(kin[wp.arm], slerp([(j + 1) / len(vias)]).as_matrix()[0], p, q)
                if not res.ok:
                    failures.append(f"{wp.role}: via {j} ({res.pos_err * 1000:.0f} mm off)")
                q = res.q
                qs.append(q)
        all_vias.append(vias)
        n = max(1, int(round(wp.duration_s * CONTROL_HZ)))
        t = (np.arange(n) + 1) / n
        u = np.linspace(0, 1, len(qs))
        qs_arr = np.asarray(qs)
        q_t = np.stack([np.interp(_min_jerk(t), u, qs_arr[:, j]) for j in range(6)], axis=1)
        grip0 = q14[7 * k + 6]
        grip = grip0 + (wp.jaw - grip0) * np.clip(t * 1.5, 0, 1)  # the jaw settles in the first 2/3
        block = np.tile(q14, (n, 1))
        block[:, 7 * k:7 * k + 6] = q_t
        block[:, 7 * k + 6] = grip
        rows.append(block)
        q14 = block[-1].copy()
        ends.append(sum(len(r) for r in rows) - 1)
    # Rounded to float32, the precision of a logged ActionChunk and of the sim pool's requests: what the twin
    # simulates and the robot executes is exactly what the trial log holds, in process or over the bus.
    return Chunk(np.concatenate(rows).astype(np.float32).astype(np.float64), ends, all_vias, failures)
