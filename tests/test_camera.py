"""The camera node: a generated video file as the source, published at 15 Hz with its capture times; a source
faster than the rig is thinned; frames the device drops are counted, printed and recorded by `bus record` as
`/bus/gap`; a camera that does not open is one line and exit 1; `vptwin up` runs it as a node. A RealSense
(the realsense extra) fed by librealsense's software device: published the same way, in RGB at its frames' own
times; its stream, its device by serial number and each bad input."""

from __future__ import annotations

import subprocess
import sys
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


# --- RealSense (`--camera realsense[:SERIAL]`, the realsense extra): librealsense's own software device stands in
# for the camera. Its frames go through the same sensor calls a real one's do (open, start into a frame queue);
# what only a connected camera exercises is the device list (`rs.context().query_devices()`).

FRAME0_US = 1_750_000_000_000_000  # a frame's own time (global time: the host's clock, epoch us), not the node's


class SoftwareRealSense:
    """A RealSense made by `rs.software_device`: sensors of colour (or depth) streams, frames injected by `send`."""

    def __init__(self, rs, serial: str = "831612073", sensors=((("rgb8", 15, 32, 24),),), options=()) -> None:
        self.rs, self._keep = rs, []
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "Software D435")
        self.device.register_info(rs.camera_info.serial_number, serial)
        self.sensors, uid = {}, 0  # by name: the software sensors, which take frames
        for k, streams in enumerate(sensors):
            sensor = self.sensors[f"sensor {k}"] = self.device.add_sensor(f"sensor {k}")
            for fmt, fps, w, h in streams:
                uid += 1
                vs = rs.video_stream()
                vs.type = rs.stream.depth if fmt == "z16" else rs.stream.color
                vs.uid, vs.width, vs.height, vs.fps = uid, w, h, fps
                vs.fmt, vs.bpp = getattr(rs.format, fmt), 2 if fmt == "z16" else 3
                intrinsics = rs.intrinsics()
                intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy = w, h, 20.0, 20.0
                vs.intrinsics = intrinsics
                sensor.add_video_stream(vs)
            for option in options:
                sensor.add_option(option, rs.option_range(0, 1, 1, 0), True)

    def send(self, capture, rgb: np.ndarray, t_us: int, number: int, domain=None) -> None:
        """A frame of the stream `capture` opened, stamped `t_us` in `domain` (default: global time)."""
        rs = self.rs
        frame = rs.software_video_frame()
        frame.pixels = np.ascontiguousarray(rgb)
        self._keep.append(frame.pixels)  # librealsense reads the pixels when the frame is dequeued
        frame.bpp, frame.stride = 3, 3 * rgb.shape[1]
        frame.timestamp, frame.frame_number = t_us / 1000, number
        frame.domain = domain if domain is not None else rs.timestamp_domain.global_time
        frame.profile = capture.profile
        self.sensors[capture.sensor.get_info(rs.camera_info.name)].on_video_frame(frame)


def test_a_realsense_is_published_like_any_camera_in_rgb_at_its_frames_own_times_with_drops_as_gaps():
    """Frames 5, 6 and 12 never come: the 17 others are published in order, in RGB, stamped with their own times
    (not the node's clock), numbered by grid slot, and the holes counted as 3 frames in 2 gaps. Fails on BGR
    published as RGB, a frame's time replaced by the grab's, a lost frame not counted, or frames out of order."""
    rs = pytest.importorskip("pyrealsense2")
    from vptwin_rt.world.realsense import RealSenseCapture

    camera = SoftwareRealSense(rs)
    capture = RealSenseCapture(rs, camera.device, "realsense", grab_timeout_s=0.01, queue_frames=32)
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(20)]
    times_us = [FRAME0_US + round(i * PERIOD_NS / 1000) for i in range(20)]
    kept = [i for i in range(20) if i not in {5, 6, 12}]
    for i in kept:
        camera.send(capture, frames[i], times_us[i], i)
    clock, publisher, lines = WallClock(), FakePublisher(), []
    node = CameraNode(capture, publisher, from_file=False, wall_ns=clock, sleep=clock.sleep, on_gap=lines.append)
    try:
        with pytest.raises(VPTwinError, match="the camera has stopped delivering"):  # once the frames run out
            node.run()
    finally:
        capture.release()
    got = publisher.out.samples
    assert [s.seq for s, _ in got] == kept and [s.t_ns for s, _ in got] == [times_us[i] * 1000 for i in kept]
    assert all(np.array_equal(f, frames[i]) for (_, f), i in zip(got, kept))
    assert (node.stats.published, node.stats.dropped, [g[2] for g in node.stats.gaps]) == (17, 3, [2, 1])
    assert lines[0].startswith("camera: 2 frame(s) dropped between 0.267 s and 0.467 s")


