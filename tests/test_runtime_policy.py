"""The open-loop policy as a node: `vptwin plan --planner open-loop --bus` with the robot and policy nodes' own
services (called in this process through the same batches) gives the in-process trial's log, and a policy node
that serves another family's policy, or a request it does not know, is one clear line."""

from __future__ import annotations

import numpy as np
import pytest

from replay import open_log
from schemas import messages as m
from schemas import topics
from tests.runtime_nodes import Bus, InProcessNodes, OnDevice
from tests.test_policy import _checkpoint
from vptwin_rt.errors import SchemaError, VPTwinError
from vptwin_rt.policy import checkpoint
from vptwin_rt.policy.run import run_policy_trial
from vptwin_rt.runtime import services, wire
from vptwin_rt.runtime.policy_trial import run_bus_policy_trial
from vptwin_rt.runtime.robot import RobotService

torch = pytest.importorskip("torch")
SIZE = 32


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    torch.set_num_threads(1)
    directory = _checkpoint(tmp_path_factory.mktemp("policy") / "policy")
    model, manifest = checkpoint.load(directory)
    return directory, model, manifest


def _nodes(policy, bus: Bus):
    directory, model, manifest = policy
    robot = RobotService(bus, rate_hz=1000.0)  # no need to pace a test at 15 Hz
    served = checkpoint.policy_id(directory)
    return robot, InProcessNodes({topics.ROBOT_SERVICE.name: robot.handle, topics.POLICY_SERVICE.name:
                                  lambda data: services.serve_policy(model, manifest, served, data)})


def _messages(path) -> dict[str, list[tuple[int, object]]]:
    with open_log(path) as log:
        return {t: [(ts, msg) for _, ts, msg in log.messages([t])] for t in log.topic_names}


@pytest.mark.parametrize("execution", ["chunk", "ensemble"])
def test_the_policy_through_the_nodes_runs_the_in_process_trial(policy, tmp_path, execution):
    """Message for message the in-process log: same topics, counts and times, frames, poses and outcome byte for
    byte; actions and joint states too chunk by chunk, and to 1e-6 rad when ensembled (the ensembled action is
    rounded to an ActionChunk's float32). Catches an observation the controller sees one step late, a step index
    off by one, a lost step or outcome."""
    directory, model, _ = policy
    local = run_policy_trial(0, "grasp_cup", "center", "green", tmp_path / "local", model,
                             checkpoint.policy_id(directory), execution, 0, SIZE)
    bus = Bus()
    robot, client = _nodes(policy, bus)
    try:
        remote = run_bus_policy_trial(client, bus, 0, "grasp_cup", "center", "green", tmp_path / "bus", execution, 0,
                                      SIZE)
    finally:
        robot.close()
    assert (remote.executed_success, remote.failure_mode, remote.no_decision) == \
        (local.executed_success, local.failure_mode, True)
    expected, got = _messages(local.path), _messages(remote.path)
    assert sorted(got) == sorted(expected)
    for topic, messages in expected.items():
        assert [t for t, _ in got[topic]] == [t for t, _ in messages], topic
        for (_, a), (_, b) in zip(messages, got[topic], strict=True):
            if topic in (topics.ACTION.name, topics.JOINT_STATE.name) and execution == "ensemble":
                # the rounded actions move the arms by ~3e-8 rad (measured): the same frames and poses still
                np.testing.assert_allclose([j.position for j in b.joints], [j.position for j in a.joints], rtol=0,
                                           atol=1e-6)
            elif topic == topics.EPISODE_META.name:
                assert b.provenance.pop("runtime") == "bus"
                assert b == a
            else:
                assert b.SerializeToString() == a.SerializeToString(), topic
    assert len(expected[topics.ACTION.name]) == model.config.horizon
    # what the robot node published as it went is the log's steps
    published = [name for name, _, _ in bus.messages() if name == topics.CAMERA.name]
    assert len(published) == model.config.horizon


def test_the_trial_log_names_the_policy_nodes_device_off_the_cpu(policy, tmp_path):
    """The policy node's reply says where it ran the policy, and the bus trial's log records it as the in-process
    trial records its own (`policy_device`); on the CPU neither says anything (the test above: the logs match)."""
    directory, model, manifest = policy
    bus = Bus()
    robot = RobotService(bus, rate_hz=1000.0)
    on_gpu = OnDevice(model, "cuda:1")
    client = InProcessNodes({topics.ROBOT_SERVICE.name: robot.handle, topics.POLICY_SERVICE.name: lambda data:
                             services.serve_policy(on_gpu, manifest, checkpoint.policy_id(directory), data)})
    try:
        remote = run_bus_policy_trial(client, bus, 0, "grasp_cup", "center", "green", tmp_path, "chunk", 0, SIZE)
    finally:
        robot.close()
    with open_log(remote.path) as log:
        assert log.meta.provenance["policy_device"] == "cuda:1"


