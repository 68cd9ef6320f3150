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


@pytest.fixture(scope="module")
def grasp_far():
    return run_demo("grasp_cup", "far", seed=4, size=64)


def _approach(i0, end, xy):
    return J.vp_check("grasp_cup", "hand_at", [i0, end], xy, xy, None, contact=True, i0=i0)


@pytest.mark.parametrize("slot", ["right", "far"])
def test_vp_sees_the_hand_at_the_cup_by_what_changed_since_i0(grasp, grasp_far, slot):
    """The approach's b_vp: the hand at the cup is a share of the cup's surroundings changed since I0. It passes
    with the jaw closing at the cup, fails with the hand at home, and still passes on the gripper as the small
    bench's predictions render it: colour-cast (dark but saturated) at the right slot, dark grey (V ~56, above
    the dark threshold) at the far slot, where the old count of pixels turned dark below the horizon read 1-8."""
    import cv2

    demo = grasp if slot == "right" else grasp_far
    xy = np.asarray(rig.MARKERS[slot])
    i0 = demo.frames[0]
    closing = int(np.flatnonzero(np.diff(demo.actions[:, 13]) < -1e-6)[0])  # the right jaw starts to close
    at_cup = demo.frames[closing]
    assert not _approach(i0, i0, xy).ok and _approach(i0, i0, xy).code == "missed_object"
    assert not any(_approach(i0, demo.frames[i], xy).ok for i in range(8))  # the hand still at home
    assert _approach(i0, at_cup, xy).ok, _approach(i0, at_cup, xy).text
    value = cv2.cvtColor(at_cup, cv2.COLOR_RGB2HSV)[..., 2]
    gripper = (value < J.DARK_V) & (cv2.cvtColor(i0, cv2.COLOR_RGB2HSV)[..., 2] >= J.DARK_V)
    rendered = at_cup.copy()
    if slot == "right":  # every dark pixel's two lower channels at 40 % of its value: V kept, saturation ~150
        top = rendered.max(axis=-1, keepdims=True)
        rendered[gripper] = np.where(rendered == top, rendered, (0.4 * top).astype(np.uint8))[gripper]
    else:
        rendered[gripper] = 56
    assert _approach(i0, rendered, xy).ok, _approach(i0, rendered, xy).text


@pytest.mark.parametrize("slot", ["right", "far"])
def test_vp_sees_the_cup_up_in_every_frame_it_is_lifted(grasp, grasp_far, slot):
    """b_vp's lift test, lowered to what predicted lifts show (judge.LIFTED_MIN), still rejects every real frame
    before the jaw closes (the far slot's base reads up to 0.21 bare table there, the hand beside the cup) and
    passes every frame with the cup 5 cm up."""
    demo = grasp if slot == "right" else grasp_far
    xy = np.asarray(rig.MARKERS[slot])
    rise = demo.poses.p("cup")[:, 2] - demo.poses.p("cup")[0, 2]
    closing = int(np.flatnonzero(np.diff(demo.actions[:, 13]) < -1e-6)[0])
    for i in np.flatnonzero(rise > 0.05):
        check = J.vp_check("grasp_cup", "object_moved", [demo.frames[i]], xy, xy, None)
        assert check.ok, (i, check.text)
    assert not any(J.vp_check("grasp_cup", "object_moved", [demo.frames[i]], xy, xy, None).ok
                   for i in range(closing))


@pytest.fixture(scope="module")
def drawer_demo():
    return run_demo("open_close_drawer", "center", seed=4, size=64)


def test_vp_drawer_open_and_closed(drawer_demo):
    demo = drawer_demo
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



def test_vp_passes_every_substage_of_a_real_drawer_demonstration(drawer_demo):
    """b_vp must pass what the camera shows of a successful demonstration, substage by substage as the planner
    cuts it: a cue that rejects the real frames rejects every faithful prediction. The push ends with the forearm
    over the strip in front (the old push and release cues, which read the end as "tray still out", rejected
    19 and 20 of 22 recorded train demos); a push whose tray stays out must still fail."""
    from vptwin_rt.planner.derive import TEST_KINDS, acting_arm, cut_substages, phases, substage_frames
    from vptwin_rt.world.ik import ArmKinematics

    demo, z = drawer_demo, np.zeros(2)
    drawer = make_layout("open_close_drawer", "center").objects[0]
    arm = acting_arm(demo.actions)
    ph = phases(demo.actions.astype(float), arm, ArmKinematics(arm))
    bounds = substage_frames(ph, cut_substages(ph))
    for index, (kind, (a, b)) in enumerate(zip(TEST_KINDS, bounds, strict=True)):
        stills = J.stills_of(demo.frames[a], demo.frames[a + 1:b + 1])
        check = J.vp_check("open_close_drawer", kind, stills, z, z, drawer, contact=index == 1, i0=demo.frames[0])
        assert check.ok, (index, kind, check.text)
        if kind == "object_at":
            assert J.tray_cover(stills[-1], drawer) > J.TRAY_COVER_OPEN  # the hand over the strip at the end
            pulled_out = stills[0]
    stuck = J.vp_check("open_close_drawer", "object_at", [pulled_out] * 6, z, z, drawer)
    assert not stuck.ok and stuck.code == "misplaced"

def test_stills_are_taken_at_the_paper_fractions():
    frames = np.arange(11)[:, None, None, None] * np.ones((1, 2, 2, 3), np.uint8)
    stills = J.stills_of(frames[0], frames[1:])
    assert [int(s[0, 0, 0]) for s in stills] == [0, 2, 4, 6, 8, 10]


def test_the_judge_predictor_decodes_a_checkpoint_unless_told_otherwise(tmp_path):
    """b_vp's cues were set on decoded predictions: a checkpoint loaded for the judge must decode (pixel residual
    off) while a replay's default composes; the user's option wins; built-ins take no predictor options."""
    from vptwin_rt.predictor import checkpoint as ckpt
    from vptwin_rt.predictor.interface import load_predictor
    from vptwin_rt.predictor.model import VPTwinCore
    from vptwin_rt.predictor.synthetic import micro_config

    model = VPTwinCore(micro_config(horizon=4, context_slots=2))
    ckpt.write_manifest(tmp_path, ckpt.new_manifest(model.config, "grasp_cup"))
    ckpt.save_weights(tmp_path, model, 1)
    ckpt.save_weights(tmp_path, model, 2)
    assert load_predictor(str(tmp_path)).pixel_residual is True
    assert J.load_judge_predictor(str(tmp_path)).pixel_residual is False
    assert J.load_judge_predictor(str(tmp_path), {"pixel_residual": True}).pixel_residual is True
    assert J.load_judge_predictor("copy-last").model_id == "copy-last"
