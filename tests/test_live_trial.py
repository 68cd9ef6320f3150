"""The live view of a trial through the nodes: a staged trial planned by `run_bus_trial` against the nodes' own
services (called in this process through the same request and reply batches, no Zenoh), every sample the bus
would carry kept as a FakeSample. What it publishes as it plans is what its log records, each at its own time;
the judge node's backend id reaches the logged verdicts; `vptwin view --bus`'s LiveView turns the samples into a
recording whose blueprint and entities are read back from the saved .rrd."""

from __future__ import annotations

from collections import Counter

import pytest
import rerun as rr
from rerun.chunk import RrdReader

from replay import open_log
from schemas import topics
from tests.conftest import REPO
from tests.planner_notes import tiny_note
from tests.runtime_nodes import Bus, InProcessNodes, OnDevice
from vptwin_rt.planner.backend import OfflineBackend
from vptwin_rt.planner.trial import trial_setup
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.runtime import services
from vptwin_rt.runtime.robot import RobotService
from vptwin_rt.runtime.trial import run_bus_trial
from vptwin_rt.view.rerun_view import APP_ID, LiveView

BUS, SEEDS, SIZE = "live", 2, 16  # bus session, rollout seeds, frame size
RECORDING = REPO / "docs" / "live_trial.rrd"
JUDGE_ID = "openai/judge-model"  # a judge node running another backend than the orchestrator's offline rules
CANDIDATE_TOPICS = {topics.CANDIDATE_PREDICTION.name, *(topics.candidate_seed_camera(k).name for k in range(SEEDS))}


class OtherJudge(OfflineBackend):
    backend_id = JUDGE_ID


def _bus_trial(out, predictor):
    """One vptwin trial planned through the nodes, `predictor` served by the predictor node: (summary, bus)."""
    bus = Bus(BUS)
    robot, sim = RobotService(bus, rate_hz=1000.0), services.RolloutService()
    schedule, kin, backend = trial_setup("grasp_cup", 1, out, SEEDS, "left", None, None)
    judge = OtherJudge(kin)
    client = InProcessNodes({
        topics.ROBOT_SERVICE.name: robot.handle, topics.ROLLOUT_SERVICE.name: sim.handle,
        topics.PREDICT_SERVICE.name: lambda data: services.serve_predict(predictor, data, "sim-seed0"),
        topics.JUDGE_SERVICE.name: lambda data: services.serve_judge(judge, data)})
    try:
        (placement, variant), = schedule
        summary = run_bus_trial(client, bus, 0, "grasp_cup", placement, variant, out, backend, "vptwin", False, 0,
                                SEEDS, SIZE, kin, note=tiny_note(placement="left", arm="left"))
    finally:
        robot.close()
        sim.close()
    return summary, bus


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    # the node's predictor says it runs on the CPU, as a checkpoint's does by default
    return _bus_trial(tmp_path_factory.mktemp("live"), OnDevice(load_predictor("sim-seed0"), "cpu"))


def test_the_trial_log_names_the_predictor_nodes_device_only_off_the_cpu(trial, tmp_path):
    """`vptwin plan --bus` records the device the predictor node ran on, as an in-process plan records its own:
    fails while the node's reply does not say it, or the orchestrator drops it; a CPU node's trial log keeps
    the keys it always had."""
    with open_log(trial[0].path) as log:
        assert not {"predictor_device", "predictor_precision"} & set(log.meta.provenance)
    summary, _ = _bus_trial(tmp_path, OnDevice(load_predictor("sim-seed0"), "cuda:1"))
    with open_log(summary.path) as log:
        assert log.meta.provenance["predictor_device"] == "cuda:1"
        assert "predictor_precision" not in log.meta.provenance


def test_the_judge_nodes_backend_id_reaches_the_logged_verdicts(trial):
    """Fails while the orchestrator restamps the judge node's verdicts with its own backend's id."""
    summary, bus = trial
    with open_log(summary.path) as log:
        verdicts = [msg for _, msg in log.records(topics.VERDICT)]
        assert log.meta.provenance["backend"] == OfflineBackend.backend_id  # the orchestrator's, for PROPOSE
    assert verdicts and {v.backend_id for v in verdicts} == {JUDGE_ID}
    assert {msg.backend_id for name, _, msg in bus.messages() if name == topics.VERDICT.name} == {JUDGE_ID}


