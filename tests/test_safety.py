"""The safety layer around every robot driver: joint limits from the rig's model, joint speed and jump per
command, the workspace box, the watchdog and the emergency stop (each with a fake driver and an injected clock
where no simulator is needed), the defaults against the scripted demonstrations, and the robot node's stop on
a bus message and on SIGTERM."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from schemas import messages as m
from schemas import topics
from schemas.codec import joint_vector
from tests.conftest import vptwin_exe
from vptwin_rt.bus.session import Stamp, key_for, open_session
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime import wire
from vptwin_rt.runtime.client import RuntimeClient
from vptwin_rt.runtime.robot import RobotService
from vptwin_rt.runtime.supervisor import parse_nodes, runtime
from vptwin_rt.runtime.trial import _ack, _steps
from vptwin_rt.world import rig
from vptwin_rt.world.demos import run_demo
from vptwin_rt.world.driver import Observation
from vptwin_rt.world.proxy_real import ProxyRealWorld
from vptwin_rt.world.safety import TICK_S, EmergencyStopped, SafeDriver, rig_limits
from vptwin_rt.world.sim import Simulator, build_scene, compile_spec

TICK_NS = round(TICK_S * 1e9)


@pytest.fixture(scope="module")
def limits():
    return rig_limits()


class FakeDriver:
    """A rig whose joints follow each command at once (or stay put: `frozen`), one 1/15 s tick per step."""

    def __init__(self, frozen: bool = False) -> None:
        self.q, self.t_ns, self.frozen = rig.home_q14(), 0, frozen
        self.commands: list[np.ndarray] = []
        self.calls: list[str] = []

    def _obs(self) -> Observation:
        return Observation(np.zeros((4, 4, 3), np.uint8), self.q.copy(), self.t_ns)

    def reset(self, layout, seed=None) -> Observation:
        self.calls.append("reset")
        return self._obs()

    def step(self, action14) -> Observation:
        self.calls.append("step")
        self.commands.append(np.array(action14, float))
        self.q = self.q if self.frozen else np.array(action14, float)
        self.t_ns += TICK_NS
        return self._obs()

    def close(self) -> None:
        self.calls.append("close")


class FakeArm(FakeDriver):
    """One that can switch its motors off."""

    def disable(self) -> None:
        self.calls.append("disable")


class Replay:
    """A demonstration's own observations, in order (its joint states as the measured ones)."""

    def __init__(self, ep) -> None:
        self.ep, self.i = ep, 0

    def _obs(self) -> Observation:
        i = min(self.i, len(self.ep.frames) - 1)
        return Observation(self.ep.frames[i], self.ep.joint_states[i], int(self.ep.times_ns[0]) + self.i * TICK_NS)

    def reset(self, layout, seed=None) -> Observation:
        return self._obs()

    def step(self, action14) -> Observation:
        self.i += 1
        return self._obs()

    def close(self) -> None:
        pass


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _moved(by: float = 0.05) -> np.ndarray:
    """Home with both base joints turned a little: inside every limit."""
    q = rig.home_q14()
    q[[0, 7]] += by
    return q


def _safe(limits, driver=None, **kw):
    events = []
    safe = SafeDriver(driver or FakeDriver(), limits, on_event=events.append, **kw)
    safe.reset(None)
    return safe, events


def test_joint_limits_and_the_tcp_are_the_rig_models(limits):
    """Fails if a limit is not the MuJoCo model's range of that joint (a joint order or left/right mix-up), or if
    the workspace check's kinematics put a gripper elsewhere than the MuJoCo rig does."""
    sim = Simulator(compile_spec(build_scene([])), [], settle_s=0.0)
    for k, arm in enumerate(rig.ARMS):
        ranges = np.array([sim.model.joint(f"{arm}/joint{i}").range for i in range(1, 7)])
        assert np.array_equal(limits.lower[7 * k:7 * k + 6], ranges[:, 0])
        assert np.array_equal(limits.upper[7 * k:7 * k + 6], ranges[:, 1])
        grip = sim.model.actuator(f"{arm}/gripper").ctrlrange
        assert (limits.lower[7 * k + 6], limits.upper[7 * k + 6]) == tuple(grip)
    rng = np.random.default_rng(0)
    for q in [rig.home_q14(), *(rng.uniform(limits.lower, limits.upper) for _ in range(3))]:
        sim.reset(q)
        for k, arm in enumerate(rig.ARMS):
            assert np.allclose(limits.tcp(arm, q[7 * k:7 * k + 6]), sim.tcp_pose(arm)[0], atol=1e-6)


