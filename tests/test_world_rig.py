"""The rig matches the paper's workspace numbers (Appendix "Platform and workspace")."""

import mujoco
import numpy as np
import pytest

from vptwin_rt.world import rig
from vptwin_rt.world.objects import Cup
from vptwin_rt.world.sim import JOINT_NAMES, Simulator, build_scene, compile_spec


@pytest.fixture(scope="module")
def model():
    return compile_spec(build_scene([]))


def test_table_top_and_bases(model):
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    table = model.geom("table")
    assert table.pos[2] + table.size[2] == pytest.approx(0.744, abs=1e-9)
    assert 2 * table.size[0] == pytest.approx(1.20) and 2 * table.size[1] == pytest.approx(0.60)
    for arm, xyz in {"left": (-0.316, -0.454, 0.755), "right": (0.301, -0.454, 0.755)}.items():
        np.testing.assert_allclose(d.body(f"{arm}/base_link").xpos, xyz, atol=1e-9)
        # the Piper's forward (+x of its base) faces the backdrop (+y)
        np.testing.assert_allclose(d.body(f"{arm}/base_link").xmat.reshape(3, 3)[:, 0], [0, 1, 0], atol=1e-6)


def test_markers(model):
    expected = {"center": (0, 0), "left": (-0.2, 0), "right": (0.2, 0), "far": (0, 0.2), "near": (0, -0.2)}
    for name, (x, y) in expected.items():
        g = model.geom(f"marker_{name}")
        assert g.pos[:2] == pytest.approx((x, y))
        assert 2 * g.size[0] == pytest.approx(0.025)
        assert g.rgba[0] > 0.7 and g.rgba[1] < 0.2


def test_camera_pose(model):
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    cam = d.camera("third_view")
    np.testing.assert_allclose(cam.xpos, (0.007, -0.451, 1.0), atol=1e-9)
    r = cam.xmat.reshape(3, 3)
    forward = -r[:, 2]
    assert np.degrees(np.arcsin(-forward[2])) == pytest.approx(25.0, abs=1e-6)  # pitch down
    assert np.degrees(np.arctan2(-forward[0], forward[1])) == pytest.approx(0.0, abs=1e-6)  # zero yaw
    # roll: rotation of the image x axis about the optical axis, away from the level right vector
    right0 = np.array([1.0, 0, 0])
    up0 = np.cross(right0, forward)
    assert np.degrees(np.arctan2(r[:, 0] @ up0, r[:, 0] @ right0)) == pytest.approx(1.93, abs=1e-6)
    # distance to the centre marker: the paper says about 51.9 cm
    assert np.linalg.norm(cam.xpos - [0, 0, 0.744]) == pytest.approx(0.519, abs=0.002)


def test_actions_and_render_size():
    sim = Simulator.from_objects([Cup(pos=(0.2, 0.0))], size=(96, 64))
    sim.reset()
    assert len(JOINT_NAMES) == 14 and sim.joint_state().shape == (14,)
    target = rig.home_q14()
    target[0] += 0.2
    target[6] = 0.03
    for _ in range(15):
        sim.step(target)
    q = sim.joint_state()
    assert q[0] == pytest.approx(target[0], abs=0.02)
    assert q[6] == pytest.approx(0.03, abs=0.003)  # gripper opening is both fingers together
    frame = sim.render()
    assert frame.shape == (96, 64, 3) and frame.dtype == np.uint8 and frame.std() > 5
    with pytest.raises(ValueError):
        sim.step(np.zeros(13))
    sim.close()


def test_look_changes_pixels_not_physics():
    from vptwin_rt.world.proxy_real import REALITY_LOOK

    a = Simulator.from_objects([Cup(pos=(0.0, 0.0))])
    b = Simulator.from_objects([Cup(pos=(0.0, 0.0))], look=REALITY_LOOK)
    for s in (a, b):
        s.reset()
        for _ in range(10):
            s.step(rig.home_q14())
    np.testing.assert_allclose(a.object_poses()[1], b.object_poses()[1], atol=1e-9)
    assert np.abs(a.render().astype(int) - b.render().astype(int)).mean() > 3
    a.close()
    b.close()
