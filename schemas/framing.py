"""MCAP framing as our logs use it: the magic bytes, record sizes, what damaged bytes can make `mcap` raise, and
the size guards every reader of a possibly damaged file applies before it decompresses a chunk.

Both sides of the log layer need these: the reader (`replay.mcapio.BoundedReader`) and recovery
(`recorder.recover`), so they live here, below both.

`READ_ERRORS` is the one list of exceptions that damaged bytes raise inside `mcap`; every reader of logs
catches exactly these and turns them into a `LogFormatError` naming the file and the byte offset.
"""

from __future__ import annotations

import struct

import lz4.frame
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Chunk
from mcap.writer import MCAP0_MAGIC

MCAP_MAGIC = MCAP0_MAGIC  # the library's own constant: one definition of the framing

RECORD_PREFIX = 1 + 8  # opcode, u64 length
FOOTER_RECORD_SIZE = RECORD_PREFIX + 8 + 8 + 4
MAX_CHUNK_BYTES = 256 * 2**20  # uncompressed bytes of one chunk (ours are 128 KiB; foreign writers use <= 64 MiB)
MAX_CHUNK_RATIO = 1024  # uncompressed / compressed; zstd's best case on flat frames stays well below
MIN_CHUNK_ALLOWANCE = 4 * 2**20  # small chunks may claim this much whatever their ratio (harmless to allocate)
FRAME_HEADER_PEEK = 32  # bytes of compressed data that hold any zstd / lz4 frame header

# What damaged bytes raise inside `mcap`, `zstandard`, `lz4` and `struct`: bad magic, a record past the end
# (EndOfFile), a bad CRC or UTF-8 string (ValueError), a short unpack, a corrupt zstd stream, a lz4 frame
# error (RuntimeError), and ids that point at no schema or channel (KeyError). Only ever caught around a read.
READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError, ValueError, EOFError, struct.error, zstandard.ZstdError, RuntimeError, KeyError, IndexError,
    OverflowError,
)


def describe(exc: BaseException) -> str:
    """One line saying what a read error means."""
    if isinstance(exc, EndOfFile):
        return "a record runs past the end of the file (truncated, or a damaged length field)"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def chunk_limit(compressed_size: int) -> int:
    """The most uncompressed bytes a chunk of `compressed_size` bytes may claim."""
    return min(MAX_CHUNK_BYTES, max(MIN_CHUNK_ALLOWANCE, MAX_CHUNK_RATIO * compressed_size))


def check_chunk_sizes(compression: str, compressed_size: int, uncompressed_size: int, head: bytes,
                      where: str) -> None:
    """Raise McapError unless a chunk's claimed sizes are safe to decompress (`head`: its first data bytes)."""
    limit = chunk_limit(compressed_size)
    if compression == "":
        if uncompressed_size != compressed_size:
            raise McapError(f"{where}: uncompressed chunk of {compressed_size} bytes claims {uncompressed_size}")
        return
    if compression not in ("zstd", "lz4"):
        raise McapError(f"{where}: unknown chunk compression {compression[:40]!r}")
    if uncompressed_size > limit:
        raise McapError(f"{where}: chunk claims {uncompressed_size} uncompressed bytes from {compressed_size} "
                        f"(limit {limit})")
    if compression == "zstd":
        try:
            announced = zstandard.frame_content_size(head)
        except zstandard.ZstdError as exc:
            raise McapError(f"{where}: not a zstd frame ({exc})") from exc
        if announced != -1 and announced != uncompressed_size:
            raise McapError(f"{where}: zstd frame announces {announced} bytes, chunk says {uncompressed_size}")
    else:
        try:
            announced = int(lz4.frame.get_frame_info(head).get("content_size", 0))
        except RuntimeError as exc:
            raise McapError(f"{where}: not a lz4 frame ({exc})") from exc
        if announced and announced != uncompressed_size:
            raise McapError(f"{where}: lz4 frame announces {announced} bytes, chunk says {uncompressed_size}")


def check_chunk(chunk: Chunk, where: str) -> None:
    """The checks of `check_chunk_sizes` on a chunk record already read (stream readers, recovery)."""
    check_chunk_sizes(chunk.compression, len(chunk.data), chunk.uncompressed_size,
                      chunk.data[:FRAME_HEADER_PEEK], where)
