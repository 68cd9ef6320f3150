"""The Piper driver against a CAN-level emulator (tests/piper_emulator.py): the SDK with its interface check off
and python-can's in-process virtual bus for the arms' CAN interfaces. Command frames and their values, feedback
into the 14-D joint state, enable before motion and disable at close and at an emergency stop, homing then the
operator's go, the SDK's forward kinematics against the rig model's, and the one-line failures."""

from __future__ import annotations

import math
import struct
import time
import uuid

import numpy as np
import pytest

from schemas import topics
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime import wire
from vptwin_rt.runtime.robot import RobotService
from vptwin_rt.runtime.trial import _ack, _steps
from vptwin_rt.world import rig
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.ik import ArmKinematics
from vptwin_rt.world.label import NO_POSES
from vptwin_rt.world.safety import EmergencyStopped, SafeDriver, rig_limits

piper_sdk = pytest.importorskip("piper_sdk")  # the [piper] extra: scripts/setup.sh installs it, so CI runs these

from schemas import messages as m  # noqa: E402
from tests.piper_emulator import ENABLE_CTRL, GRIPPER_CTRL, JOINT_CTRL, MOTION_CTRL_2, PiperEmulator  # noqa: E402
from vptwin_rt.world import piper  # noqa: E402

LAYOUT = make_layout("grasp_cup", "left")
FRAME = np.full((48, 64, 3), 7, np.uint8)
# Our 14-D command of known angles: left joint1..6 + gripper, right joint1..6 + gripper (rad, m).
KNOWN = np.array([0.10, 1.20, -0.80, 0.30, -0.50, 0.70, 0.050, -0.20, 0.90, -1.10, -0.40, 0.60, -0.90, 0.030])
SHIFT_MDEG = np.array([0, -2000, 2000, 0, 0, 0])  # the newer firmware's zero on joints 2 and 3, in 0.001 degree


def _mdeg(q6, dh_offset: bool) -> list[int]:
    """The SDK's units for our angles, written out here rather than through the driver's conversion."""
    return [round(v) for v in np.degrees(q6) * 1000 + (SHIFT_MDEG if dh_offset else 0)]


