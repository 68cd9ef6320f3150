"""Robots by name in process and teleoperated demonstrations (issue 37 parts 1 and 7): `vptwin record --robot ...
--teleop leader` records the leader arms' joint states as the actions, beside the follower's state and the
camera, through the crash-safe writer (the replay driver, and the CAN emulator's master-slave linkage, standing
in for the leader arms); `vptwin plan --robot replay` runs a trial in process on a log played back; the logs
feed the motion note and the rollout bank like scripted ones; bad input is one line."""

from __future__ import annotations

import io
import json
import uuid
from pathlib import Path

import numpy as np
import pytest

from replay import open_log
from schemas import topics
from schemas.records import UNLABELLED
from tests.conftest import run_cli
from tests.test_rig_outcomes import _strip_poses
from vptwin_rt.config.common import RobotOptions
from vptwin_rt.world import drivers, rig
from vptwin_rt.world.label import OperatorLabel, Terminal


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from vptwin_rt.world.record import record

    out = tmp_path_factory.mktemp("teleop")
    (path,) = record(["grasp_cup"], 1, out / "real", placement="center", size=32, progress=False).kept
    path = Path(path)
    return path, _strip_poses(path, out / "rig" / path.name)


def test_a_teleoperated_episode_records_the_leaders_joint_states_as_its_actions(tmp_path, demo):
    """A recorded episode stands in for the leader arms, the proxy-real world is the follower. Fails if the actions
    are not the leader's, the joint states not the follower's, a step is lost, or the outcome is not measured
    where the follower has object poses."""
    leader_log, _ = demo
    out = run_cli("record", "--family", "grasp_cup", "--placement", "center", "--variant", "green", "--episodes", "1",
                  "--size", "32", "--out", tmp_path, "--teleop", "leader", "--leader-log", leader_log, "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    (path,) = summary["logs"]
    assert Path(path).name == "grasp_cup-center-green-proxy-real-0000.mcap"
    with open_log(leader_log) as log:
        _, leader = log.actions()
    with open_log(path) as log:
        t, frames, actions = log.frames_and_actions()
        _, follower = log.joint_states()
        meta = log.meta
        assert topics.OBJECT_POSES.name in log.channels
    assert np.array_equal(actions, leader) and len(frames) == len(leader)
    assert not np.allclose(follower, leader, atol=1e-3)  # the follower lags its leader, as a real one does
    np.testing.assert_allclose(follower[0], rig.home_q14(), atol=1e-2)
    assert meta.outcome in ("success", "failure") and "outcome_reason" in meta.provenance
    assert meta.provenance["controller"].startswith("teleop: the actions of")
    assert (meta.placement, meta.variant, meta.split) == ("center", "green", "train")
    # a second run never replaces the first
    again = run_cli("record", "--family", "grasp_cup", "--placement", "center", "--episodes", "1", "--size", "32",
                    "--out", tmp_path, "--teleop", "leader", "--leader-log", leader_log, "--seconds", "1")
    assert again.returncode == 0, again.stderr
    with open_log(tmp_path / "grasp_cup-center-green-proxy-real-0001.mcap") as log:
        assert log.message_count(topics.CAMERA.name) == 15  # --seconds 1 at 15 Hz


def test_a_rig_demonstration_is_labelled_by_its_operator_and_gives_a_motion_note(tmp_path, demo):
    """A follower without object poses (the replay driver on a log without them), teleoperated by the same log:
    the outcome is the operator's answer, and the log, which has no object poses, gives the motion note's trace.
    Fails if the unmeasured outcome is guessed, the label is lost, or the note needs poses."""
    from vptwin_rt.planner.derive import trace_episode
    from vptwin_rt.world.rig_record import ReplayLeader, record_on_robot

    _, rig_log = demo
    terminal = Terminal(io.StringIO("s\n"))
    robot = drivers.Robot(RobotOptions(robot="replay", replay_log=str(rig_log)))
    try:
        summary = record_on_robot(robot, "replay", ["grasp_cup"], 1, tmp_path, placement="center", variant="green",
                                  size=32, leader=ReplayLeader(rig_log), labeller=OperatorLabel(terminal, "gus"),
                                  terminal=terminal, progress=False)
    finally:
        robot.close()
    assert dict(summary.outcomes) == {"success": 1}
    (path,) = summary.kept
    with open_log(path) as log:
        assert topics.OBJECT_POSES.name not in log.channels
        (label,) = log.labels()
        assert (label.by, label.labeller, log.meta.outcome) == ("operator", "gus", "success")
    trace, names = trace_episode(Path(path))
    assert names[2] == "grip_lift" and max(w.object_disp[2] for w in trace.waypoints[2]) > 0.05
    # and the twin is built from the layout it records: the bank's seed 0 replays the demonstration there
    from vptwin_rt.twin.bank import build_banks

    (bank,) = build_banks([Path(path)], "measured-catalog", seeds=1, workers=1, progress=False)
    assert bank.accepted, bank.reason
    with open_log(bank.path) as log:
        assert np.array_equal(log.seed_frames(0)[0], log.frames()[0])


def test_the_piper_leader_arms_drive_the_recording_through_the_linkage(tmp_path, monkeypatch):
    """On the CAN emulator, each side's leader and follower share a bus (AgileX's master-slave linkage). Fails if
    the driver commands the linked followers (enable, motion mode or joint frames from the SDK), if the actions
    are not the leaders' positions in our units and order, or if the followers' feedback is not the joint state."""
    pytest.importorskip("piper_sdk")
    import cv2

    from tests.piper_emulator import ENABLE_CTRL, MOTION_CTRL_2, PiperEmulator
    from vptwin_rt.world import piper
    from vptwin_rt.world.rig_record import record_rig

    tag = uuid.uuid4().hex[:8]
    home = rig.home_q14()
    target = home + np.tile([0.2, 0.1, -0.1, 0.2, -0.2, 0.3, -0.02], 2)
    mdeg = lambda q: [round(v) for v in np.degrees(q[:6] + piper.DH_ZERO_SHIFT) * 1000]  # noqa: E731
    emus = []
    for k, side in enumerate(rig.ARMS):
        q = target[7 * k:7 * k + 7]
        # at 30 Hz each: two arms' frames on one bus at the emulator's default 100 Hz keep the SDK's parser (Python,
        # on a loaded machine) behind its 0.5 s feedback limit
        emus.append(PiperEmulator(f"{tag}-{side}", mdeg(home[7 * k:7 * k + 7]), round(home[7 * k + 6] * 1e6),
                                  rate_hz=30.0, max_speed=20.0, role="follower"))
        emus.append(PiperEmulator(f"{tag}-{side}", mdeg(q), round(q[6] * 1e6), rate_hz=30.0, role="leader"))
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), topics.FPS, (40, 30))
    for i in range(20):
        writer.write(np.full((30, 40, 3), 10 * i, np.uint8))
    writer.release()
    def virtual(options, size, frames, confirm, estop, linked=False):  # the emulator's buses, no OS interface
        return piper.PiperDriver(frames, confirm, can_left=options.can_left, can_right=options.can_right,
                                 interface="virtual", judge=False, interrupt=estop.check, linked=linked)

    monkeypatch.setitem(drivers.DRIVERS, "piper", drivers.Driver(virtual, **{
        k: getattr(drivers.DRIVERS["piper"], k) for k in ("per_reset", "own_camera", "operator", "leader_arms",
                                                          "limits")}))
    options = RobotOptions(robot="piper", can_left=f"{tag}-left", can_right=f"{tag}-right", camera=str(video))
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))  # the operator's go for the layout
    try:
        summary = record_rig(options, ["grasp_cup"], 1, tmp_path / "out", teleop=True, placement="left",
                             variant="green", size=24, seconds=1.0, progress=False)
    finally:
        for emu in emus:
            emu.close()
    (path,) = summary.kept
    with open_log(path) as log:
        t, frames, actions = log.frames_and_actions()
        _, follower = log.joint_states()
        meta = log.meta
    assert len(t) == 15 and frames.shape[1:] == (24, 24, 3)
    np.testing.assert_allclose(actions, np.tile(target, (15, 1)), atol=1e-5)
    assert np.abs(follower[-1] - target).max() < np.abs(follower[0] - target).max()  # it followed its leader
    assert meta.outcome == "" and meta.provenance["controller"] == "teleop: the Piper leader arms' joint states"
    for emu in emus[::2]:  # the followers
        assert emu.index(ENABLE_CTRL) == -1 and emu.index(MOTION_CTRL_2) == -1


