"""Robot drivers by name (`vptwin up --robot proxy-real|piper|replay`, vptwin_rt/runtime/drivers.py): the replay
driver playing a recorded log as the robot, behind the safety layer and the robot node's service; what a real
rig's driver takes from the bus (camera frames, the operator's go: `vptwin bus layout-ready`); and each bad input
as one line."""

from __future__ import annotations

import io
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from recorder import EpisodeWriter
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from tests.conftest import frame_time, run_cli, synthetic_frame
from vptwin_rt.bus.session import open_session
from vptwin_rt.config.common import RobotOptions
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime import drivers, wire
from vptwin_rt.runtime.client import RuntimeClient
from vptwin_rt.runtime.supervisor import parse_nodes, runtime
from vptwin_rt.runtime.trial import _ack, _steps
from vptwin_rt.world import drivers as registry
from vptwin_rt.world import rig
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.label import NO_POSES
from vptwin_rt.world.playback import TICK_NS, ReplayDriver
from vptwin_rt.world.safety import EmergencyStop, EmergencyStopped, SafeDriver, rig_limits

N = 5
LAYOUT = make_layout("grasp_cup", "left", "green")


def _joint(i: int) -> np.ndarray:
    return rig.home_q14() + 0.01 * i


def write_log(path, *, poses: bool = True, joint_lag_ns: int = 2_000_000):
    """N frames at 15 Hz; joint states `joint_lag_ns` after each frame (as a bus recording of a rig has them: on
    their own clock), so frame i's joint state is i - 1's, frame 0's the first one; object poses at frame times."""
    meta = EpisodeMeta("replayed", "grasp_cup", placement="left", variant="green", split="train")
    with EpisodeWriter(path, meta) as w:
        for i in range(N):
            t = frame_time(i)
            w.add_frame(t, synthetic_frame(i))
            w.add_action(t, _joint(i))
            if poses:
                w.add_object_poses(t, ["cup"], np.array([[0.01 * i, 0, 0.8]]), np.array([[1.0, 0, 0, 0]]))
            w.add_joint_state(t + joint_lag_ns, _joint(i))
    return path


def test_the_replay_driver_plays_the_log_and_holds_its_last_frame(tmp_path, capsys):
    """Fails if a frame comes out of order or at another time than the log's, if a joint state is paired with a
    frame it was measured after, if a command moves the replay, or if the end of the log stops the chunk."""
    driver = ReplayDriver(write_log(tmp_path / "ep.mcap"))
    obs = driver.reset(LAYOUT)
    assert obs.time_ns == frame_time(0) and np.array_equal(obs.frame, synthetic_frame(0))
    np.testing.assert_allclose(obs.joint_state, _joint(0), atol=1e-6)  # older than every joint state: the first
    assert obs.object_poses[0] == ["cup"]
    for i in range(1, N + 2):
        obs = driver.step(rig.home_q14() - 0.3)  # a command the replay does not follow
        k = min(i, N - 1)
        assert np.array_equal(obs.frame, synthetic_frame(k))
        assert obs.time_ns == frame_time(k) + max(i - (N - 1), 0) * TICK_NS
        np.testing.assert_allclose(obs.joint_state, _joint(k - 1), atol=1e-6)  # the one measured before it
        np.testing.assert_allclose(obs.object_poses[1], [[0.01 * k, 0, 0.8]])
    assert len(driver.commands) == N + 1
    assert capsys.readouterr().err.count("replay: end of ep.mcap after 5 frames; holding its last frame") == 1
    assert driver.reset(LAYOUT).time_ns == frame_time(0)  # a reset starts it again


def test_the_replay_driver_commands_pass_the_safety_layer(tmp_path):
    """A command outside the joint limits reaches the replay clipped, and the clip is an event, as on a rig."""
    driver, events = ReplayDriver(write_log(tmp_path / "ep.mcap")), []
    limits = rig_limits()
    safe = SafeDriver(driver, limits, on_event=events.append)
    safe.reset(LAYOUT)
    command = _joint(0)
    command[4] = limits.upper[4] + 0.05
    safe.step(command)
    assert driver.commands[-1][4] == limits.upper[4] and [e.kind for e in events] == ["limit"]


def test_the_replay_driver_refuses_another_family_and_says_where_it_differs(tmp_path, capsys):
    driver = ReplayDriver(write_log(tmp_path / "ep.mcap"))
    with pytest.raises(VPTwinError, match="ep.mcap is a grasp_cup episode; the trial asks for wipe_table"):
        driver.reset(make_layout("wipe_table", "center"))
    driver.reset(make_layout("grasp_cup", "far", "green"))
    assert "was recorded at left (green); the trial asks for far (green)" in capsys.readouterr().err


