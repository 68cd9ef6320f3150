"""Pinocchio per-arm kinematics agree with the MuJoCo arm; DLS IK reaches FK-generated targets."""

import mujoco
import numpy as np
import pytest

from vptwin_rt.world import rig
from vptwin_rt.world.ik import ArmKinematics, pitched_rotation, reachable_pitch, solve
from vptwin_rt.world.sim import build_scene, compile_spec


@pytest.mark.parametrize("arm", rig.ARMS)
def test_fk_matches_mujoco(arm):
    model = compile_spec(build_scene([]))
    data = mujoco.MjData(model)
    kin = ArmKinematics(arm)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(kin.lower, kin.upper)
        for i in range(6):
            data.qpos[model.joint(f"{arm}/joint{i + 1}").qposadr[0]] = q[i]
        mujoco.mj_forward(model, data)
        pos, rot = kin.fk(q)
        np.testing.assert_allclose(pos, data.site(f"{arm}/tcp").xpos, atol=1e-9)
        np.testing.assert_allclose(rot, data.site(f"{arm}/tcp").xmat.reshape(3, 3), atol=1e-9)


def test_ik_roundtrip():
    kin = ArmKinematics("right")
    rng = np.random.default_rng(2)
    solved = 0
    for _ in range(30):
        q_true = rng.uniform(kin.lower * 0.6, kin.upper * 0.6)
        q_true[1] = abs(q_true[1]) + 0.3
        q_true[2] = -abs(q_true[2]) - 0.3
        pos, rot = kin.fk(q_true)
        res = solve(kin, rot, pos, rig.HOME_Q)
        if res.ok:
            solved += 1
            p2, r2 = kin.fk(res.q)
            assert np.linalg.norm(p2 - pos) < 1e-3
            assert np.all(res.q >= kin.lower - 1e-9) and np.all(res.q <= kin.upper + 1e-9)
    assert solved >= 24


def test_every_marker_reachable_by_a_pitched_tool():
    for name, (x, y) in rig.MARKERS.items():
        arm = "left" if x < -0.1 else "right"
        kin = ArmKinematics(arm)
        target = np.array([x, y, rig.TABLE_TOP_Z + 0.045])
        found = reachable_pitch(kin, target, target[:2] - kin.base_pos[:2], rig.HOME_Q,
                                pitches=(40, 50, 30, 60, 20, 70, 10, 0))
        assert found is not None, name
        pos, rot = kin.fk(found[1].q)
        assert np.linalg.norm(pos - target) < 1e-3
        np.testing.assert_allclose(rot, pitched_rotation(target[:2] - kin.base_pos[:2], found[0]), atol=2e-2)