def test_a_plan_trial_runs_in_process_on_the_replay_driver_and_waits_for_its_label(tmp_path, demo):
    """`vptwin plan --robot replay`: the trial plans from the log's first frame and executes on it (commands
    through the safety layer). Fails if the in-process trial ignores --robot, or gives an outcome it did not
    measure."""
    _, rig_log = demo
    out = run_cli("plan", "--family", "grasp_cup", "--trials", "1", "--placement", "center", "--planner", "sim-only",
                  "--critic", "--seeds", "2", "--size", "32", "--out", tmp_path, "--robot", "replay", "--replay-log",
                  rig_log, "--label", "later", "--json", timeout=600)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["unlabelled"] == 1 and summary["critic"] is None
    (trial,) = summary["logs"]
    with open_log(trial["path"]) as log:
        ((_, outcome),) = log.trial_outcomes()
        assert outcome.failure_mode == UNLABELLED and log.meta.outcome == ""
        assert topics.OBJECT_POSES.name not in log.channels
        with open_log(rig_log) as source:
            _, first = source.frames()
        assert np.array_equal(log.frames()[1][0], first[0])  # I0 is the log's first frame


def test_bad_robot_input_is_one_line(tmp_path, demo):
    _, rig_log = demo
    no_joints = tmp_path / "no_joints.mcap"
    from recorder import EpisodeWriter
    from schemas.records import EpisodeMeta
    from tests.conftest import frame_time, synthetic_frame

    with EpisodeWriter(no_joints, EpisodeMeta("x", "grasp_cup", placement="center")) as w:
        w.add_frame(frame_time(0), synthetic_frame(0))
        w.add_action(frame_time(0), np.zeros(14))
    base = ("--family", "grasp_cup", "--episodes", "1", "--out", tmp_path / "o")
    cases = [
        (("record", *base, "--robot", "nope"), "argument --robot: invalid choice: 'nope'"),
        (("record", *base, "--teleop", "leader"), "--teleop leader reads the Piper leader arms (--robot piper)"),
        (("record", *base, "--leader-log", rig_log), "--leader-log and --seconds are for --teleop leader"),
        (("record", *base, "--robot", "replay", "--replay-log", no_joints), "missing channel /robot/joint_state"),
        (("record", *base, "--robot", "replay", "--replay-log", rig_log, "--gap", "2"), "--gap scales the proxy-real"),
        (("record", *base, "--robot", "piper", "--can-left", "nosuchcan5", "--can-right", "nosuchcan6"),
         "CAN interface 'nosuchcan5'"),
        (("plan", "--family", "grasp_cup", "--trials", "1", "--out", tmp_path / "p", "--planner", "sim-only",
          "--robot", "piper", "--can-left", "nosuchcan5", "--can-right", "nosuchcan6"), "CAN interface 'nosuchcan5'"),
        (("plan", "--family", "grasp_cup", "--trials", "1", "--out", tmp_path / "p", "--bus", "--robot", "replay",
          "--replay-log", rig_log), "--robot and its options are the robot node's with --bus"),
        (("record", *base, "--robot", "replay", "--replay-log", rig_log, "--variant", "purple"),
         "variant 'purple' is not listed"),
        (("record", *base, "--robot", "replay", "--replay-log", rig_log, "--size", "8"),
         "--size must be between 16 and 1024 pixels (got 8)"),  # as the scripted recording refuses it
    ]
    for args, line in cases:
        if "piper" in args and not _has_sdk():
            continue
        out = run_cli(*args)
        assert out.returncode != 0 and line in out.stderr, (args, out.stderr)
        assert len(out.stderr.strip().splitlines()) == 1 or "invalid choice" in line, (args, out.stderr)
        assert not (tmp_path / "o").exists() or not list((tmp_path / "o").glob("*.mcap")), args


def _has_sdk() -> bool:
    try:
        import piper_sdk  # noqa: F401
    except ImportError:
        return False
    return True