def test_the_robot_service_runs_the_replay_driver_by_name(tmp_path):
    """The node's service built from the registry: frames scaled to the reset's size and published, the log's
    own outcome check where it has object poses, none where it has not."""

    class Publisher:
        def __init__(self) -> None:
            self.topics: list[str] = []

        def put(self, topic_name, schema_name, t_ns, payload, phase=""):
            self.topics.append(topic_name)

    for poses in (True, False):
        log = write_log(tmp_path / f"ep-{poses}.mcap", poses=poses)
        publisher = Publisher()
        service = drivers.robot_service(RobotOptions(robot="replay", replay_log=str(log)), publisher, rig_limits(),
                                        rate_hz=1000.0)
        reset = wire.encode([(topics.ROBOT_SERVICE, m.RobotCommand(op="reset", family="grasp_cup", placement="left",
                                                                   variant="green", width=16, height=16))])
        ((t, frame, _, _, _),) = _steps(wire.decode_batch(service.handle(reset)))
        assert t == frame_time(0) and frame.shape == (16, 16, 3)
        chunk = m.ActionChunk(values=np.tile(_joint(0), (3, 1)).ravel().tolist(), frames=3)
        ack = _ack(wire.decode_batch(service.handle(wire.encode([
            (topics.ROBOT_SERVICE, m.RobotCommand(op="execute")), (topics.ACTION_CHUNK, chunk)]))))
        assert ack.steps == 3 and (ack.reason == NO_POSES) is not poses
        assert publisher.topics.count(topics.CAMERA.name) == 3
        service.close()


def test_bus_frames_give_the_latest_camera_frame_or_say_why_not():
    now = [0.0]
    frames = drivers.BusFrames(clock=lambda: now[0])
    with pytest.raises(VPTwinError, match="no camera frame on /camera/third_view/image yet: start a camera node"):
        frames()

    class Sample:
        class payload:  # noqa: N801 (Zenoh's attribute)
            @staticmethod
            def to_bytes():
                return m.raw_image(synthetic_frame(3), 0).SerializeToString()

    frames.put(Sample())
    assert np.array_equal(frames(), synthetic_frame(3))
    now[0] = drivers.CAMERA_STALE_S + 0.5
    with pytest.raises(VPTwinError, match=r"the last camera frame is 1\.5 s old"):
        frames()


def test_the_operator_confirms_on_stdin_or_the_bus_and_an_emergency_stop_ends_the_wait(capsys):
    estop = EmergencyStop()
    registry.OperatorConfirm(estop, io.StringIO("\n"), poll_s=0.01)(LAYOUT)
    err = capsys.readouterr().err
    assert "Set out grasp_cup at the left marker (green), then press Enter" in err and "layout confirmed" in err

    confirm = registry.OperatorConfirm(estop, io.StringIO(""), poll_s=0.01)  # no terminal: only the bus
    threading.Timer(0.1, confirm.go).start()
    confirm(LAYOUT)

    confirm = registry.OperatorConfirm(estop, io.StringIO(""), poll_s=0.01)
    threading.Timer(0.1, lambda: estop.trigger("operator pressed stop")).start()
    with pytest.raises(EmergencyStopped, match="operator pressed stop"):
        confirm(LAYOUT)


def test_vptwin_bus_layout_ready_lets_a_robot_node_waiting_for_the_layout_go_on(tmp_path, capsys, monkeypatch):
    """The robot node's `BusRig` waiting after a reset (its `confirm`, as a Piper driver's reset calls it) goes on
    when `vptwin bus layout-ready` is sent on the hub, and says who confirmed; the message is the registry's,
    stamped like any bus sample. Fails if the verb's key or message is not the one the node listens to, if the
    operator's name is lost, or if the wait does not end; with no robot node listening the verb is one line."""
    from vptwin_rt.bus.session import Stamp, key_for
    from vptwin_rt.cli import main

    endpoint = f"unixsock-stream/{tmp_path}/hub.sock"
    heard: list = []
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))  # the node's terminal: nobody types (only the bus confirms)
    with open_session(listen=[endpoint], mode="router"), open_session(connect=[endpoint], mode="client") as node:
        latch = EmergencyStop()
        bus_rig = drivers.BusRig(node, "rt", latch)
        sub = node.declare_subscriber(key_for("rt", topics.LAYOUT_READY.name), heard.append)
        waiting = threading.Thread(target=bus_rig.confirm, args=(LAYOUT,), daemon=True)
        err, deadline = "", time.monotonic() + 30
        try:
            waiting.start()
            while "Set out grasp_cup" not in err:  # it waits (a go sent before it asked would not count)
                assert time.monotonic() < deadline
                err += capsys.readouterr().err
                time.sleep(0.01)
            assert "or run `vptwin bus layout-ready --session rt`" in err
            assert main(["bus", "layout-ready", "--connect", endpoint, "--session", "rt", "--operator", "alice",
                         "--wait", "30"]) == 0
            waiting.join(timeout=30)
            assert not waiting.is_alive()
        finally:
            latch.trigger("the test is over")  # ends a wait that did not end
            waiting.join(timeout=5)
            sub.undeclare()
            bus_rig.close()
        err += capsys.readouterr().err
        assert "robot: layout confirmed on the bus by alice" in err
        assert "layout ready sent on vptwin/rt/operator/layout_ready (by alice)" in err
        (sample,) = heard
        ready, stamp = m.LayoutReady.FromString(sample.payload.to_bytes()), Stamp.from_sample(sample)
        assert ready.operator == "alice" and stamp.publisher == "operator"
        assert ready.timestamp.seconds * 10**9 + ready.timestamp.nanos == stamp.t_ns

        assert main(["bus", "layout-ready", "--connect", endpoint, "--session", "rt", "--wait", "0.5"]) == 1
        assert capsys.readouterr().err == ("vptwin bus layout-ready: timed out after 0.5 s waiting for a robot node "
                                           "listening on vptwin/rt/operator/layout_ready\n")


