"""The bounded reader's own `iter_messages` and `iter_payloads` (replay/mcapio.py, the reader's speed) yield
what mcap's `SeekingReader.iter_messages` yields over the same open file, record for record and in the same
order, or fail with the same error: on intact logs (chunks in order, chunks that overlap in time, zstd, lz4 and
uncompressed chunks) and on damaged copies of them."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import SeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from recorder import EpisodeWriter
from replay.mcapio import READ_ERRORS, BoundedReader
from schemas.records import EpisodeMeta, SeedParams
from tests.fuzzing import MUTATIONS, mutate

T0, DT = 1_000_000_000, 66_666_667
QUERIES = (
    {},
    {"topics": ["/camera/third_view/image"]},
    {"topics": "/robot/action"},
    {"topics": ["/camera/third_view/image", "/sim/seed/1/image", "/robot/action"], "starting_at": T0 + 7 * DT},
    {"topics": ["/sim/seed/0/image"], "starting_at": T0 + 3 * DT, "ending_before": T0 + 20 * DT},
    {"topics": ["/world/object_poses"], "ending_before": T0 + 30 * DT},
    {"topics": ["/no/such/topic"]},
)


def _frame(i: int) -> np.ndarray:
    return np.random.default_rng(i).integers(0, 256, (12, 16, 3), dtype=np.uint8)


def _episode(path, n=40):
    with EpisodeWriter(path, EpisodeMeta(path.stem, "grasp_cup"), chunk_size=4096) as w:
        for i in range(n):
            t = T0 + i * DT
            w.add_step(t, frame=_frame(i), action=np.full(14, i * 0.01), joint_state=np.full(14, i * 0.02),
                       object_poses=(["cup"], np.full((1, 3), float(i)), np.array([[1.0, 0.0, 0.0, 0.0]])))
    return path


def _bank(path, n=30, seeds=3):
    """Each seed written from the first frame's time again, after the camera: chunks overlap in time."""
    with EpisodeWriter(path, EpisodeMeta(path.stem, "grasp_cup"), chunk_size=4096) as w:
        for i in range(n):
            w.add_step(T0 + i * DT, frame=_frame(i), action=np.zeros(14))
        for k in range(seeds):
            for i in range(n):
                w.add_seed_frame(k, T0 + i * DT, _frame(1000 * k + i), SeedParams(seed=k) if i == 0 else None)
    return path


def _recompressed(src, dst, compression):
    reader = make_reader(io.BytesIO(src.read_bytes()))
    summary, header, out = reader.get_summary(), reader.get_header(), io.BytesIO()
    writer = Writer(out, compression=compression, chunk_size=3000)
    writer.start(header.profile, header.library)
    schemas = {k: writer.register_schema(s.name, s.encoding, s.data) for k, s in summary.schemas.items()}
    channels = {k: writer.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0), dict(c.metadata))
                for k, c in summary.channels.items()}
    for _, _, msg in reader.iter_messages(log_time_order=False):
        writer.add_message(channels[msg.channel_id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
    for record in reader.iter_metadata():
        writer.add_metadata(record.name, dict(record.metadata))
    writer.finish()
    dst.write_bytes(out.getvalue())
    return dst


def _run(reader, method, query, payloads=False):
    """What an iteration yields (with `payloads`, the fields `iter_payloads` yields), or the error it ends in."""
    out = []
    try:
        if payloads:
            for schema, channel, log_time, sequence, payload in reader.iter_payloads(**query):
                out.append((schema.id if schema else None, channel.id, log_time, sequence, bytes(payload)))
        else:
            for schema, channel, msg in method(reader, **query):
                out.append((schema.id if schema else None, channel.id, msg.channel_id, msg.log_time, msg.publish_time,
                            msg.sequence, bytes(msg.data)))
    except READ_ERRORS as exc:
        out.append(("error", type(exc).__name__, str(exc)))
    return out


def _fields(records):
    """`_run`'s records as `iter_payloads` gives them."""
    return [r if r[0] == "error" else (r[0], r[1], r[3], r[5], r[6]) for r in records]


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    d = tmp_path_factory.mktemp("reader")
    plain, bank = _episode(d / "plain.mcap"), _bank(d / "bank.mcap")
    return [plain, bank, _recompressed(bank, d / "bank_lz4.mcap", CompressionType.LZ4),
            _recompressed(plain, d / "plain_none.mcap", CompressionType.NONE)]


def test_fast_iteration_is_mcaps_on_intact_and_damaged_logs(sources, tmp_path):
    rng = np.random.default_rng(38)
    compared = 0
    for src in sources:
        data = src.read_bytes()
        for blob, note in [(data, "intact"), *(mutate(data, MUTATIONS[i % len(MUTATIONS)], rng) for i in range(30))]:
            path = tmp_path / "log.mcap"
            path.write_bytes(blob)
            with open(path, "rb") as f:
                try:
                    reader = BoundedReader(f)
                except (*READ_ERRORS, OSError):
                    continue  # refused at open: no iteration to compare
                for query in QUERIES:
                    ours, theirs = _run(reader, BoundedReader.iter_messages, query), _run(
                        reader, SeekingReader.iter_messages, query)
                    assert ours == theirs, f"{src.name} ({note}), {query}"
                    assert ours or note != "intact" or query, f"{src.name}: nothing read"
                    assert _run(reader, None, query, payloads=True) == _fields(theirs), f"{src.name} ({note}), {query}"
                    compared += 1
    assert compared > 200
