"""Damaged logs never give a traceback, a hang or an exit code other than 0/1, in any verb that reads logs.

Fixed seed; a recorded 20-frame, 32 px episode and its predictions log; bit flips, zeroed ranges, splices,
truncation, a scrambled header and damaged payloads behind intact framing (tests/fuzzing.py). Before the
bounded reader, about 1 in 5 of these runs ended in a ZstdError, KeyError or MemoryError traceback.
The larger run is `benchmarks/bench_fuzz.py`.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from tests import fuzzing  # noqa: E402

LIMIT_S = 300  # per run, only to catch a hang: the slowest verb takes about 2 s of CPU on an undamaged file


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    return fuzzing.make_sources(tmp_path_factory.mktemp("fuzz-src"))


def _assert_clean(report: fuzzing.FuzzReport) -> None:
    assert not report.findings, f"{report.line()}\n" + "\n\n".join(str(f) for f in report.findings[:5])


@pytest.mark.slow  # ~20-35 s of simulation: CI runs it, the fast lane does not
def test_cheap_verbs_survive_damaged_logs(sources, tmp_path):
    report = fuzzing.fuzz(sources, tmp_path, fuzzing.CHEAP_VERBS, n=240, seed=13, limit_s=LIMIT_S)
    _assert_clean(report)
    assert report.runs == 240 * len(fuzzing.CHEAP_VERBS)
    assert report.exits[("log validate", 1)] > 0  # the damage is seen, not ignored


@pytest.mark.slow
def test_heavy_verbs_survive_damaged_logs(sources, tmp_path):
    report = fuzzing.fuzz(sources, tmp_path, fuzzing.HEAVY_VERBS, n=60, seed=14, limit_s=LIMIT_S)
    _assert_clean(report)
    assert report.runs == 60 * len(fuzzing.HEAVY_VERBS)


def test_damaged_chunk_header_is_refused_at_open(sources, tmp_path):
    """A chunk claiming 2**62 uncompressed bytes is refused when the log is opened, naming the chunk."""
    import struct

    from replay import open_log
    from vptwin_rt.errors import LogFormatError

    data = bytearray(sources["episode"].read_bytes())
    with open_log(sources["episode"]) as log:
        chunk = log.summary.chunk_indexes[0]
    # Chunk record: opcode u8, length u64, start time u64, end time u64, then the uncompressed size u64.
    struct.pack_into("<Q", data, chunk.chunk_start_offset + 25, 2**62)
    damaged = tmp_path / "huge.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match=rf"huge.mcap: .*chunk at byte {chunk.chunk_start_offset}"):
        open_log(damaged)


def test_chunk_sizes_capped_before_decompressing():
    import zstandard
    from mcap.exceptions import McapError

    from replay import mcapio

    frame = zstandard.ZstdCompressor().compress(bytes(100_000))
    mcapio.check_chunk_sizes("zstd", len(frame), 100_000, frame[:32], "ok")
    with pytest.raises(McapError, match="limit"):  # absolute cap and ratio cap
        mcapio.check_chunk_sizes("zstd", len(frame), 2**62, frame[:32], "c")
    with pytest.raises(McapError, match="limit"):
        mcapio.check_chunk_sizes("zstd", 1000, mcapio.MIN_CHUNK_ALLOWANCE + mcapio.MAX_CHUNK_RATIO * 1000, b"", "c")
    with pytest.raises(McapError, match="announces"):  # the frame header is what zstd allocates from
        mcapio.check_chunk_sizes("zstd", len(frame), 50_000, frame[:32], "c")


def test_clamped_reads_stop_at_the_end_of_the_file(tmp_path):
    from replay.mcapio import Clamped

    path = tmp_path / "f"
    path.write_bytes(b"0123456789")
    with open(path, "rb") as raw:
        f = Clamped(raw)
        f.seek(4)
        assert f.read(2**62) == b"456789"  # an unclamped read asks the OS for 2**62 bytes: MemoryError
        assert f.read(5) == b""