def _until(done, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


@pytest.fixture
def make_rig():
    """Two emulated arms (at home unless `start` says otherwise) on fresh virtual channels, and a driver on them;
    all closed at the end."""
    made = []

    def make(dh_offset: bool = True, start=None, confirm=None, **emulator):
        tag = uuid.uuid4().hex[:8]
        home = rig.home_q14()[:7]
        emus = {side: PiperEmulator(f"{tag}-{side}", _mdeg(home[:6], dh_offset) if start is None else start,
                                    round(home[6] * 1e6), max_speed=20.0, **emulator) for side in rig.ARMS}
        driver = piper.PiperDriver(lambda: FRAME, confirm or (lambda layout: None), can_left=f"{tag}-left",
                                   can_right=f"{tag}-right", interface="virtual", judge=False, dh_offset=dh_offset)
        made.append((driver, emus))
        return driver, emus

    yield make
    for driver, emus in made:
        driver.close()
        for emu in emus.values():
            emu.close()


@pytest.mark.parametrize("dh_offset", [True, False])
def test_a_command_arrives_as_the_sdk_frames_and_values(make_rig, dh_offset):
    """Fails on a unit slip (rad sent as degrees, metres as mm), a joint pair in the wrong frame, the arms
    swapped, the zero shift of joints 2 and 3 applied the wrong way, or a wrong motion mode."""
    driver, emus = make_rig(dh_offset)
    driver.reset(LAYOUT)
    driver.step(KNOWN)
    for k, side in enumerate(rig.ARMS):
        emu, want = emus[side], _mdeg(KNOWN[7 * k: 7 * k + 6], dh_offset)
        _until(lambda emu=emu, want=want: emu.frames(GRIPPER_CTRL) and emu.last_joint_targets() == want)
        for n, frame_id in enumerate(JOINT_CTRL):  # two int32 big-endian per frame, 0.001 degree
            assert emu.frames(frame_id)[-1] == struct.pack(">ii", want[2 * n], want[2 * n + 1])
        grip_um = round(KNOWN[7 * k + 6] * 1e6)  # the jaw opening, 0.001 mm
        assert emu.frames(GRIPPER_CTRL)[-1] == struct.pack(">iHBB", grip_um, piper.GRIPPER_EFFORT, 0x01, 0)
        assert emu.frames(MOTION_CTRL_2)[-1][:4] == bytes([0x01, 0x01, 100, 0x00])  # CAN control, MOVE J, 100 %


@pytest.mark.parametrize("dh_offset", [True, False])
def test_emulated_feedback_comes_back_as_the_14d_joint_state(make_rig, dh_offset):
    """Distinct values on every joint of both arms: fails on a joint read from the wrong frame or slot, a sign,
    the arms swapped, the gripper's units, or the zero shift undone the wrong way."""
    driver, emus = make_rig(dh_offset)
    driver.reset(LAYOUT)
    feedback = {"left": ([12_345, 67_890, -23_456, 34_567, -45_678, 56_789], 41_500),
                "right": ([-11_111, 22_222, -33_333, -44_444, 55_555, -66_666], 12_250)}
    for arm, (joints, grip) in zip(driver.arms, feedback.values()):
        emus[arm.side].hold_still = True  # an arm held where it is: the feedback is what was set
        emus[arm.side].set_state(joints, grip)
        _until(lambda arm=arm, want=(joints, grip): arm.state() == want)  # the SDK's thread has it
    q = driver.step(rig.home_q14()).joint_state
    for k, side in enumerate(rig.ARMS):
        joints, grip = feedback[side]
        want = np.radians((np.array(joints) - (SHIFT_MDEG if dh_offset else 0)) / 1000)
        np.testing.assert_allclose(q[7 * k: 7 * k + 6], want, atol=1e-9)
        assert q[7 * k + 6] == pytest.approx(grip / 1e6)
    assert list(topics.JOINT_NAMES[:7]) == [*(f"left_joint{i}" for i in range(1, 7)), "left_gripper"]


def test_enable_comes_before_motion_and_disable_at_the_emergency_stop_and_close(make_rig):
    """Fails if a joint target is sent to a disabled arm, if an emergency stop leaves the motors on, or if a
    command goes out after the disable."""
    driver, emus = make_rig()
    safe = SafeDriver(driver, piper.piper_limits(rig_limits()), on_event=lambda event: None)
    safe.reset(LAYOUT)
    safe.step(rig.home_q14())
    safe.halt("test stop")  # hold at the measured position, then disable
    with pytest.raises(EmergencyStopped):
        safe.step(rig.home_q14())
    enable, disable = bytes([7, 0x02, 0, 0, 0, 0, 0, 0]), bytes([7, 0x01, 0, 0, 0, 0, 0, 0])
    for emu in emus.values():
        _until(lambda emu=emu: emu.index(ENABLE_CTRL, disable) >= 0)
        assert 0 <= emu.index(ENABLE_CTRL, enable) < emu.index(JOINT_CTRL[0])
        assert emu.moved_while_disabled == 0
        assert emu.index(JOINT_CTRL[0], last=True) < emu.index(ENABLE_CTRL, disable)
        assert not emu.enabled.any() and not emu.gripper_enabled
    n = {side: len(emu.received) for side, emu in emus.items()}
    safe.close()  # disabled already: close opens nothing again and sends no motion
    time.sleep(0.05)
    assert all(i not in (*JOINT_CTRL, GRIPPER_CTRL, MOTION_CTRL_2) for side, emu in emus.items()
               for _, i, _ in emu.received[n[side]:])

    driver, emus = make_rig()  # a plain close, no stop: it disables too
    driver.reset(LAYOUT)
    driver.close()
    for emu in emus.values():
        _until(lambda emu=emu: emu.index(ENABLE_CTRL, disable) > emu.index(JOINT_CTRL[0], last=True))


def test_reset_homes_the_arms_then_waits_for_the_operator(make_rig):
    """Fails if the operator is asked before the arms are home, if homing runs at full speed, or if an emergency
    stop does not end the homing."""
    seen = []

    def confirm(layout):
        seen.append((layout, {side: emu.joints.copy() for side, emu in emus.items()}))

    driver, emus = make_rig(start=[0, 0, 0, 0, 0, 0], confirm=confirm)  # folded at the arms' zero
    obs = driver.reset(LAYOUT)
    (layout, joints), = seen
    assert layout is LAYOUT
    home = rig.home_q14()
    for k, side in enumerate(rig.ARMS):
        np.testing.assert_allclose(np.radians(joints[side] / 1000 - SHIFT_MDEG / 1000), home[7 * k: 7 * k + 6],
                                   atol=0.021)
        assert {frame[2] for frame in emus[side].frames(MOTION_CTRL_2)} == {piper.HOME_SPEED_PERCENT}
    np.testing.assert_allclose(obs.joint_state, home, atol=0.021)
    assert obs.frame is FRAME and obs.object_poses is None

    def stop():
        raise EmergencyStopped("emergency stop (test)")

    driver, emus = make_rig(start=[0, 0, 0, 0, 0, 0])
    driver.interrupt = stop
    with pytest.raises(EmergencyStopped):
        driver.reset(LAYOUT)


@pytest.mark.parametrize("dh_offset", [True, False])
def test_the_sdk_forward_kinematics_agrees_with_the_rig_model(make_rig, dh_offset):
    """The check a hand-written emulator cannot share a mistake with: the SDK's own forward kinematics (its DH
    table, on the feedback frames it parsed itself) against the rig model's (the MJCF chain through Pinocchio)
    at the joint state the driver reports, for random poses within the Piper's ranges; and the same for the
    targets the driver sends. A sign, joint-order or zero mistake in the driver moves the flange by centimetres
    (checked below by making one on purpose); the agreement is 1.42 mm, the model's flange sitting 1.4165 mm off
    the DH axis (link6 at z = 1.4165 mm in link5's frame), with no rotation between the two."""
    from scipy.spatial.transform import Rotation

    driver, emus = make_rig(dh_offset)
    driver.reset(LAYOUT)
    for arm in driver.arms:
        arm.sdk.EnableFkCal()
    kins = {side: ArmKinematics(side) for side in rig.ARMS}
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(piper.PIPER_LOWER, kins["left"].lower), np.minimum(piper.PIPER_UPPER, kins["left"].upper)
    worst_mm = worst_deg = 0.0
    for _ in range(4):
        feedback = {side: [round(v) for v in rng.uniform(lo, hi) * 180_000 / math.pi] for side in rig.ARMS}
        for arm in driver.arms:
            emus[arm.side].hold_still = True
            emus[arm.side].set_state(feedback[arm.side], 30_000)
            _until(lambda arm=arm, want=feedback[arm.side]: arm.state()[0] == want)
        q = driver.step(rig.home_q14()).joint_state
        for k, (side, arm) in enumerate(zip(rig.ARMS, driver.arms)):
            sdk_pose = arm.sdk.GetFK("feedback")[5]  # link6 in the base frame: mm, degrees (extrinsic xyz)
            pos, rot = piper.flange_pose(kins[side], q[7 * k: 7 * k + 6])
            worst_mm = max(worst_mm, np.linalg.norm(pos * 1000 - sdk_pose[:3]))
            turn = Rotation.from_matrix(rot).inv() * Rotation.from_euler("xyz", sdk_pose[3:], degrees=True)
            worst_deg = max(worst_deg, np.degrees(turn.magnitude()))
            wrong = q[7 * k: 7 * k + 6].copy()
            wrong[[1, 2]] = wrong[[2, 1]]  # joints 2 and 3 swapped: what the check must catch
            assert np.linalg.norm(piper.flange_pose(kins[side], wrong)[0] * 1000 - sdk_pose[:3]) > 20
    assert worst_mm < 1.5 and worst_deg < 0.01, (worst_mm, worst_deg)

    for emu in emus.values():  # the targets the driver sends, through the SDK's table, land where the model's do
        emu.hold_still = False
    fk = piper_sdk.C_PiperForwardKinematics(int(dh_offset))
    driver.step(KNOWN)
    for k, side in enumerate(rig.ARMS):
        _until(lambda side=side, k=k: emus[side].last_joint_targets() == _mdeg(KNOWN[7 * k: 7 * k + 6], dh_offset))
        sent = np.radians(np.array(emus[side].last_joint_targets()) / 1000)
        pos, _ = piper.flange_pose(kins[side], KNOWN[7 * k: 7 * k + 6])
        assert np.linalg.norm(pos * 1000 - fk.CalFK(list(sent))[5][:3]) < 1.5


@pytest.mark.parametrize("firmware", [1, 0])
def test_the_calibration_check_tells_the_firmware_zero(make_rig, firmware):
    """`python -m vptwin_rt.world.piper check`'s comparison: the arm's own end pose (here computed as its
    controller would, by the SDK's table for its firmware) matches the model under one zero convention only."""
    driver, emus = make_rig(firmware_dh_offset=firmware)
    arm = driver.arms[0]
    _until(lambda: arm._fresh(arm.sdk.GetArmEndPoseMsgs()))
    report = piper.calibration(arm)
    right, wrong = ("new_zero", "old_zero") if firmware else ("old_zero", "new_zero")
    assert report[right]["flange_mm"] < 1.5 and report[right]["rotation_deg"] < 0.01
    assert report[wrong]["flange_mm"] > 5


def test_the_calibration_command_prints_both_conventions(monkeypatch, capsys):
    tag = uuid.uuid4().hex[:8]
    emus = [PiperEmulator(f"{tag}-{side}", firmware_dh_offset=1) for side in rig.ARMS]
    arm = piper.PiperArm
    monkeypatch.setattr(piper, "PiperArm", lambda *a, **kw: arm(*a, **kw, interface="virtual", judge=False))
    try:
        assert piper.check_main(["check", "--can-left", f"{tag}-left", "--can-right", f"{tag}-right"]) == 0
    finally:
        for emu in emus:
            emu.close()
    out = capsys.readouterr().out
    assert out.count("new_zero (the default): joints") == 2 and out.count(": agrees;") == 2
    assert out.count("old_zero (--piper-old-zero)") == 2 and out.count(": disagrees;") == 2


def test_the_piper_limits_are_the_tighter_of_the_model_and_the_datasheet():
    limits = rig_limits()
    narrowed = piper.piper_limits(limits, dh_offset=False)
    left_lo, left_hi = narrowed.lower[:7], narrowed.upper[:7]
    np.testing.assert_allclose(left_lo, [-2.618, 0.0, -2.967, -1.745, -1.22, -1.75, 0.0])
    np.testing.assert_allclose(left_hi, [2.618, 3.14, 0.0, 1.745, 1.22, 1.75, 0.07])
    assert np.all(narrowed.lower >= limits.lower) and np.all(narrowed.upper <= limits.upper)
    home = rig.home_q14()
    assert np.all(home >= narrowed.lower) and np.all(home <= narrowed.upper)


def test_a_missing_can_interface_or_a_silent_arm_is_one_line(make_rig):
    with pytest.raises(VPTwinError) as exc:
        piper.PiperDriver(lambda: FRAME, lambda layout: None, can_left="nosuchcan7", can_right="nosuchcan8")
    assert "\n" not in str(exc.value)
    assert "the left arm's CAN interface 'nosuchcan7' did not open" in str(exc.value)
    assert "sudo ip link set nosuchcan7 up type can bitrate 1000000" in str(exc.value)

    tag = uuid.uuid4().hex[:8]  # an interface with no arm on it
    with pytest.raises(VPTwinError, match=r"the left arm \(.*-left\) sent no joint feedback"):
        piper.PiperDriver(lambda: FRAME, lambda layout: None, can_left=f"{tag}-left", can_right=f"{tag}-right",
                          interface="virtual", judge=False)

    driver, emus = make_rig()  # an arm that stops talking mid-run
    driver.reset(LAYOUT)
    emus["right"].close()
    time.sleep(piper.FEEDBACK_TIMEOUT_S + 0.1)
    with pytest.raises(VPTwinError, match=r"no joint feedback from the right arm .* for \d"):
        driver.step(rig.home_q14())
    emus["right"] = PiperEmulator(f"{uuid.uuid4().hex}")  # the fixture closes a live one


def test_the_robot_service_keeps_one_piper_across_resets(make_rig):
    """The node's service on a driver made once: two resets without a disable between them, frames cropped and
    scaled to the trial's size and not published again (the camera node's), no outcome without object poses."""
    driver, emus = make_rig()

    class Publisher:
        topics: list[str] = []

        def put(self, topic_name, schema_name, t_ns, payload, phase=""):
            self.topics.append(topic_name)

    publisher = Publisher()
    made = []
    service = RobotService(publisher, make_driver=lambda size: made.append(size) or driver, rate_hz=1000.0,
                           limits=piper.piper_limits(rig_limits()), per_reset=False, own_camera=False)
    service.open()
    reset = wire.encode([(topics.ROBOT_SERVICE, m.RobotCommand(op="reset", family="grasp_cup", placement="left",
                                                               width=16, height=16))])
    for _ in range(2):
        ((_, frame, _, q, poses),) = _steps(wire.decode_batch(service.handle(reset)))
        assert frame.shape == (16, 16, 3) and poses is None
    assert len(made) == 1
    disable = bytes([7, 0x01, 0, 0, 0, 0, 0, 0])
    assert all(emu.index(ENABLE_CTRL, disable) == -1 for emu in emus.values())
    reply = wire.decode_batch(service.handle(wire.encode([
        (topics.ROBOT_SERVICE, m.RobotCommand(op="execute")),
        (topics.ACTION_CHUNK, m.ActionChunk(values=np.tile(rig.home_q14(), (2, 1)).ravel().tolist(), frames=2))])))
    ack = _ack(reply)
    assert ack.steps == 2 and ack.reason == NO_POSES and not ack.success
    assert topics.CAMERA.name not in publisher.topics and topics.JOINT_STATE.name in publisher.topics
    service.close()
