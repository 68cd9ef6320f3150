"""Bus latency against raw Zenoh in the same run, and loss of 11 streams x 15 Hz through the recorder (printed only).

Latency: one 128x128 rgb8 frame at a time between two sessions over a loopback endpoint, the next sent only
once the last arrived (so nothing queues). "raw": `session.put` of the frame bytes, a callback subscriber
copying them out. "bus": what the runtime does: a `BusPublisher` (RawImage protobuf, stamped attachment) to an
`Inbox` (Zenoh's own FIFO channel, received in the caller's thread) with the stamp parsed, the payload decoded
and turned into an array. A third path, raw puts into an `Inbox`, shows what the Inbox alone costs. Rounds
alternate, so the machine's load hits all paths alike. The goal is a bus/raw p50 ratio <= 1.2.

Loss: 11 image streams (the real camera and ten seeds) at 15 Hz each for --duration seconds, published with
sequence numbers and recorded by `record_from_bus` (through the crash-safe writer) into a temporary directory;
loss = sent - recorded, and the recorder's own gap count.

    .venv/bin/python benchmarks/bench_bus.py [--frames 300] [--duration 10] [--endpoint tcp/127.0.0.1:7460]
"""

from __future__ import annotations

import argparse
import statistics
import struct
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from replay.log import decode, image_array
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.record import record_from_bus
from vptwin_rt.bus.session import KEY_ROOT, Inbox, Stamp, key_for, open_session

SIZE = 128
SESSION = "bench"


def frame_bytes(i: int) -> bytes:
    rgb = np.random.default_rng(i).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)
    return m.RawImage(width=SIZE, height=SIZE, encoding="rgb8", step=SIZE * 3, data=rgb.tobytes()).SerializeToString()


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def raw_round(a: zenoh.Session, b: zenoh.Session, payloads: list[bytes]) -> list[float]:
    got = threading.Event()
    arrived: list[int] = []

    def on_sample(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        arrived.append(time.perf_counter_ns() - struct.unpack_from("<q", data)[0])
        got.set()

    key = f"{KEY_ROOT}/{SESSION}/raw"
    sub = b.declare_subscriber(key, on_sample)
    pub = a.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                              reliability=zenoh.Reliability.RELIABLE)
    _wait_matching(pub)
    for payload in payloads:
        got.clear()
        pub.put(struct.pack("<q", time.perf_counter_ns()) + payload)
        got.wait(5)
    pub.undeclare()
    sub.undeclare()
    return [ns / 1e3 for ns in arrived]


def inbox_round(a: zenoh.Session, b: zenoh.Session, payloads: list[bytes]) -> list[float]:
    """Raw puts received through an `Inbox`: its channel alone, without stamps or decoding."""
    arrived: list[float] = []
    key = f"{KEY_ROOT}/{SESSION}/inbox"
    with Inbox(b, key) as inbox:
        pub = a.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                  reliability=zenoh.Reliability.RELIABLE)
        _wait_matching(pub)
        for payload in payloads:
            pub.put(struct.pack("<q", time.perf_counter_ns()) + payload)
            sample = inbox.get(timeout=5)
            if sample is not None:
                sent = struct.unpack_from("<q", sample.payload.to_bytes())[0]
                arrived.append((time.perf_counter_ns() - sent) / 1e3)
        pub.undeclare()
    return arrived


def bus_round(a: zenoh.Session, b: zenoh.Session, payloads: list[bytes]) -> list[float]:
    arrived: list[float] = []
    with Inbox(b, key_for(SESSION, topics.CAMERA.name)) as inbox:
        pub = BusPublisher(a, SESSION, "bench")
        _wait_matching(pub.publisher(topics.CAMERA.name, topics.CAMERA.schema_name))
        for payload in payloads:
            pub.put(topics.CAMERA.name, topics.CAMERA.schema_name, time.perf_counter_ns(), payload)
            sample = inbox.get(timeout=5)
            if sample is None:
                continue
            stamp = Stamp.from_sample(sample)
            image_array(decode(topics.CAMERA.schema_name, sample.payload.to_bytes(), topics.CAMERA.name),
                        topics.CAMERA.name)
            arrived.append((time.perf_counter_ns() - stamp.t_ns) / 1e3)
        pub.close()
    return arrived