def test_a_realsense_in_process_is_opened_by_name_and_gives_its_newest_frame_in_rgb(monkeypatch):
    """`vptwin record` / `plan --robot piper --camera realsense` open it through `open_camera` as well (a
    `LocalCamera`): fails if `realsense:SERIAL` is taken for a file name or its frames come out in BGR."""
    rs = pytest.importorskip("pyrealsense2")
    from vptwin_rt.world import drivers as registry
    from vptwin_rt.world import realsense

    camera, opened = SoftwareRealSense(rs), []

    def software_connected(source: str):  # stands in for `rs.context().query_devices()` and nothing else
        opened.append(realsense.RealSenseCapture(rs, realsense.pick_device(rs, [camera.device], source), source,
                                                 grab_timeout_s=0.01))
        return opened[-1]

    monkeypatch.setattr(realsense, "open_realsense", software_connected)
    local = registry.LocalCamera("realsense:831612073")
    try:
        frame = np.random.default_rng(5).integers(0, 256, (24, 32, 3), dtype=np.uint8)
        camera.send(opened[0], frame, FRAME0_US, 0)
        deadline = time.monotonic() + 10
        while True:
            try:
                got = local()
                break
            except VPTwinError:  # no frame yet: the reader thread has not taken it
                assert time.monotonic() < deadline
                time.sleep(0.01)
    finally:
        local.close()
    assert np.array_equal(got, frame)


def test_a_realsense_hardware_clock_is_anchored_to_the_wall_clock_and_again_when_it_wraps():
    """A device without global time counts from its own zero: its frames are placed on the wall clock at the
    first frame and keep their spacing; a counter that runs backwards (its wrap) is anchored once more. Fails on
    device times taken as epoch times, on a re-anchor at every frame (it would ask the clock a third time), or
    on stamps that go back at the wrap."""
    rs = pytest.importorskip("pyrealsense2")
    from vptwin_rt.world.realsense import RealSenseCapture

    camera = SoftwareRealSense(rs)
    t0, t1 = START_NS, START_NS + 7_000_000_000
    capture = RealSenseCapture(rs, camera.device, "realsense", wall_ns=iter([t0, t1]).__next__, grab_timeout_s=0.01)
    device_us = [5_000_000, 5_066_667, 5_133_333, 1_000, 67_667]
    for i, t_us in enumerate(device_us):
        camera.send(capture, np.zeros((24, 32, 3), np.uint8), t_us, i, rs.timestamp_domain.hardware_clock)
    stamps = []
    try:
        while capture.grab():
            stamps.append(capture.capture_ns())
    finally:
        capture.release()
    assert stamps == [t0, t0 + 66_667_000, t0 + 133_333_000, t1, t1 + 66_667_000]


