"""The bus recorder: sequence gaps and restarted publishers become `/bus/gap` records, wire names are checked,
existing logs are kept, and a SIGKILLed `vptwin bus record` loses at most its open chunk."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from recorder.writer import CHUNK_SIZE, encode_joint_states
from replay import open_log
from replay.info import log_info
from replay.validate import validate
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from tests.conftest import FakeBytes, FakeSample, frame_time, run_cli, synthetic_frame, vptwin_exe, write_episode
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.record import BusRecorder, record_from_bus
from vptwin_rt.bus.sequence import SequenceTracker
from vptwin_rt.bus.session import Stamp, key_for, open_session
from vptwin_rt.errors import VPTwinError

SESSION = "t"


# -- a fake sample, for the recorder's decisions without a network -------------------------------------------
def _sample(topic: str, payload: bytes, stamp: Stamp) -> FakeSample:
    return FakeSample(key_for(SESSION, topic), FakeBytes(payload), FakeBytes(stamp.to_bytes()))


def _meta(episode_id: str = "ep") -> bytes:
    return EpisodeMeta(episode_id, "grasp_cup").to_proto().SerializeToString()


def _frame(i: int, size: int = 16) -> bytes:
    rgb = synthetic_frame(i, size)
    return m.RawImage(timestamp=m.timestamp(frame_time(i)), frame_id="third_view", width=size, height=size,
                      encoding="rgb8", step=size * 3, data=rgb.tobytes()).SerializeToString()


# -- the sequence tracker ------------------------------------------------------------------------------------
def test_tracker_gap_duplicate_restart():
    tr = SequenceTracker()
    s = lambda seq, epoch=1: Stamp(seq * 10, seq, "robot", epoch)  # noqa: E731
    assert tr.observe("/a", s(3)) == (None, True)  # joined late: baseline, not a gap
    assert tr.observe("/a", s(4)) == (None, True)
    gap, fresh = tr.observe("/a", s(7))
    assert fresh and (gap.first_missing, gap.last_missing, gap.missing, gap.restarted) == (5, 6, 2, False)
    assert tr.observe("/a", s(6)) == (None, False)  # at or below the last seen: a duplicate, dropped
    gap, _ = tr.observe("/a", s(2, epoch=5))  # new epoch: restarted, and its seq 0..1 never arrived
    assert gap.restarted and (gap.first_missing, gap.last_missing, gap.previous_epoch_ns, gap.last_seen) == (0, 1, 1, 7)
    assert tr.observe("/a", s(9, epoch=1)) == (None, False)  # a straggler of the old incarnation
    assert tr.observe("/b", s(0)) == (None, True)  # topics are tracked independently


def test_stamp_round_trips_and_a_foreign_or_cut_attachment_is_refused():
    stamp = Stamp(-5, 2**40, "robot-1", 1_765_000_000_000_000_000, "end")
    assert Stamp.from_sample(_sample("/x", b"", stamp)) == stamp
    assert Stamp.from_sample(FakeSample("k", FakeBytes(b""), None)) == Stamp(0, -1, "", 0)  # a pre-stamp publisher
    raw = stamp.to_bytes()
    for bad in (raw[:20], raw[:28], b"XXXX" + raw[4:]):  # cut in the numbers, before the publisher id, foreign
        with pytest.raises(ValueError):
            Stamp.from_sample(FakeSample("k", FakeBytes(b""), FakeBytes(bad)))


# -- wire names and existing logs ----------------------------------------------------------------------------
def test_wire_names_are_checked(tmp_path):
    rec = BusRecorder(SESSION, tmp_path / "out")
    rec.handle(_sample(topics.EPISODE_META.name, _meta("../escape"), Stamp(0, 0, "p", 1, "start")))
    rec.handle(_sample("/prediction/bad name/image", _frame(0), Stamp(0, 0, "p", 1)))
    rec.handle(FakeSample(key_for(SESSION, topics.CAMERA.name), FakeBytes(_frame(0)), FakeBytes(b"not a stamp")))
    rec.close()
    # a prediction topic with a name the registry does not allow is not one of ours: ignored, never a file
    assert rec.result.rejected == 2 and rec.result.ignored == 1 and rec.result.written == []
    assert "episode_id '../escape'" in rec.result.problems[0]
    assert not (tmp_path / "escape.mcap").exists() and not list(tmp_path.rglob("*.mcap*"))


def test_existing_log_is_not_overwritten(tmp_path):
    existing = write_episode(tmp_path / "ep.mcap", n=3)
    before = existing.read_bytes()
    rec = BusRecorder(SESSION, tmp_path)
    with pytest.raises(VPTwinError, match="already exists; not overwriting"):
        rec.handle(_sample(topics.EPISODE_META.name, _meta("ep"), Stamp(0, 0, "p", 1, "start")))
    assert existing.read_bytes() == before
    rec = BusRecorder(SESSION, tmp_path, overwrite=True)
    rec.handle(_sample(topics.EPISODE_META.name, _meta("ep"), Stamp(0, 0, "p", 1, "start")))
    rec.handle(_sample(topics.CAMERA.name, _frame(0), Stamp(frame_time(0), 0, "p", 1)))
    rec.handle(_sample(topics.EPISODE_META.name, _meta("ep"), Stamp(frame_time(0), 1, "p", 1, "end")))
    assert rec.result.written == [existing] and existing.read_bytes() != before


# -- over the wire ------------------------------------------------------------------------------------------
def _record_in_thread(session, out, result: dict) -> threading.Thread:
    thread = threading.Thread(target=lambda: result.update(r=record_from_bus(session, SESSION, out, episodes=1,
                                                                             idle_timeout_s=30)))
    thread.start()
    return thread


def _steps(pub: BusPublisher, indexes, size: int = 16) -> None:
    for i in indexes:
        t = frame_time(i)
        pub.put(topics.CAMERA.name, topics.CAMERA.schema_name, t, _frame(i, size))
        pub.put(topics.ACTION.name, topics.ACTION.schema_name, t,
                encode_joint_states(t, np.full(14, float(i)), topics.ACTION.name))


def test_injected_gap_is_recorded_and_reported(tmp_path):
    endpoint = f"unixsock-stream/{tmp_path}/gap.sock"
    result: dict = {}
    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        rec = _record_in_thread(b, tmp_path / "out", result)
        pub = BusPublisher(a, SESSION, "robot")
        pub.wait_for_subscriber(20)
        pub.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, frame_time(0), _meta("gappy"), "start")
        _steps(pub, range(4))
        # Frames 4 and 5 are lost on the way: the publisher numbered them, the recorder never saw them.
        cam = pub.publisher(topics.CAMERA.name, topics.CAMERA.schema_name)
        for i in range(6, 9):
            cam.put(_frame(i), attachment=Stamp(frame_time(i), i, "robot", pub.epoch_ns).to_bytes())
        pub.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, frame_time(8), _meta("gappy"), "end")
        rec.join(timeout=60)
        pub.close()
    recording = result["r"]
    (gap,) = recording.gaps
    assert (gap.topic, gap.publisher, gap.first_missing, gap.last_missing) == (topics.CAMERA.name, "robot", 4, 5)
    path = recording.written[0]
    with open_log(path) as log:
        (_, record), = log.records(topics.BUS_GAP)
        assert (record.topic, record.first_missing_seq, record.last_missing_seq, record.missing) == (
            topics.CAMERA.name, 4, 5, 2)
        assert len(log.frames()[0]) == 7
    problems = [p for p in validate(path) if p.topic == topics.BUS_GAP.name]
    assert len(problems) == 1 and "seq 4..5 not received" in problems[0].message
    assert any("seq 4..5" in g for g in log_info(path)["gaps"])
    info = run_cli("log", "info", path)
    assert info.returncode == 0 and "bus gaps (1)" in info.stdout


def test_restarted_publisher_yields_a_gap_and_loses_nothing(tmp_path):
    endpoint = f"unixsock-stream/{tmp_path}/restart.sock"
    result: dict = {}
    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        rec = _record_in_thread(b, tmp_path / "out", result)
        first = BusPublisher(a, SESSION, "robot")
        first.wait_for_subscriber(20)
        first.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, frame_time(0), _meta("restart"), "start")
        _steps(first, range(5))
        first.close()
        time.sleep(0.01)  # not a wait for anything: only makes sure the wall-clock epoch moves on
        second = BusPublisher(a, SESSION, "robot")  # same id, new epoch: the node came back
        assert second.epoch_ns > first.epoch_ns
        _steps(second, range(5, 10))
        second.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, frame_time(9), _meta("restart"), "end")
        rec.join(timeout=60)
        second.close()
    recording = result["r"]
    with open_log(recording.written[0]) as log:
        t, frames = log.frames()
        assert len(frames) == 10 and np.array_equal(frames[7], synthetic_frame(7, 16))
        assert len(log.actions()[0]) == 10
        gaps = [g for _, g in log.records(topics.BUS_GAP)]
    assert {g.topic for g in gaps} == {topics.CAMERA.name, topics.ACTION.name, topics.EPISODE_META.name}
    assert all(g.restarted and g.missing == 0 and g.previous_epoch_ns == first.epoch_ns for g in gaps)
    assert {g.topic: g.last_seen_seq for g in gaps}[topics.CAMERA.name] == 4


def test_sigkilled_bus_record_loses_at_most_the_open_chunk(tmp_path):
    endpoint = f"unixsock-stream/{tmp_path}/kill.sock"
    out = tmp_path / "rec"
    recorder = subprocess.Popen([*vptwin_exe(), "bus", "record", "--listen", endpoint, "--session", SESSION,
                                 "--out", out, "--idle-timeout", "120"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
    size, steps = 64, 60
    partial = out / "killed.mcap.partial"
    try:
        with open_session(connect=[endpoint], connect_timeout_s=240) as session:  # the recorder starts slowly
            pub = BusPublisher(session, SESSION, "robot")
            pub.wait_for_subscriber(240)  # the recorder process starts slowly on a loaded machine
            pub.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, frame_time(0), _meta("killed"),
                    "start")
            _steps(pub, range(steps), size)
            # Streaming: everything but the open chunk reaches the disk while the episode is still running
            # (a recorder that kept the episode in memory never gets there, and the test fails at the deadline).
            must_reach = steps * size * size * 3 - CHUNK_SIZE - 16 * 1024
            deadline = time.monotonic() + 240
            while not (partial.exists() and partial.stat().st_size >= must_reach):
                assert recorder.poll() is None, recorder.stderr.read().decode()
                assert time.monotonic() < deadline, f"only {partial.stat().st_size if partial.exists() else 0} " \
                                                    f"of {must_reach} bytes on disk"
                time.sleep(0.05)
            recorder.send_signal(signal.SIGKILL)
            recorder.wait(timeout=30)
            pub.close()
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert not (out / "killed.mcap").exists()
    recovered = tmp_path / "recovered.mcap"
    result = run_cli("log", "recover", partial, recovered)
    assert result.returncode == 0, result.stderr
    assert validate(recovered) == []
    with open_log(recovered) as log:
        _, frames = log.frames()
        _, actions = log.actions()
    per_chunk = CHUNK_SIZE // (size * size * 3) + 1
    assert len(frames) == len(actions) >= steps - per_chunk - 1
    for i in (0, len(frames) // 2, len(frames) - 1):  # an exact, in-order prefix of what was sent
        assert np.array_equal(frames[i], synthetic_frame(i, size)) and actions[i][0] == i


# -- restarts cost no data ------------------------------------------------------------------------------------
def test_an_episode_started_again_is_a_new_attempt_beside_the_first(tmp_path):
    """Fails if a restarted episode is refused ("already exists"), overwrites the first run, counts as an
    ended episode, or is written over a file already there."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "ep.attempt3.mcap").write_bytes(b"left by an earlier run")
    rec = BusRecorder(SESSION, out, overwrite=True)  # --overwrite replaces the first log only, never an attempt
    meta = topics.EPISODE_META

    def run(epoch: int, frames, end: bool) -> None:
        rec.handle(_sample(meta.name, _meta("ep"), Stamp(frame_time(0), 0, "robotA", epoch, "start")))
        for seq, i in enumerate(frames, 1):
            rec.handle(_sample(topics.CAMERA.name, _frame(i), Stamp(frame_time(i), seq - 1, "robotA", epoch)))
        if end:
            rec.handle(_sample(meta.name, _meta("ep"), Stamp(frame_time(frames[-1]), 1, "robotA", epoch, "end")))

    run(1, range(4), end=False)  # killed after 4 frames
    run(2, range(10), end=True)  # restarted: the whole episode again
    assert rec.result.episodes == 1 and rec.result.written == [out / "ep.mcap", out / "ep.attempt2.mcap"]
    run(3, range(6), end=True)  # the same episode once more: attempt 3's name is taken, so attempt 4
    rec.close()
    assert rec.result.written[-1] == out / "ep.attempt4.mcap" and rec.result.episodes == 2
    assert (out / "ep.attempt3.mcap").read_bytes() == b"left by an earlier run"
    with open_log(out / "ep.mcap") as log:
        assert len(log.frames()[0]) == 4
        assert log.meta.provenance["interrupted"] == ("publisher 'robotA' restarted before its end; the new run is "
                                                      "ep.attempt2.mcap")
    for name, n, attempt, follows in (("ep.attempt2.mcap", 10, "2", "ep.mcap"),
                                      ("ep.attempt4.mcap", 6, "4", "ep.attempt2.mcap")):
        with open_log(out / name) as log:
            _, frames = log.frames()
            assert len(frames) == n and np.array_equal(frames[-1], synthetic_frame(n - 1, 16))
            assert "interrupted" not in log.meta.provenance and log.records(topics.BUS_GAP) == []
            provenance = log.meta.provenance
            assert (provenance["bus_attempt"], provenance["bus_attempt_follows"]) == (attempt, follows)