def _wait_matching(pub: zenoh.Publisher, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.002)


def latency(endpoint: str, frames: int, rounds: int = 4) -> None:
    payloads = [frame_bytes(i) for i in range(16)]
    sequence = [payloads[i % len(payloads)] for i in range(frames // rounds)]
    raw: list[float] = []
    inbox: list[float] = []
    bus: list[float] = []
    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        time.sleep(0.5)  # let the link come up before the first timed sample
        for _ in range(rounds):
            raw += raw_round(a, b, sequence)
            inbox += inbox_round(a, b, sequence)
            bus += bus_round(a, b, sequence)
    print(f"latency, {SIZE}x{SIZE} rgb8 frame ({len(payloads[0])} B), {endpoint}, {len(raw)} + {len(bus)} samples:")
    print(f"  raw zenoh  p50 {pct(raw, 50):8.1f} us   p99 {pct(raw, 99):8.1f} us")
    print(f"  raw + inbox p50 {pct(inbox, 50):7.1f} us   p99 {pct(inbox, 99):8.1f} us   (the Inbox alone)")
    print(f"  vptwin bus p50 {pct(bus, 50):8.1f} us   p99 {pct(bus, 99):8.1f} us")
    print(f"  ratio bus/raw: p50 {pct(bus, 50) / pct(raw, 50):.2f}x  p99 {pct(bus, 99) / pct(raw, 99):.2f}x"
          f"  (goal <= 1.2x; mean {statistics.mean(bus) / statistics.mean(raw):.2f}x)")


def loss(endpoint: str, duration_s: float, streams: int = 11, rate_hz: float = topics.FPS) -> None:
    names = [topics.CAMERA.name, *(topics.seed_camera(k).name for k in range(streams - 1))]
    payload = frame_bytes(0)
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp, open_session(listen=[endpoint]) as a, \
            open_session(connect=[endpoint]) as b:
        rec = threading.Thread(target=lambda: result.update(r=record_from_bus(
            b, SESSION, Path(tmp), episodes=1, idle_timeout_s=30)))
        rec.start()
        pub = BusPublisher(a, SESSION, "bench")
        pub.wait_for_subscriber(10)
        meta = EpisodeMeta("bench-loss", "grasp_cup").to_proto().SerializeToString()
        pub.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, 0, meta, "start")
        ticks = int(duration_s * rate_hz)
        start, late = time.monotonic(), 0
        for i in range(ticks):
            delay = start + i / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing the publisher at 15 Hz, not waiting for anything
            else:
                late += 1
            for name in names:
                pub.put(name, topics.CAMERA.schema_name, 1_000_000_000 + round(i * 1e9 / rate_hz), payload)
        pub.put(topics.EPISODE_META.name, topics.EPISODE_META.schema_name, 0, meta, "end")
        rec.join(timeout=120)
        pub.close()
    recording = result["r"]
    sent = ticks * len(names)
    print(f"loss, {len(names)} streams x {rate_hz:g} Hz for {duration_s:g} s ({SIZE}x{SIZE} frames), {endpoint}:")
    print(f"  sent {sent}, recorded {recording.messages}, lost {sent - recording.messages}, "
          f"gaps {len(recording.gaps)}, publisher ticks late {late}/{ticks}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=400, help="latency samples per path")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of the 11 x 15 Hz run (the issue: 60)")
    p.add_argument("--endpoint", default="tcp/127.0.0.1:7460",
                   help="loopback endpoint (tcp/... or unixsock-stream/...)")
    args = p.parse_args()
    latency(args.endpoint, args.frames)
    loss(args.endpoint, args.duration)


if __name__ == "__main__":
    main()