def test_a_realsense_opens_its_colour_stream_in_rgb8_at_15_fps_and_turns_global_time_on():
    """The first sensor with a colour stream (a D435's first is its depth module), its rgb8 stream at 15 fps:
    640x480 where it has it, else the largest; nothing at 15 fps in rgb8 is one line."""
    rs = pytest.importorskip("pyrealsense2")
    from vptwin_rt.world.realsense import RealSenseCapture, colour_stream

    def chosen(*streams, options=()):
        camera = SoftwareRealSense(rs, sensors=((("z16", 15, 64, 48),), streams), options=options)
        sensor, profile = colour_stream(rs, camera.device, "realsense")
        return sensor.get_info(rs.camera_info.name), profile.format(), profile.fps(), profile.width()

    assert chosen(("rgb8", 30, 640, 480), ("bgr8", 15, 640, 480), ("rgb8", 15, 320, 240), ("rgb8", 15, 424, 240)) \
        == ("sensor 1", rs.format.rgb8, 15, 424)
    assert chosen(("rgb8", 15, 1280, 720), ("rgb8", 15, 640, 480), ("rgb8", 15, 320, 240))[3] == 640
    with pytest.raises(VPTwinError, match=r"camera 'realsense' \(Software D435\) has no colour stream in rgb8 at "
                                          "15 fps"):
        chosen(("rgb8", 30, 640, 480), ("bgr8", 15, 640, 480))
    camera = SoftwareRealSense(rs, options=(rs.option.global_time_enabled,))
    capture = RealSenseCapture(rs, camera.device, "realsense")
    try:
        assert capture.sensor.get_option(rs.option.global_time_enabled) == 1
    finally:
        capture.release()


def test_a_realsense_source_names_its_camera_by_serial_number_or_is_one_line():
    rs = pytest.importorskip("pyrealsense2")
    from vptwin_rt.world.realsense import pick_device

    one, two = SoftwareRealSense(rs, serial="111").device, SoftwareRealSense(rs, serial="222").device
    assert pick_device(rs, [one, two], "realsense:222") is two and pick_device(rs, [one], "realsense") is one
    for devices, source, line in (
            ([], "realsense", "camera 'realsense': no RealSense camera is connected"),
            ([one, two], "realsense", "camera 'realsense': 2 RealSense cameras are connected (111, 222): name one, "
                                      "--camera realsense:SERIAL"),
            ([one], "realsense:222", "camera 'realsense:222': no RealSense camera with serial number 222 is "
                                     "connected (connected: 111)")):
        with pytest.raises(VPTwinError) as err:
            pick_device(rs, devices, source)
        assert str(err.value) == line


def test_realsense_without_the_extra_or_without_a_camera_is_one_line_and_exit_1(tmp_path):
    probe = ("import sys; sys.modules['pyrealsense2'] = None\n"
             "from vptwin_rt.cli import main; sys.exit(main(['up', '--nodes', 'camera', '--camera', 'realsense']))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert out.stderr == "vptwin up: camera 'realsense' needs the RealSense SDK: pip install 'vptwin-rt[realsense]'\n"
    broken = tmp_path / "broken" / "pyrealsense2"  # installed, but the library it links is not
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('libusb-1.0.so.0: cannot open shared object file')\n")
    out = subprocess.run([sys.executable, "-c", probe.replace("sys.modules['pyrealsense2'] = None",
                                                              f"sys.path.insert(0, {str(broken.parent)!r})")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and out.stderr == (
        "vptwin up: camera 'realsense': pyrealsense2 does not load (libusb-1.0.so.0: cannot open shared object "
        "file): install libusb (Debian, Ubuntu: apt install libusb-1.0-0)\n")
    pytest.importorskip("pyrealsense2")
    out = run_cli("up", "--nodes", "camera", "--camera", "realsense:0000", "--listen",
                  f"unixsock-stream/{tmp_path}/up.sock")
    assert out.returncode == 1 and len(out.stderr.splitlines()) == 1, out.stderr
    assert out.stderr.startswith("vptwin up: camera 'realsense:0000': no RealSense camera "), out.stderr
