"""b_vp's pixel cues on real (proxy-real) frames of a scripted grasp and drawer demonstration, and b_sim on the
same episodes' object states: a lifted cup and an opened drawer pass, the resting scene fails."""

from __future__ import annotations

import numpy as np
import pytest

from vptwin_rt.planner import judge as J
from vptwin_rt.world import rig
from vptwin_rt.world.demos import run_demo
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.outcomes import drawer_openings


@pytest.fixture(scope="module")
def grasp():
    return run_demo("grasp_cup", "right", seed=4, size=64)


def test_vp_sees_the_cup_lifted_only_while_it_is_up(grasp):
    xy = np.asarray(rig.MARKERS["right"])
    rise = grasp.poses.p("cup")[:, 2] - grasp.poses.p("cup")[0, 2]
    up, rest = int(np.argmax(rise)), 0
    assert rise[up] > 0.05
    assert J.vp_check("grasp_cup", "object_moved", [grasp.frames[up]], xy, xy, None).ok
    assert not J.vp_check("grasp_cup", "object_moved", [grasp.frames[rest]], xy, xy, None).ok
    jaw = grasp.actions[:, 13]  # the right arm's jaw: the withdrawal starts when it has opened over the cup
    released = int(np.flatnonzero(np.diff(jaw) > 1e-6)[-1])
    end = J.vp_check("grasp_cup", "withdrawn", [grasp.frames[released], grasp.frames[-1]], xy, xy, None)
    assert end.ok, end.text  # the demo set the cup back down upright and went home


def test_vp_sees_the_gripper_at_the_cup_by_what_darkened_since_i0(grasp):
    """The approach's b_vp: the gripper at the cup is the pixels near it that turned dark since I0. The cup's own
    dark shading is no gripper (the plain dark-pixel count finds 12+ of them at I0 on this layout), and a
    gripper with the colour cast a predictor gives it (dark but saturated) is still one."""
    import cv2

    xy = np.asarray(rig.MARKERS["right"])
    i0 = grasp.frames[0]
    closing = int(np.flatnonzero(np.diff(grasp.actions[:, 13]) < -1e-6)[0])  # the jaw starts to close at the cup
    at_cup = grasp.frames[closing]
    region = J.cup_region(J.Camera(64, 64), xy, 0.0, 0.10)
    assert J.gripper_near(i0, region) >= J.DARK_NEAR_MIN  # shading the plain count takes for a gripper

    def approach(end):
        return J.vp_check("grasp_cup", "hand_at", [i0, end], xy, xy, None, contact=True, i0=i0)

    assert not approach(i0).ok and approach(i0).code == "missed_object"
    assert approach(at_cup).ok, approach(at_cup).text
    cast = at_cup.copy()  # every dark pixel's two lower channels at 40 % of its value: V kept, saturation ~150
    dark = cv2.cvtColor(cast, cv2.COLOR_RGB2HSV)[..., 2] < J.DARK_V
    top = cast.max(axis=-1, keepdims=True)
    cast[dark] = np.where(cast == top, cast, (0.4 * top).astype(np.uint8))[dark]
    assert (cv2.cvtColor(cast, cv2.COLOR_RGB2HSV)[..., 1][dark] >= 90).mean() > 0.9
    assert J.gripper_near(cast, region) < J.DARK_NEAR_MIN  # the unsaturated test loses it ...
    assert approach(cast).ok, approach(cast).text  # ... the darkening does not


def test_vp_drawer_open_and_closed():
    demo = run_demo("open_close_drawer", "center", seed=4, size=64)
    drawer = make_layout("open_close_drawer", "center").objects[0]
    opening = drawer_openings(demo.poses)
    widest = int(np.argmax(opening))
    assert opening[widest] > 0.08
    z = np.zeros(2)
    assert J.vp_check("open_close_drawer", "object_moved", [demo.frames[widest]], z, z, drawer).ok
    assert not J.vp_check("open_close_drawer", "object_moved", [demo.frames[0]], z, z, drawer).ok
    assert J.vp_check("open_close_drawer", "withdrawn", [demo.frames[-1]], z, z, drawer).ok
    # at the approach's end the knob in plain view means no hand at it
    assert not J.vp_check("open_close_drawer", "hand_at", [demo.frames[0]], z, z, drawer, contact=True).ok


def test_stills_are_taken_at_the_paper_fractions():
    frames = np.arange(11)[:, None, None, None] * np.ones((1, 2, 2, 3), np.uint8)
    stills = J.stills_of(frames[0], frames[1:])
    assert [int(s[0, 0, 0]) for s in stills] == [0, 2, 4, 6, 8, 10]