def _rig_log(path, steps: int = 5):
    """An episode as a rig without object poses records it (frames, actions and joint states at home)."""
    from recorder import EpisodeWriter
    from schemas.records import EpisodeMeta
    from tests.conftest import frame_time, synthetic_frame
    from vptwin_rt.world.rig import home_q14

    meta = EpisodeMeta("rig", "grasp_cup", variant="green", placement="center", fps=topics.FPS)
    with EpisodeWriter(path, meta) as w:
        for i in range(steps):
            w.add_step(frame_time(i), frame=synthetic_frame(i, SIZE), action=home_q14(), joint_state=home_q14())
    return path


def test_the_policy_over_the_bus_on_a_robot_without_poses_asks_its_labeller_as_in_process(policy, tmp_path):
    """A robot node that measures no object poses: the bus trial leaves the outcome `unlabelled`, asks the
    labeller with the executed frames and writes its label, as the in-process trial on the same driver does.
    Catches the bus path forgetting the labeller (its log would then say `failure`, a measured-looking outcome
    nobody measured, and nobody would be asked)."""
    from schemas.records import UNLABELLED
    from vptwin_rt.config.common import RobotOptions
    from vptwin_rt.world import label as L
    from vptwin_rt.world.drivers import Robot
    from vptwin_rt.world.playback import ReplayDriver

    directory, model, manifest = policy
    rig = _rig_log(tmp_path / "rig.mcap")
    asked = []

    def labeller(trial_id, family, variant, frames):
        asked.append((trial_id, family, variant, len(frames)))
        return L.operator_label(True, "alice", trial_id=trial_id)

    robot = Robot(RobotOptions(robot="replay", replay_log=str(rig)))
    local = run_policy_trial(0, "grasp_cup", "center", "green", tmp_path / "local", model,
                             checkpoint.policy_id(directory), "chunk", 0, SIZE, robot=robot, labeller=labeller)
    robot.close()
    bus = Bus()
    node = RobotService(bus, make_driver=lambda size: ReplayDriver(rig), rate_hz=1000.0)
    client = InProcessNodes({topics.ROBOT_SERVICE.name: node.handle, topics.POLICY_SERVICE.name: lambda data:
                             services.serve_policy(model, manifest, checkpoint.policy_id(directory), data)})
    try:
        remote = run_bus_policy_trial(client, bus, 0, "grasp_cup", "center", "green", tmp_path / "bus", "chunk", 0,
                                      SIZE, labeller=labeller)
    finally:
        node.close()
    steps = model.config.horizon
    assert asked == [(local.trial_id, "grasp_cup", "green", steps)] * 2
    assert (remote.executed_success, remote.failure_mode) == (local.executed_success, local.failure_mode) == (True, "")
    for summary in (local, remote):
        with open_log(summary.path) as log:
            (outcome,) = [msg for _, msg in log.records(topics.TRIAL_OUTCOME)]
            assert (outcome.executed_success, outcome.failure_mode) == (False, UNLABELLED)
            assert (log.meta.outcome, log.meta.provenance["outcome_label"]) == ("success", "operator:alice")
            assert log.meta.provenance["outcome_reason"] == L.NO_POSES
            assert [lb.labeller for lb in log.labels()] == ["alice"]


def test_a_policy_node_of_another_family_or_a_foreign_op_is_one_line(policy, tmp_path):
    bus = Bus()
    robot, client = _nodes(policy, bus)
    try:
        with pytest.raises(VPTwinError, match="serves a policy trained on 'grasp_cup', not 'open_close_drawer'"):
            run_bus_policy_trial(client, bus, 0, "open_close_drawer", "center", "default", tmp_path, "chunk", 0, SIZE)
        _, model, manifest = policy
        with pytest.raises(VPTwinError, match="unknown op 'dance'"):
            services.serve_policy(model, manifest, "p", wire.encode([(topics.POLICY_SERVICE, m.RobotAck(op="dance"))]))
        with pytest.raises(SchemaError, match="one camera frame and one joint state"):
            services.serve_policy(model, manifest, "p", wire.encode([(topics.POLICY_SERVICE, m.RobotAck(op="act"))]))
    finally:
        robot.close()
    assert not list(tmp_path.glob("*.mcap*"))  # refused before the trial started


def test_the_policy_node_and_plan_over_the_bus_refuse_what_cannot_run():
    from vptwin_rt.config.plan import PlanConfig
    from vptwin_rt.runtime.supervisor import parse_nodes

    with pytest.raises(VPTwinError, match="a policy node needs --policy DIR"):
        parse_nodes("robot,policy")
    assert parse_nodes("robot,policy", policy="data/policy", device="cuda:1")[1].options == (
        "--policy", "data/policy", "--device", "cuda:1")  # `vptwin up --device` reaches the policy node
    base = dict(family="grasp_cup", trials=1, out="t", planner="open-loop")
    with pytest.raises(VPTwinError, match="give no --policy"):
        PlanConfig(**base, policy="p", bus="tcp/127.0.0.1:7447")
    with pytest.raises(VPTwinError, match="needs --policy DIR"):
        PlanConfig(**base)
    assert PlanConfig(**base, bus="tcp/127.0.0.1:7447").policy is None
    with pytest.raises(VPTwinError, match="--device is for the in-process predictor or policy"):
        PlanConfig(**base, bus="tcp/127.0.0.1:7447", device="cuda")  # the policy node's device, not ignored