def test_only_a_real_rig_robot_node_reads_the_terminal():
    specs = parse_nodes("robot,sim,camera", operator=True)
    assert [s.stdin for s in specs] == [True, False, False]
    assert not any(s.stdin for s in parse_nodes("robot,sim"))


def test_bad_driver_input_is_one_line(tmp_path):
    for args, line in ((["--robot", "nope"], "argument --robot: invalid choice: 'nope'"),
                       (["--robot", "replay"], "--robot replay needs --replay-log LOG"),
                       (["--robot", "replay", "--replay-log", str(tmp_path / "x.mcap")], "x.mcap: no such file"),
                       (["--robot", "piper", "--can-left", "can3", "--can-right", "can3"],
                        "--can-left and --can-right name two interfaces, not 'can3' twice")):
        out = run_cli("up", "--nodes", "robot", *args, timeout=120)
        assert out.returncode != 0 and line in out.stderr, (args, out.stderr)
        assert len(out.stderr.strip().splitlines()) == 1 or "invalid choice" in line, out.stderr


def test_piper_without_the_sdk_is_one_line_naming_the_extra():
    probe = ("import sys; sys.modules['piper_sdk'] = None\n"
             "from vptwin_rt.cli import main; sys.exit(main(['up', '--robot', 'piper', '--nodes', 'robot']))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert out.stderr.strip() == ("vptwin up: --robot piper needs the AgileX Piper SDK: "
                                  "pip install 'vptwin-rt[piper]'")


def test_piper_on_a_missing_can_interface_is_one_line():
    pytest.importorskip("piper_sdk")
    out = run_cli("up", "--nodes", "robot", "--robot", "piper", "--can-left", "nosuchcan5", "--can-right",
                  "nosuchcan6", timeout=120)
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "the left arm's CAN interface 'nosuchcan5': CAN socket nosuchcan5 does not exist" in out.stderr
    assert "sudo ip link set nosuchcan5 up type can bitrate 1000000" in out.stderr


@pytest.mark.slow
def test_a_dry_run_through_vptwin_up_with_the_replay_driver(tmp_path):
    """`vptwin up --robot replay` as a node on a hub: a reset over the bus gives the log's first frame, an
    execute steps through the next ones."""
    log = write_log(tmp_path / "ep.mcap")
    specs = parse_nodes("robot", robot=("--robot", "replay", "--replay-log", str(log)))
    with runtime(specs, [f"unixsock-stream/{tmp_path}/hub.sock"], "rt", ready_timeout_s=240) as rt, \
            open_session(connect=[rt.endpoint], mode="client") as session:
        client = RuntimeClient(session, "rt", timeout_s=120)
        try:
            client.wait_for(["robot"], 60)
            reset = m.RobotCommand(op="reset", family="grasp_cup", placement="left", variant="green", width=32,
                                   height=32)
            ((t, frame, _, _, _),) = _steps(client.robot(reset))
            assert t == frame_time(0) and np.array_equal(frame, synthetic_frame(0))
            chunk = m.ActionChunk(values=np.tile(_joint(0), (2, 1)).ravel().tolist(), frames=2)
            steps = _steps(client.robot(m.RobotCommand(op="execute"), chunk))
            assert [t for t, *_ in steps] == [frame_time(0), frame_time(1)]  # each action at the frame before it
            assert np.array_equal(steps[-1][1], synthetic_frame(1))
        finally:
            client.close()
