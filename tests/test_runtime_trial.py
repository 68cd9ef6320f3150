"""A planning trial through the nodes (robot, sim pool, predictor): the predictor node is killed mid-trial;
the trial stops with NodeDied naming it, and both its own log and the log `bus record` made of it say why."""

from __future__ import annotations

import signal
import threading
import time

import pytest

from replay import open_log
from tests.planner_notes import tiny_note
from vptwin_rt.bus.record import record_from_bus
from vptwin_rt.bus.session import open_session
from vptwin_rt.errors import NodeDied, VPTwinError
from vptwin_rt.runtime.supervisor import parse_nodes, runtime
from vptwin_rt.runtime.trial import run_bus_trials


@pytest.mark.slow
def test_trial_through_nodes_stops_cleanly_when_a_node_dies(tmp_path, monkeypatch):
    marker = tmp_path / "predicting"
    monkeypatch.setenv("VPTWIN_TEST_MARKER", str(marker))
    specs = parse_nodes("robot,sim,predictor,judge", predictor="tests.slow_predictor:make")
    outcome: dict = {}
    with runtime(specs, [f"unixsock-stream/{tmp_path}/trial.sock"], "rt", ready_timeout_s=240) as rt, \
            open_session(connect=[rt.endpoint], mode="client") as session:
        recorder = threading.Thread(target=lambda: outcome.update(rec=record_from_bus(
            session, "rt", tmp_path / "recorded", episodes=1, idle_timeout_s=400)))
        recorder.start()

        def trial():
            try:
                run_bus_trials(rt.endpoint, "rt", "grasp_cup", 1, tmp_path / "trials", seeds=1, size=32,
                               placement="left", node_timeout_s=60, note=tiny_note(placement="left", arm="left"))
            except Exception as exc:  # noqa: BLE001 - inspected below
                outcome["error"] = exc

        planner = threading.Thread(target=trial)
        planner.start()
        deadline = time.monotonic() + 400
        while not marker.exists():  # the planner has reached PREDICT: robot and sim pool served it so far
            assert planner.is_alive() and time.monotonic() < deadline, outcome
            time.sleep(0.1)
        rt.procs["predictor"].send_signal(signal.SIGKILL)
        planner.join(timeout=120)
        recorder.join(timeout=120)
    error = outcome.get("error")
    assert isinstance(error, NodeDied) and error.node == "predictor", outcome
    (path,) = (tmp_path / "trials").glob("*.mcap")  # finished, not left as .partial
    with open_log(path) as log:
        assert "'predictor' died" in log.meta.provenance["stopped"]
        assert "trial stopped" in log.meta.provenance["interrupted"]
    (recorded,) = outcome["rec"].written  # the bus saw the episode start and its end with the reason
    with open_log(recorded) as log:
        assert "'predictor' died" in log.meta.provenance["stopped"]


def _messages(path) -> dict[str, list[tuple[int, object]]]:
    with open_log(path) as log:
        return {t: [(ts, msg) for _, ts, msg in log.messages([t])] for t in log.topic_names}


@pytest.mark.slow
def test_a_trial_through_the_nodes_equals_the_in_process_trial(tmp_path):
    """The happy path end to end: the same trial planned in process and through robot, sim-pool and predictor
    nodes (recorded from the bus as it runs) gives the same log, message for message: same topics, counts and
    times; camera, seed, prediction, plan, verdict, pose and outcome payloads byte for byte. Two known
    differences: the metadata's provenance says `runtime: bus`, and planned joint angles agree to 1e-5 rad
    (not bit for bit) from the third chunk on (docs/runtime.md, "Known limits"). The bus also carried the live
    view of the planning: the candidates' clips, and the planner's records at their own times (`runtime/live.py`),
    so the recording holds those too, the records equal but for their stamps."""
    import numpy as np

    from vptwin_rt.planner.trial import run_trials
    from vptwin_rt.predictor.interface import load_predictor

    note = tiny_note(placement="left", arm="left")
    run_trials("grasp_cup", 1, tmp_path / "local", load_predictor("sim-seed0"), seeds=2, size=32, placement="left",
               progress=False, note=note)
    outcome: dict = {}
    specs = parse_nodes("robot,sim,predictor,judge", predictor="sim-seed0")
    with runtime(specs, [f"unixsock-stream/{tmp_path}/same.sock"], "rt", ready_timeout_s=240) as rt, \
            open_session(connect=[rt.endpoint], mode="client") as session:
        recorder = threading.Thread(target=lambda: outcome.update(rec=record_from_bus(
            session, "rt", tmp_path / "recorded", episodes=1, idle_timeout_s=400)))
        recorder.start()
        run_bus_trials(rt.endpoint, "rt", "grasp_cup", 1, tmp_path / "bus", seeds=2, size=32, placement="left",
                       node_timeout_s=240, note=note)
        recorder.join(timeout=400)
        # `plan --bus` without --reference-predictor: a node serving sim-seed0 stops the trial at its first
        # prediction, and the finished log says why.
        with pytest.raises(VPTwinError, match="serves 'sim-seed0', not a VPTwin-Core checkpoint for grasp_cup"):
            run_bus_trials(rt.endpoint, "rt", "grasp_cup", 1, tmp_path / "refused", seeds=2, size=32,
                           placement="left", node_timeout_s=240, note=note, require_core=True)
    (refused,) = (tmp_path / "refused").glob("*.mcap")
    with open_log(refused) as log:
        assert "not a VPTwin-Core checkpoint" in log.meta.provenance["stopped"]
    (local,) = (tmp_path / "local").glob("*.mcap")
    (bus,) = (tmp_path / "bus").glob("*.mcap")
    (recorded,) = outcome["rec"].written
    expected = _messages(local)
    planned = {"/planner/plan", "/planner/action_chunk", "/planner/verdict", "/planner/judge_still", "/planner/vlm"}
    for path in (bus, recorded):
        got = _messages(path)
        live = path == recorded
        if live:
            assert {"/planner/candidate/prediction/image", "/planner/candidate/seed/1/image"} <= set(got)
            got = {t: v for t, v in got.items() if not t.startswith("/planner/candidate/")}
        assert sorted(got) == sorted(expected), path
        for topic, messages in expected.items():
            restamped = live and topic in planned
            if not restamped:
                assert [t for t, _ in got[topic]] == [t for t, _ in messages], (path, topic)
            for (_, a), (_, b) in zip(messages, got[topic], strict=True):
                if restamped:
                    a.ClearField("timestamp")
                    b.ClearField("timestamp")
                if topic == "/planner/action_chunk":
                    np.testing.assert_allclose(b.values, a.values, atol=1e-5, rtol=0)
                elif topic == "/episode/meta":
                    assert b.provenance.pop("runtime") == "bus"
                    assert b == a
                else:
                    assert b.SerializeToString() == a.SerializeToString(), (path, topic)
