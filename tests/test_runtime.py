"""Runtime nodes over a loopback hub: each a separate process, serving a rollout and a prediction; a killed
node is reported by name, to the supervisor and to a caller waiting on it."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from schemas import topics
from tests.conftest import synthetic_frame
from tests.test_device import NO_GPU
from vptwin_rt.bus.session import open_session
from vptwin_rt.errors import NodeDied, SchemaError, VPTwinError
from vptwin_rt.predictor.interface import PredictionRequest, load_predictor
from vptwin_rt.runtime import services, wire
from vptwin_rt.runtime.client import RemotePredictor, RuntimeClient
from vptwin_rt.runtime.supervisor import parse_nodes, runtime

SIZE = 16


def _request(t: int = 4, seeds: int = 2) -> PredictionRequest:
    context = np.stack([synthetic_frame(0, SIZE)])
    clips = np.stack([np.stack([synthetic_frame(i, SIZE, seed=k + 1) for i in range(t)]) for k in range(seeds)])
    return PredictionRequest(context, np.zeros((t, 14), np.float32), clips, list(range(seeds)), 15.0)


def test_batches_round_trip_and_reject_foreign_items():
    request = _request()
    reply = services.serve_predict(load_predictor("sim-seed0"), services.predict_request("p", request), "sim-seed0")
    info, frames = services.read_prediction(reply, "p")
    assert info.model_id and np.array_equal(frames, request.seed_frames[0, 1:])  # sim-seed0: seed 0's frames 1..
    with pytest.raises(SchemaError, match="not a registry topic"):
        wire.decode_batch(wire.encode([(topics.Topic("/not/ours", "x", topics.CAMERA.schema, ""), b"")]))
    with pytest.raises(SchemaError, match="cut short"):
        wire.decode_batch(services.predict_request("p", request)[:-5])


class _ShowsAnchor:
    """Answers every frame with the anchor it was given (or the first context frame)."""

    model_id, checkpoint_hash, uses_seeds = "shows-anchor", "", False

    def predict(self, request: PredictionRequest) -> np.ndarray:
        first = request.context_frames[0] if request.anchor_frame is None else request.anchor_frame
        assert first.flags.writeable  # torch warns on every read-only frame it is handed
        return np.repeat(first[None], request.n_frames - request.n_context, axis=0)


def test_the_anchor_frame_crosses_the_wire_apart_from_the_context():
    """Fails if the anchor is dropped, arrives as an extra context frame, or arrives read-only."""
    request = PredictionRequest(np.stack([synthetic_frame(0, SIZE)]), np.zeros((4, 14), np.float32), None, None, 15.0)
    for anchor in (None, synthetic_frame(9, SIZE, seed=5)):
        request.anchor_frame = anchor
        _, frames = services.read_prediction(services.serve_predict(_ShowsAnchor(), services.predict_request(
            "p", request)), "p")
        assert frames.shape == (3, SIZE, SIZE, 3)
        assert np.array_equal(frames[0], request.context_frames[0] if anchor is None else anchor)


@pytest.fixture
def hub(tmp_path):
    specs = parse_nodes("predictor,sim", predictor="copy-last", workers=1)
    with runtime(specs, [f"unixsock-stream/{tmp_path}/hub.sock"], "rt", ready_timeout_s=240) as rt:
        yield rt


def test_nodes_serve_a_rollout_and_a_prediction(hub):
    with open_session(connect=[hub.endpoint], mode="client") as session:
        client = RuntimeClient(session, "rt", timeout_s=240)
        try:
            client.wait_for(["predictor", "sim"], 60)
            q0 = np.zeros(14)
            q0[[6, 13]] = 0.04  # grippers open
            ids, clips, state = client.rollout("t0", "grasp_cup", "center", "green", [0, 1], (SIZE, SIZE), q0, None,
                                        np.tile(q0, (3, 1)))
            assert ids == [0, 1] and clips.shape == (2, 4, SIZE, SIZE, 3) and clips.dtype == np.uint8
            assert "cup" in state.names and len(state.left_tcp) == 4 * 3  # seed 0's state for b_sim
            request = PredictionRequest(clips[0, :1], np.tile(q0, (4, 1)).astype(np.float32), clips, ids, 15.0)
            frames = RemotePredictor(client).predict(request)
            assert frames.shape == (3, SIZE, SIZE, 3)
            assert all(np.array_equal(f, clips[0, 0]) for f in frames)  # copy-last, computed in the node
        finally:
            client.close()


def test_nodes_joined_to_a_hub_elsewhere_serve_its_callers(tmp_path):
    """`vptwin up --connect`: a predictor node started around no hub of its own (as on a GPU machine) serves a
    caller of another machine's hub. Catches nodes that only ever reach a hub their own `up` started."""
    with runtime([], [f"unixsock-stream/{tmp_path}/hub.sock"], "rt") as hub, \
            runtime(parse_nodes("predictor", predictor="copy-last"), None, "rt", ready_timeout_s=240,
                    connect=hub.endpoint) as joined, \
            open_session(connect=[hub.endpoint], mode="client") as session:
        assert joined.endpoint == hub.endpoint and list(joined.procs) == ["predictor"]
        client = RuntimeClient(session, "rt", timeout_s=120)
        try:
            client.wait_for(["predictor"], 60)
            request = _request()
            assert np.array_equal(RemotePredictor(client).predict(request)[0], request.context_frames[0])
        finally:
            client.close()