def test_the_planner_publishes_what_it_makes_as_it_makes_it(trial):
    """The plans, chunks and verdicts on the bus are the log's, message for message but for their stamps (which
    catches a candidate's chunk or verdict published under another substage or round); each candidate's seed
    clips and predicted frames are there, frame by frame; and every planner message is stamped after the trial's
    start, later than the one before it (they used to come in one burst after planning, all at the start)."""
    summary, bus = trial
    sent = bus.messages()
    (t0,) = [t for name, t, msg in sent if name == topics.EPISODE_META.name][:1]
    planned = [(name, t, msg) for name, t, msg in sent if name in {
        topics.PLAN.name, topics.ACTION_CHUNK.name, topics.VERDICT.name, *CANDIDATE_TOPICS}]
    times = [t for _, t, _ in planned]
    assert times[0] > t0 and all(a < b for a, b in zip(times, times[1:]))
    for msg in (msg for _, _, msg in planned):
        assert msg.timestamp.ToNanoseconds() in times  # the payload's own time is its stamp
    with open_log(summary.path) as log:
        for topic in (topics.PLAN, topics.ACTION_CHUNK, topics.VERDICT):
            logged = [msg for _, msg in log.records(topic)]
            live = [msg for name, _, msg in planned if name == topic.name]
            for msg in logged + live:
                msg.ClearField("timestamp")
            assert live == logged and logged, topic.name
        chunks = [msg for _, msg in log.records(topics.ACTION_CHUNK)]
    counts = Counter(name for name, _, _ in planned)
    frames = sum(c.frames + 1 for c in chunks)  # a candidate's rollout renders its start and every action
    assert all(counts[topics.candidate_seed_camera(k).name] == frames for k in range(SEEDS)), counts
    assert counts[topics.CANDIDATE_PREDICTION.name] == sum(c.frames for c in chunks), counts
    shape = next(msg for name, _, msg in planned if name == topics.CANDIDATE_PREDICTION.name)
    assert (shape.width, shape.height) == (SIZE, SIZE) and shape.frame_id.startswith("substage 0 round 0 frame 0/")


def _blueprint_views(path) -> list[tuple[str, str, str]]:
    """(view class, origin, name) of every view of the blueprint the recording sent last, read from the .rrd
    (each blueprint a live view sends is a store of its own)."""
    reader = RrdReader(path)
    sent = []
    for store in reader.blueprints():
        rows: dict[str, dict] = {}
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            rows[chunk.entity_path] = {n: batch.column(n)[batch.num_rows - 1].as_py() for n in batch.schema.names
                                       if ":" in n}
            rows[chunk.entity_path]["log_time"] = batch.column("log_time").cast("int64")[batch.num_rows - 1].as_py()
        sent.append(rows)
    latest = max(sent, key=lambda rows: rows["/viewport"]["log_time"])

    def walk(path: str) -> list[tuple[str, str, str]]:
        row = latest["/" + path]
        if path.startswith("view/"):
            return [(row["ViewBlueprint:class_identifier"][0], row["ViewBlueprint:space_origin"][0],
                     (row.get("ViewBlueprint:display_name") or [""])[0])]
        return [v for child in row["ContainerBlueprint:contents"] for v in walk(child)]

    root = bytes(latest["/viewport"]["ViewportBlueprint:root_container"][0]).hex()
    return walk(f"container/{root[:8]}-{root[8:12]}-{root[12:16]}-{root[16:20]}-{root[20:]}")