def test_a_command_outside_the_joint_limits_is_clipped_and_logged(limits):
    safe, events = _safe(limits)
    command = rig.home_q14()
    command[4] = limits.upper[4] + 0.05  # left joint5 past its range (a small step: no speed or jump clip)
    safe.step(command)
    assert safe.driver.commands[-1][4] == limits.upper[4] and safe.sent[4] == limits.upper[4]
    (event,) = events
    assert event.kind == "limit" and "left_joint5" in event.detail and safe.counts == {"limit": 1}


def test_a_jump_and_a_speed_over_the_limits_are_clipped(limits):
    """Jump: measured from where the arm is (a frozen arm does not follow); speed: from the previous command,
    over the driver's time since it (a command a second later may go farther)."""
    tight = dataclasses.replace(limits, max_jump=np.full(14, 0.2), max_speed=np.full(14, 1.5))
    safe, events = _safe(tight, FakeDriver(frozen=True))
    home = rig.home_q14()
    command = home.copy()
    command[0] += 1.0
    safe.driver.t_ns += 10**9  # the next observation comes a second later
    safe.step(command)  # issued right at the reset: speed allows one tick's 0.1 rad
    assert np.isclose(safe.sent[0], home[0] + 1.5 * TICK_S) and [e.kind for e in events] == ["speed"]
    safe.step(command)  # a second later: speed allows 1.6 rad, the jump from the frozen arm 0.2
    assert np.isclose(safe.sent[0], home[0] + 0.2) and [e.kind for e in events] == ["speed", "jump"]
    assert np.array_equal(np.delete(safe.sent, 0), np.delete(home, 0))  # the other joints as commanded


def test_a_command_leaving_the_workspace_box_is_refused_for_that_arm(limits):
    home = rig.home_q14()
    ceiling = limits.tcp("left", home[:6])[2] + 0.02
    safe, events = _safe(dataclasses.replace(limits, box_hi=np.r_[limits.box_hi[:2], ceiling]))
    command = home.copy()
    command[1] -= 0.3  # the left shoulder up: its TCP rises 5 cm, past the ceiling
    command[9] += 0.05  # the right elbow: its TCP moves, inside the box
    assert limits.tcp("left", command[:6])[2] > ceiling >= limits.tcp("right", command[7:13])[2]
    safe.step(command)
    assert np.array_equal(safe.sent[:7], home[:7])  # the left arm holds its previous command
    assert np.array_equal(safe.sent[7:], command[7:])  # the right arm goes on
    (event,) = events
    assert event.kind == "workspace" and "left gripper" in event.detail


def test_a_command_that_is_not_14_finite_numbers_is_refused(limits):
    safe, _ = _safe(limits)
    for bad in (np.zeros(13), np.r_[rig.home_q14()[:13], np.nan]):
        with pytest.raises(VPTwinError, match="14 finite numbers"):
            safe.step(bad)
    assert safe.driver.commands == []


def test_the_watchdog_holds_once_when_commands_stop_and_not_after_a_finished_chunk(limits):
    clock = Clock()
    safe, events = _safe(limits, FakeDriver(frozen=True), clock=clock)
    assert safe.poll() is None  # nothing commanded yet: nothing to hold
    target = _moved()
    safe.step(target)  # the frozen arm is still at home: a hold is home, not the target
    clock.now += limits.watchdog_s * 0.9
    assert safe.poll() is None
    clock.now += limits.watchdog_s * 0.2
    command, before = safe.poll()
    assert np.array_equal(command, rig.home_q14()) and np.array_equal(safe.driver.commands[-1], rig.home_q14())
    assert before.time_ns == TICK_NS and [e.kind for e in events] == ["watchdog"]
    clock.now += 10
    assert safe.poll() is None and len(safe.driver.commands) == 2  # held once per stall
    safe.step(target)
    safe.idle()  # the chunk is done: commands stopping now is no stall
    clock.now += 10
    assert safe.poll() is None and len(safe.driver.commands) == 3


@pytest.mark.parametrize("driver_cls, last", [(FakeArm, "disable"), (FakeDriver, "close")])
def test_an_emergency_stop_holds_then_disables_and_refuses_every_later_command(limits, driver_cls, last):
    safe, events = _safe(limits, driver_cls(frozen=True))
    safe.step(_moved())
    trip = threading.Thread(target=safe.estop.trigger, args=("operator",))  # a bus message's thread
    trip.start()
    trip.join()
    with pytest.raises(EmergencyStopped, match=r"emergency stop \(operator\)"):
        safe.step(_moved(0.1))  # never sent: the frozen arm's measured position (home) is, as the hold
    assert safe.driver.calls[-2:] == ["step", last] and np.array_equal(safe.driver.commands[-1], rig.home_q14())
    assert [e.kind for e in events] == ["estop"]
    for call in (lambda: safe.reset(None), lambda: safe.step(rig.home_q14())):
        with pytest.raises(EmergencyStopped):
            call()
    assert safe.poll() is None and safe.driver.calls[-1] == last  # held and disabled once
    safe.close()
    assert safe.driver.calls.count("close") == 1


