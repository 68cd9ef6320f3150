"""Outcome checks: synthetic trajectories with known answers, and deliberately failed executions."""

import numpy as np
import pytest

from vptwin_rt.world.demos import run_demo
from vptwin_rt.world.families import relocation_target
from vptwin_rt.world.outcomes import PoseTrajectory, check_outcome, tilt_deg
from vptwin_rt.world.rig import TABLE_TOP_Z

UP = np.array([1.0, 0, 0, 0])


def _cup_traj(heights, xy_end=(0.0, 0.0), tilt_end_deg=0.0, start=(0.0, 0.0)):
    T = len(heights)
    pos = np.zeros((T, 1, 3))
    pos[:, 0, :2] = start
    pos[-10:, 0, :2] = xy_end
    pos[:, 0, 2] = TABLE_TOP_Z + np.asarray(heights)
    quat = np.tile(UP, (T, 1, 1))
    half = np.radians(tilt_end_deg) / 2
    quat[-10:, 0] = [np.cos(half), np.sin(half), 0, 0]
    return PoseTrajectory(["cup"], pos, quat)


def test_tilt_matches_rotation_angle():
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("xyz", [20, -10, 70], degrees=True)
    ref = np.degrees(np.arccos(q.as_matrix()[2, 2]))
    x, y, z, w = q.as_quat()
    assert tilt_deg(np.array([w, x, y, z])) == pytest.approx(ref)


def test_grasp_cup_criteria():
    lift = np.r_[np.zeros(10), np.linspace(0, 0.07, 10), np.full(10, 0.07), np.linspace(0.07, 0, 10), np.zeros(20)]
    assert check_outcome("grasp_cup", "green", _cup_traj(lift)).success
    low = lift * (0.04 / 0.07)  # only 4 cm: below the paper's 5 cm
    assert check_outcome("grasp_cup", "green", _cup_traj(low)).failure_mode == "not_lifted"
    assert check_outcome("grasp_cup", "green", _cup_traj(lift, tilt_end_deg=80)).failure_mode == "tipped_over"
    assert check_outcome("grasp_cup", "green", _cup_traj(lift, xy_end=(0.12, 0))).failure_mode == "misplaced"
    start = np.array([0.2, 0.0])
    target = relocation_target(start)
    assert np.linalg.norm(target - start) == pytest.approx(0.08)
    ok = _cup_traj(lift, xy_end=target, start=start)
    assert check_outcome("grasp_cup", "green-relocate", ok).success
    assert not check_outcome("grasp_cup", "green", ok).success  # relocated is not "returned near start"


def _drawer_traj(openings):
    T = len(openings)
    pos = np.zeros((T, 2, 3))
    pos[:, 0, 1] = -np.asarray(openings)  # tray slides toward -y
    return PoseTrajectory(["drawer", "drawer/cabinet"], pos, np.tile(UP, (T, 2, 1)))


def test_drawer_criteria():
    up_down = np.r_[np.linspace(0, 0.12, 20), np.linspace(0.12, 0.01, 20), np.full(10, 0.01)]
    assert check_outcome("open_close_drawer", "default", _drawer_traj(up_down)).success
    assert check_outcome("open_close_drawer", "default", _drawer_traj(up_down * 0.6)).failure_mode == "never_opened"
    stays = np.r_[np.linspace(0, 0.12, 20), np.linspace(0.12, 0.05, 20), np.full(10, 0.05)]
    assert check_outcome("open_close_drawer", "default", _drawer_traj(stays)).failure_mode == "not_closed"


def test_unknown_family_is_a_user_error():
    from vptwin_rt.errors import VPTwinError

    with pytest.raises(VPTwinError):
        check_outcome("juggle", "x", _cup_traj(np.zeros(20)))


def test_failed_grasp_execution_is_rejected():
    """Keep the gripper open the whole episode: the cup is never lifted."""
    def never_close(actions):
        actions = actions.copy()
        actions[:, 6] = actions[:, 13] = 0.08
        return actions

    ep = run_demo("grasp_cup", "center", seed=0, size=32, action_hook=never_close)
    assert not ep.outcome.success and ep.outcome.failure_mode == "not_lifted"


def test_failed_drawer_execution_is_rejected():
    """Stop right after the pull: opened but never closed."""
    ep = run_demo("open_close_drawer", "center", seed=0, size=32, action_hook=lambda a: a[:60])
    assert not ep.outcome.success and ep.outcome.failure_mode == "not_closed"
