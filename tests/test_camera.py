"""The camera node: a generated video file as the source, published at 15 Hz with its capture times; a source
faster than the rig is thinned; frames the device drops are counted, printed and recorded by `bus record` as
`/bus/gap`; a camera that does not open is one line and exit 1; `vptwin up` runs it as a node."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from replay import open_log
from schemas import messages as m
from schemas import topics
from schemas.codec import image_array
from schemas.records import EpisodeMeta
from tests.conftest import FakeBytes, FakeSample, run_cli
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.record import record_from_bus
from vptwin_rt.bus.session import Stamp, open_session
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime.camera import CameraNode, open_camera
from vptwin_rt.runtime.supervisor import parse_nodes, runtime

SESSION = "cam"
PERIOD_NS = 1e9 / topics.FPS
START_NS = 1_700_000_000_000_000_000


def _video(path, n: int, fps: float = topics.FPS, size=(24, 32)) -> list[np.ndarray]:
    """A lossless (FFV1) video of n distinct frames; returns them as RGB."""
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 256, (*size, 3), dtype=np.uint8) for _ in range(n)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (size[1], size[0]))
    assert writer.isOpened()
    for rgb in frames:
        writer.write(np.ascontiguousarray(rgb[..., ::-1]))
    writer.release()
    return frames


class WallClock:
    """A wall clock that only moves when the node sleeps (a file is paced without waiting in the test)."""

    def __init__(self) -> None:
        self.now_ns, self.slept = START_NS, 0.0

    def __call__(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.slept += seconds
        self.now_ns += round(seconds * 1e9)


class Dropping:
    """A capture that loses the frames at `lost` (grabbed by the device, never delivered)."""

    def __init__(self, capture, lost: set[int]) -> None:
        self.capture, self.lost, self.i = capture, lost, 0

    def grab(self) -> bool:
        while self.i in self.lost:
            self.capture.grab()
            self.i += 1
        self.i += 1
        return self.capture.grab()

    def __getattr__(self, name):
        return getattr(self.capture, name)


class FakeOut:
    """Stands in for a Zenoh publisher: keeps what the node puts."""

    def __init__(self) -> None:
        self.samples: list[tuple[Stamp, np.ndarray]] = []

    def put(self, payload, attachment):
        self.samples.append((Stamp.from_sample(FakeSample("", FakeBytes(b""), FakeBytes(attachment))),
                             image_array(m.RawImage.FromString(payload), topics.CAMERA.name)))


class FakePublisher:
    publisher_id, epoch_ns = "camera", 42

    def __init__(self) -> None:
        self.out = FakeOut()

    def publisher(self, topic_name, schema_name):
        assert topic_name == topics.CAMERA.name
        return self.out


def test_a_video_file_is_published_over_the_bus_at_its_pace_with_capture_times(tmp_path):
    """Fails on BGR published as RGB, a frame lost or repeated, stamps that are not the capture times on the
    15 Hz grid, sequence numbers that skip, or a file not paced to its own frame times."""
    frames = _video(tmp_path / "v.avi", 20)
    endpoint = f"unixsock-stream/{tmp_path}/cam.sock"
    got: list[tuple[Stamp, np.ndarray]] = []
    done = threading.Event()

    def receive(sample) -> None:
        got.append((Stamp.from_sample(sample), image_array(m.RawImage.FromString(sample.payload.to_bytes()),
                                                           topics.CAMERA.name)))
        if len(got) == len(frames):
            done.set()

    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        sub = b.declare_subscriber(f"vptwin/{SESSION}/**", receive)
        publisher = BusPublisher(a, SESSION, "camera")
        publisher.wait_for_subscriber(20)
        capture, from_file = open_camera(str(tmp_path / "v.avi"))
        clock = WallClock()
        stats = CameraNode(capture, publisher, from_file=from_file, wall_ns=clock, sleep=clock.sleep).run()
        assert done.wait(30)
        sub.undeclare()
        publisher.close()
    assert from_file and stats.published == 20 and stats.dropped == 0
    assert [s.seq for s, _ in got] == list(range(20)) and {s.publisher for s, _ in got} == {"camera"}
    assert [s.t_ns for s, _ in got] == [START_NS + round(i * PERIOD_NS) for i in range(20)]
    assert all(np.array_equal(f, frames[i]) for i, (_, f) in enumerate(got))
    assert clock.slept == pytest.approx(19 / topics.FPS, abs=1e-6)


def test_a_source_faster_than_the_rig_is_thinned_to_15_hz(tmp_path):
    frames = _video(tmp_path / "fast.avi", 30, fps=30.0)
    capture, _ = open_camera(str(tmp_path / "fast.avi"))
    clock, publisher = WallClock(), FakePublisher()
    stats = CameraNode(capture, publisher, from_file=True, wall_ns=clock, sleep=clock.sleep).run()
    got = publisher.out.samples
    assert stats.published == 15 and stats.gaps == [] and [s.seq for s, _ in got] == list(range(15))
    assert all(np.array_equal(f, frames[2 * i]) for i, (_, f) in enumerate(got))  # every other frame


def test_dropped_frames_are_counted_printed_and_recorded_as_gaps(tmp_path):
    """Frames 5, 6 and 12 never come out of the device: the node counts 3 in 2 gaps and says when, and the log
    `bus record` makes holds the 17 frames at their capture times and a `/bus/gap` record per hole."""
    frames = _video(tmp_path / "v.avi", 20)
    endpoint = f"unixsock-stream/{tmp_path}/drop.sock"
    result: dict = {}
    lines: list[str] = []
    meta = EpisodeMeta("cam-ep", "grasp_cup").to_proto().SerializeToString()
    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        recorder = threading.Thread(target=lambda: result.update(r=record_from_bus(
            b, SESSION, tmp_path / "out", episodes=1, idle_timeout_s=30)))
        recorder.start()
        robot, camera = BusPublisher(a, SESSION, "robot"), BusPublisher(a, SESSION, "camera")
        robot.wait_for_subscriber(20)
        em = topics.EPISODE_META
        robot.put(em.name, em.schema_name, START_NS, meta, "start")
        capture, _ = open_camera(str(tmp_path / "v.avi"))
        clock = WallClock()
        stats = CameraNode(Dropping(capture, {5, 6, 12}), camera, from_file=True, wall_ns=clock, sleep=clock.sleep,
                           on_gap=lines.append).run()
        robot.put(em.name, em.schema_name, clock(), meta, "end")
        recorder.join(timeout=60)
        robot.close()
        camera.close()
    assert (stats.published, stats.dropped, [g[2] for g in stats.gaps]) == (17, 3, [2, 1])
    assert lines[0].startswith("camera: 2 frame(s) dropped between 0.267 s and 0.467 s")
    kept = [i for i in range(20) if i not in {5, 6, 12}]
    with open_log(result["r"].written[0]) as log:
        t, got = log.frames()
        assert list(t) == [START_NS + round(i * PERIOD_NS) for i in kept]
        assert all(np.array_equal(f, frames[i]) for f, i in zip(got, kept))
        gaps = [g for _, g in log.records(topics.BUS_GAP)]
    assert [(g.topic, g.publisher_id, g.first_missing_seq, g.last_missing_seq) for g in gaps] == [
        (topics.CAMERA.name, "camera", 5, 6), (topics.CAMERA.name, "camera", 12, 12)]


class LiveCamera:
    """A device delivering a frame per tick of `clock`, late by the ticks in `late` (frame index -> ticks), then
    nothing (every grab fails)."""

    def __init__(self, clock: WallClock, n: int, late: dict[int, int]) -> None:
        self.clock, self.n, self.late, self.i, self.tick = clock, n, late, 0, 0

    def grab(self) -> bool:
        if self.i >= self.n:
            return False
        self.tick += (1 + self.late.get(self.i, 0)) if self.i else 0
        self.clock.now_ns = START_NS + round(PERIOD_NS * self.tick)
        self.i += 1
        return True

    def retrieve(self):
        return True, np.full((4, 4, 3), self.i - 1, np.uint8)


def test_a_live_source_is_stamped_when_grabbed_and_its_stalls_are_gaps():
    """Fails if a device's frames are stamped other than at their grab, if a stall of two ticks is not two
    dropped frames, or if a device that stops delivering is not an error."""
    clock, publisher = WallClock(), FakePublisher()
    lines: list[str] = []
    with pytest.raises(VPTwinError, match="no frame in 30 tries: the camera has stopped delivering"):
        CameraNode(LiveCamera(clock, 8, {5: 2}), publisher, from_file=False, wall_ns=clock, sleep=clock.sleep,
                   on_gap=lines.append).run()
    got = publisher.out.samples
    assert [s.seq for s, _ in got] == [0, 1, 2, 3, 4, 7, 8, 9] and [f[0, 0, 0] for _, f in got] == list(range(8))
    assert [s.t_ns for s, _ in got] == [START_NS + round(PERIOD_NS * k) for k in (0, 1, 2, 3, 4, 7, 8, 9)]
    assert clock.slept == 0 and len(lines) == 1 and lines[0].startswith("camera: 2 frame(s) dropped")


def test_a_camera_that_does_not_open_is_one_line_and_exit_1(tmp_path):
    with pytest.raises(VPTwinError, match="no such file"):
        open_camera(str(tmp_path / "missing.avi"))
    (tmp_path / "junk.avi").write_bytes(b"not a video")
    with pytest.raises(VPTwinError, match="does not open"):
        open_camera(str(tmp_path / "junk.avi"))
    result = run_cli("up", "--nodes", "camera", "--camera", "7", "--listen", f"unixsock-stream/{tmp_path}/up.sock")
    assert result.returncode == 1 and result.stderr == "vptwin up: camera '7' does not open\n", result.stderr


def test_vptwin_up_runs_a_camera_node_on_a_video_file(tmp_path):
    """The node publishes the file at 15 Hz of wall time once it is up, and stays up at the file's end."""
    frames = _video(tmp_path / "v.avi", 45)
    got: list[tuple[Stamp, np.ndarray]] = []
    with runtime(parse_nodes("camera", camera=str(tmp_path / "v.avi")), [f"unixsock-stream/{tmp_path}/hub.sock"],
                 SESSION, ready_timeout_s=240) as rt, open_session(connect=[rt.endpoint], mode="client") as session:
        sub = session.declare_subscriber(f"vptwin/{SESSION}/{topics.CAMERA.name.lstrip('/')}", lambda s: got.append(
            (Stamp.from_sample(s), image_array(m.RawImage.FromString(s.payload.to_bytes()), topics.CAMERA.name))))
        deadline = time.monotonic() + 60
        while not got or got[-1][0].seq < 44:
            assert time.monotonic() < deadline and rt.next_death(0.05) is None, len(got)
        assert rt.next_death(timeout_s=1.0) is None  # the end of the file is no death
        sub.undeclare()
    seqs = [s.seq for s, _ in got]
    assert len(got) >= 10 and seqs == list(range(seqs[0], 45))  # what came since it was up, nothing lost
    assert all(np.array_equal(f, frames[s.seq]) for s, f in got)
    span_s = (got[-1][0].t_ns - got[0][0].t_ns) / 1e9
    assert span_s == pytest.approx((len(got) - 1) / topics.FPS, abs=1e-3)  # capture times on the file's clock