def test_the_robot_service_publishes_what_the_driver_got_and_stops_on_the_latch(limits):
    """On the proxy-real world: a clipped command is logged as clipped; a tripped latch holds (the hold is
    published), disables, and refuses the next request without making a new world."""
    class Publisher:
        def __init__(self) -> None:
            self.actions: list[np.ndarray] = []
            self.on_action = lambda: None

        def put(self, topic_name, schema_name, t_ns, payload, phase=""):
            if topic_name == topics.ACTION.name:
                self.actions.append(joint_vector(m.JointStates.FromString(payload), topic_name, np.float64))
                self.on_action()

    calls: list[str] = []

    class Arm(ProxyRealWorld):
        def disable(self) -> None:
            calls.append("disable")
            self.close()

        def step(self, action14):
            calls.append("step")
            return super().step(action14)

    publisher, worlds = Publisher(), []

    def make_world(size):
        worlds.append(Arm(size=size))
        return worlds[-1]

    robot = RobotService(publisher, make_driver=make_world, rate_hz=1000.0, limits=limits)
    reset = wire.encode([(topics.ROBOT_SERVICE, m.RobotCommand(op="reset", family="grasp_cup", placement="left",
                                                               width=16, height=16))])
    robot.handle(reset)
    chunk = np.tile(rig.home_q14(), (2, 1))
    chunk[1, 4] = limits.upper[4] + 0.05
    reply = wire.decode_batch(robot.handle(wire.encode([
        (topics.ROBOT_SERVICE, m.RobotCommand(op="execute")),
        (topics.ACTION_CHUNK, m.ActionChunk(values=chunk.ravel().tolist(), frames=2))])))
    assert _ack(reply).steps == 2
    sent = [step[2] for step in _steps(reply)]
    assert sent[1][4] == limits.upper[4] and publisher.actions[1][4] == limits.upper[4]
    robot.estop.trigger("operator")
    robot.poll()  # what the node's idle loop does
    assert calls[-2:] == ["step", "disable"] and len(publisher.actions) == 3  # the hold is on the bus
    assert np.allclose(publisher.actions[-1], robot.driver.sent)
    with pytest.raises(EmergencyStopped, match="operator"):
        robot.handle(reset)
    assert len(worlds) == 1  # no new world after the stop
    robot.close()

    # Tripped mid-chunk (a bus message while executing): the next step is a published hold, then the refusal.
    publisher.actions.clear()
    robot = RobotService(publisher, make_driver=make_world, rate_hz=1000.0, limits=limits)
    robot.handle(reset)
    publisher.on_action = lambda: robot.estop.trigger("mid-chunk")
    with pytest.raises(EmergencyStopped, match="mid-chunk"):
        robot.handle(wire.encode([(topics.ROBOT_SERVICE, m.RobotCommand(op="execute")),
                                  (topics.ACTION_CHUNK, m.ActionChunk(values=np.tile(_moved(), (5, 1)).ravel().tolist(),
                                                                      frames=5))]))
    assert calls[-3:] == ["step", "step", "disable"]  # one step of the chunk, the hold, then disabled
    assert len(publisher.actions) == 2 and np.allclose(publisher.actions[1], robot.driver.sent)
    robot.close()


@pytest.mark.slow
def test_the_defaults_leave_the_scripted_demos_untouched(limits):
    """Fails if a default limit clips or refuses a step of the demonstrations with the widest moves: the wrist
    flips of the drawer families and grasp_cup relocate (3.01 rad in one tick), the lowest and farthest-out
    TCPs (grasp_cup far, place_cube_drawer left, remove_cloth center)."""
    for family, placement, variant in (("open_close_drawer", "center", "default"),
                                       ("grasp_cup", "left", "green-relocate"), ("grasp_cup", "far", "green"),
                                       ("place_cube_drawer", "left", "red"), ("remove_cloth", "center", "white")):
        ep = run_demo(family, placement, variant, seed=0, size=16)
        safe, events = _safe(limits, Replay(ep))
        for action in ep.actions:
            safe.step(action)
            assert np.array_equal(safe.sent, action), (family, placement, variant, events)
        assert events == [], (family, placement, variant)