def test_up_starts_a_hub_or_joins_one_not_both(capsys):
    from vptwin_rt.cli import main

    assert main(["up", "--listen", "tcp/127.0.0.1:7460", "--connect", "tcp/10.0.0.5:7447"]) == 1
    assert "give one of them" in capsys.readouterr().err


@NO_GPU
def test_up_on_a_gpu_that_is_not_there_is_one_line_before_any_node_starts(capsys):
    """For the predictor and the policy nodes alike: a node must not start only to die on a missing GPU."""
    from vptwin_rt.cli import main

    for nodes in (["--nodes", "predictor"], ["--nodes", "robot,policy", "--policy", "no-such-policy"]):
        assert main(["up", *nodes, "--device", "cuda"]) == 1
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "--device cuda: no CUDA device" in err, err


def test_node_killed_mid_request_is_reported_by_name(tmp_path, monkeypatch):
    marker = tmp_path / "predicting"
    monkeypatch.setenv("VPTWIN_TEST_MARKER", str(marker))
    specs = parse_nodes("predictor", predictor="tests.slow_predictor:make")
    with runtime(specs, [f"unixsock-stream/{tmp_path}/kill.sock"], "rt", ready_timeout_s=240) as rt, \
            open_session(connect=[rt.endpoint], mode="client") as session:
        client = RuntimeClient(session, "rt", timeout_s=90)  # a caller that missed the death waits this long
        try:
            client.wait_for(["predictor"], 60)
            outcome: dict = {}

            def call():
                try:
                    client.predict(_request())
                except Exception as exc:  # noqa: BLE001 - the test inspects it
                    outcome["error"] = exc

            caller = threading.Thread(target=call)
            caller.start()
            deadline = time.monotonic() + 60
            while not marker.exists():  # the prediction is running inside the node
                assert time.monotonic() < deadline and caller.is_alive(), outcome
                time.sleep(0.05)
            rt.procs["predictor"].send_signal(signal.SIGKILL)
            assert rt.next_death(timeout_s=60) == ("predictor", -signal.SIGKILL)
            caller.join(timeout=120)
            assert isinstance(outcome.get("error"), NodeDied) and outcome["error"].node == "predictor", outcome
            with pytest.raises(NodeDied, match="'predictor'"):  # and every later call says so too
                client.predict(_request())
        finally:
            client.close()


class _Publisher:
    """Stands in for a BusPublisher: keeps what the robot would put on the bus."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, int]] = []

    def put(self, topic_name, schema_name, t_ns, payload, phase=""):
        self.sent.append((topic_name, t_ns))


def test_robot_service_executes_a_chunk_publishing_each_step():
    from schemas import messages as m
    from vptwin_rt.runtime.robot import RobotService
    from vptwin_rt.runtime.trial import _ack, _steps

    publisher = _Publisher()
    robot = RobotService(publisher, rate_hz=1000.0)  # no need to pace a test at 15 Hz
    try:
        cmd = m.RobotCommand(trial_id="t", op="reset", family="grasp_cup", placement="left", variant="green",
                             seed=3, width=SIZE, height=SIZE)
        ((t0, frame, _, q0, poses),) = _steps(wire.decode_batch(robot.handle(wire.encode([(topics.ROBOT_SERVICE,
                                                                                           cmd)]))))
        assert frame.shape == (SIZE, SIZE, 3) and "cup" in poses[0] and publisher.sent == []
        chunk = m.ActionChunk(values=np.tile(q0, (3, 1)).astype(np.float32).ravel().tolist(), frames=3)
        reply = wire.decode_batch(robot.handle(wire.encode([(topics.ROBOT_SERVICE, m.RobotCommand(op="execute")),
                                                            (topics.ACTION_CHUNK, chunk)])))
        ack, steps = _ack(reply), _steps(reply)
        assert ack.steps == 3 and [s[0] for s in steps] == [t0 + round(i * 1e9 / 15) for i in range(3)]
        assert ack.time_ns == steps[-1][0] + round(1e9 / 15) and ack.failure_mode  # holding still: not a grasp
        published = {name for name, _ in publisher.sent}
        assert published == {topics.CAMERA.name, topics.ACTION.name, topics.JOINT_STATE.name,
                             topics.OBJECT_POSES.name} and len(publisher.sent) == 3 * 4
        with pytest.raises(VPTwinError, match="unknown op"):
            robot.handle(wire.encode([(topics.ROBOT_SERVICE, m.RobotCommand(op="dance"))]))
    finally:
        robot.close()