def test_bus_play_killed_and_restarted_during_bus_record_loses_nothing(tmp_path):
    """The lab's case: `bus record --episodes 1` running, `bus play --rate 1 --publisher-id robotA` SIGKILLed
    mid-episode and started again. Every message that crossed the hub (a witness subscribed there sees them) is
    on disk: the first run's in the interrupted `ep.mcap`, the restarted run's, the whole episode, in
    `ep.attempt2.mcap`; and the recorder ends cleanly after the restarted run's end."""
    import zenoh

    source = write_episode(tmp_path / "src" / "ep.mcap", n=60, size=16)  # 4 s at 15 Hz
    endpoint = f"unixsock-stream/{tmp_path}/hub.sock"
    out = tmp_path / "rec"
    seen: list[tuple[str, int, int]] = []  # (topic, epoch, log time) of every sample through the hub

    def witness(sample) -> None:
        stamp = Stamp.from_sample(sample)
        seen.append((str(sample.key_expr).removeprefix(f"vptwin/{SESSION}"), stamp.epoch_ns, stamp.t_ns))

    def camera_epochs() -> list[int]:
        return [epoch for topic, epoch, _ in seen if topic == topics.CAMERA.name]

    def play() -> subprocess.Popen:
        return subprocess.Popen([*vptwin_exe(), "bus", "play", source, "--connect", endpoint, "--session", SESSION,
                                 "--publisher-id", "robotA", "--rate", "1", "--wait", "240"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    with open_session(listen=[endpoint], mode="router") as hub:
        sub = hub.declare_subscriber(f"vptwin/{SESSION}/**", witness)
        recorder = subprocess.Popen([*vptwin_exe(), "bus", "record", "--connect", endpoint, "--session", SESSION,
                                     "--out", out, "--episodes", "1", "--idle-timeout", "240"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs = [recorder]
        try:
            # bus play waits for any subscriber, the witness included: start it once the recorder listens
            probe = hub.declare_publisher(key_for(SESSION, topics.EPISODE_META.name),
                                          allowed_destination=zenoh.Locality.REMOTE)
            deadline = time.monotonic() + 240
            while not probe.matching_status.matching:
                assert recorder.poll() is None and time.monotonic() < deadline, recorder.communicate()
                time.sleep(0.05)
            first = play()
            procs.append(first)
            while len(camera_epochs()) < 15:  # a second of the episode is through: kill it mid-episode
                assert first.poll() is None and time.monotonic() < deadline, first.communicate()
                time.sleep(0.02)
            first.send_signal(signal.SIGKILL)
            first.wait(timeout=30)
            second = play()
            procs.append(second)
            assert second.wait(timeout=240) == 0, second.communicate()
            stdout, stderr = recorder.communicate(timeout=240)
            assert recorder.returncode == 0, stderr
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            sub.undeclare()
    epochs = sorted(set(camera_epochs()))
    assert len(epochs) == 2 and stdout.startswith("1 episode(s)") and "1 log(s) cut short" in stdout
    with open_log(source) as log:
        source_times = {t: [ts for _, ts, _ in log.messages([t])] for t in (topics.CAMERA.name, topics.ACTION.name,
                                                                           topics.JOINT_STATE.name)}
    for path, epoch in ((out / "ep.mcap", epochs[0]), (out / "ep.attempt2.mcap", epochs[1])):
        with open_log(path) as log:
            for topic, times in source_times.items():
                crossed = [t for name, e, t in seen if name == topic and e == epoch]
                assert [ts for _, ts, _ in log.messages([topic])] == crossed, (path, topic)
                assert crossed == times[:len(crossed)]  # an in-order prefix of the episode (the whole: the restart)
            t, frames = log.frames()
            assert all(np.array_equal(f, synthetic_frame(i, 16)) for i, f in enumerate(frames))
            interrupted = log.meta.provenance.get("interrupted", "")
        if epoch == epochs[0]:
            assert 15 <= len(frames) < 60 and "publisher 'robotA' restarted" in interrupted
        else:
            assert len(frames) == 60 and not interrupted
    assert sorted(p.name for p in out.iterdir()) == ["ep.attempt2.mcap", "ep.mcap"]