@pytest.mark.slow
def test_the_robot_node_stops_on_sigterm_and_on_a_bus_message(tmp_path, capfd):
    """Two robot nodes on the proxy-real world: SIGTERM to one holds it (the hold is published) and disables it
    before it exits; `vptwin bus estop` stops the other, whose next request is refused."""
    specs = parse_nodes("robot,robot2=robot")
    actions: list[str] = []  # publisher ids of the actions on the bus
    reset = m.RobotCommand(op="reset", family="grasp_cup", placement="left", width=16, height=16)
    with runtime(specs, [f"unixsock-stream/{tmp_path}/hub.sock"], "rt", ready_timeout_s=240) as rt, \
            open_session(connect=[rt.endpoint], mode="client") as session:
        sub = session.declare_subscriber(key_for("rt", topics.ACTION.name),
                                         lambda s: actions.append(Stamp.from_sample(s).publisher))
        client = RuntimeClient(session, "rt", timeout_s=240)
        try:
            client.wait_for(["robot", "robot2"], 60)
            client.robot(reset, node="robot")
            client.robot(reset, node="robot2")
            rt.procs["robot2"].send_signal(signal.SIGTERM)
            assert rt.next_death(timeout_s=60) == ("robot2", 0)
            stop = subprocess.run([*vptwin_exe(), "bus", "estop", "--connect", rt.endpoint, "--session", "rt",
                                   "--reason", "operator pressed stop"], capture_output=True, text=True, timeout=120)
            assert stop.returncode == 0, stop.stderr
            deadline = time.monotonic() + 30
            while "robot" not in actions:  # the idle node holds within its next poll
                assert time.monotonic() < deadline
                time.sleep(0.05)
            with pytest.raises(VPTwinError, match=r"emergency stop \(bus message: operator pressed stop\)"):
                client.robot(reset, node="robot")
        finally:
            client.close()
            sub.undeclare()
    err = capfd.readouterr().err
    assert "safety: emergency stop (the node was interrupted (signal 15))" in err
    assert "safety: emergency stop (bus message: operator pressed stop)" in err
    assert sorted(actions) == ["robot", "robot2"]  # one hold each, nothing else was executed


def test_a_bus_emergency_stop_is_a_registry_message_the_robot_node_trips_on_and_the_recorder_keeps(tmp_path):
    """`vptwin bus estop` on a hub: the robot node's subscription (`BusRig`) trips its latch with the reason, and
    `vptwin bus record` logs the stop in the episode it interrupts. Fails if the stop's key or message is not the
    registry's, if its reason is lost, or if the recorder drops it."""
    from tests.conftest import FakeBytes, FakeSample
    from vptwin_rt.bus.record import BusRecorder
    from vptwin_rt.cli import main
    from vptwin_rt.runtime.drivers import BusRig
    from vptwin_rt.world.safety import EmergencyStop

    endpoint = f"unixsock-stream/{tmp_path}/hub.sock"
    heard: list = []
    with open_session(listen=[endpoint], mode="router"), open_session(connect=[endpoint], mode="client") as node:
        latch = EmergencyStop()
        bus_rig = BusRig(node, "rt", latch)
        sub = node.declare_subscriber(key_for("rt", topics.ESTOP.name), heard.append)
        try:
            assert main(["bus", "estop", "--connect", endpoint, "--session", "rt", "--reason", "operator pressed stop",
                         "--wait", "30"]) == 0
            deadline = time.monotonic() + 10
            while latch.reason is None or not heard:
                assert time.monotonic() < deadline
                time.sleep(0.01)
        finally:
            sub.undeclare()
            bus_rig.close()
    assert latch.reason == "bus message: operator pressed stop"
    (sample,) = heard
    stop = m.EmergencyStop.FromString(sample.payload.to_bytes())
    stamp = Stamp.from_sample(sample)
    assert stop.reason == "operator pressed stop" and stamp.publisher == "estop"

    recorder = BusRecorder("rt", tmp_path / "out")
    meta = m.EpisodeMetaMsg(episode_id="trial", family="grasp_cup").SerializeToString()
    for topic, payload, at in ((topics.EPISODE_META, meta, Stamp(stamp.t_ns - 1, 0, "planner", 1, "start")),
                               (topics.ESTOP, sample.payload.to_bytes(), stamp),
                               (topics.EPISODE_META, meta, Stamp(stamp.t_ns + 1, 1, "planner", 1, "end"))):
        recorder.handle(FakeSample(key_for("rt", topic.name), FakeBytes(payload), FakeBytes(at.to_bytes())))
    recorder.close()
    from replay import open_log

    with open_log(tmp_path / "out" / "trial.mcap") as log:
        ((t_ns, logged),) = log.records(topics.ESTOP)
    assert (t_ns, logged.reason) == (stamp.t_ns, "operator pressed stop")