def _log_times(path, timeline: str = "log_time") -> dict[str, list[int]]:
    """entity -> its rows' times (ns) on `timeline`, in the order they were logged."""
    rows: dict[str, list[tuple[object, int]]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        if timeline not in batch.schema.names:
            continue
        ids = batch.column("rerun.controls.RowId").to_pylist()
        times = batch.column(timeline).cast("int64").to_pylist()
        rows.setdefault(chunk.entity_path, []).extend(zip(ids, times))
    return {e: [t for _, t in sorted(r)] for e, r in rows.items()}


def test_the_live_view_of_the_trial_shows_the_candidates_beside_the_camera(trial, tmp_path):
    """`vptwin view --bus` of the running trial, saved: a view for the camera, the candidate's predicted frames,
    each candidate seed, the plans and the verdicts (no panel for what the bus did not carry: no bank seeds, no
    prediction streams); the candidates' frames at increasing times, after the trial's start."""
    _, bus = trial
    path = tmp_path / "live.rrd"
    rec = rr.RecordingStream(APP_ID, recording_id="live")
    rec.save(path)
    live = LiveView(rec)
    for sample in bus.samples:
        live.show(BUS, sample)
    rec.flush()
    rec.disconnect()

    views = _blueprint_views(path)
    origins = {origin for _, origin, _ in views}
    assert {topics.CAMERA.name, *CANDIDATE_TOPICS, topics.ACTION.name, topics.JOINT_STATE.name,
            topics.VERDICT.name} <= origins, views
    assert ("TextLog", "/", "plans and chunks") in views and ("TextLog", topics.VERDICT.name, "verdicts") in views
    assert not any(topics.seed_of(o) is not None or topics.prediction_name_of(o) for o in origins), views
    times = _log_times(path)
    stamps: dict[str, list[int]] = {}
    for name, t, _ in bus.messages():
        stamps.setdefault(name, []).append(t)
    for entity in (*CANDIDATE_TOPICS, topics.CAMERA.name, topics.PLAN.name, topics.ACTION_CHUNK.name,
                   topics.VERDICT.name):  # at the stamps' times (not the viewer's clock), none dropped
        assert times.get(entity) == stamps[entity], entity
    check_candidates(times)


def check_candidates(times: dict[str, list[int]]) -> None:
    """A live recording's candidate frames: every seed's clips and the predicted frames, each at a time of its own
    after the trial's start (the first camera frame, I0's time), later than the one logged before it."""
    start = min(times[topics.CAMERA.name])
    seeds = sorted(k for e in times if (k := topics.candidate_seed_of(e)) is not None)
    assert seeds and topics.CANDIDATE_PREDICTION.name in times, sorted(times)
    assert len({len(times[topics.candidate_seed_camera(k).name]) for k in seeds}) == 1  # no seed's frames lost
    for entity in (topics.CANDIDATE_PREDICTION.name, *(topics.candidate_seed_camera(k).name for k in seeds)):
        logged = times[entity]
        assert len(logged) > 1 and logged[0] > start and all(a < b for a, b in zip(logged, logged[1:])), entity


def test_the_committed_recording_of_a_trial_over_the_bus():
    """docs/live_trial.rrd, made by scripts/live_trial_view.sh (`vptwin up`, `vptwin view --bus --save` and
    `vptwin plan --bus --critic`, each its own process; make it again after a Rerun upgrade): its blueprint's views,
    its entities, the candidates' frames at increasing times after the trial's start; and on the `received`
    timeline the executed camera frames after the planning (the proxy-real world's own clock stands still while
    the planner plans, so on `log_time` its frames start again at the trial's start)."""
    views = _blueprint_views(RECORDING)
    assert [(cls, origin) for cls, origin, _ in views] == [
        ("2D", topics.CAMERA.name), ("2D", topics.CANDIDATE_PREDICTION.name),
        *(("2D", topics.candidate_seed_camera(k).name) for k in range(2)), ("TimeSeries", topics.ACTION.name),
        ("TimeSeries", topics.JOINT_STATE.name), ("TextLog", "/"), ("TextLog", topics.VERDICT.name)]
    times = _log_times(RECORDING)
    assert {topics.CAMERA.name, topics.ACTION.name, topics.JOINT_STATE.name, topics.PLAN.name,
            topics.ACTION_CHUNK.name, topics.VERDICT.name, topics.JUDGE_STILL.name, *CANDIDATE_TOPICS} == set(times)
    check_candidates(times)
    received = _log_times(RECORDING, "received")
    assert max(received[topics.VERDICT.name]) < min(received[topics.CAMERA.name])
