"""Damaged copies of a log and a harness that feeds them to `vptwin` verbs in-process.

Shared by tests/test_fuzz_logs.py (a few hundred mutations) and benchmarks/bench_fuzz.py (a larger run).
A run passes when the verb returns 0 or 1 within its time limit; any exception escaping `cli.main` (a
traceback for a user), any other exit code, or a hang is a finding.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import signal
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MUTATIONS: tuple[str, ...] = ("bitflip", "zero", "splice", "truncate", "header", "payload")


def _damage_payloads(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """The same log rewritten with intact framing and CRCs but a few damaged message payloads, so that the
    decoding and checking past the reader are exercised too (byte damage mostly stops at a CRC)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    total = summary.statistics.message_count
    victims = {int(i) for i in rng.integers(0, total, int(rng.integers(1, 4)))}
    out = io.BytesIO()
    writer = Writer(out, compression=CompressionType.ZSTD)
    header = reader.get_header()
    writer.start(header.profile, header.library)
    schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
    channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                dict(c.metadata)) for cid, c in summary.channels.items()}
    notes = []
    for i, (_, channel, message) in enumerate(reader.iter_messages(log_time_order=False)):
        payload = bytearray(message.data)
        if i in victims and payload:
            how = int(rng.integers(0, 3))
            if how == 0:  # bit flips
                for off in rng.integers(0, len(payload), 4):
                    payload[off] ^= 1 << int(rng.integers(0, 8))
            elif how == 1:  # cut short
                payload = payload[: int(rng.integers(0, len(payload)))]
            else:  # random bytes
                payload = bytearray(rng.integers(0, 256, len(payload), dtype=np.uint8).tobytes())
            notes.append(f"{channel.topic} #{message.sequence} ({('flipped', 'cut', 'random')[how]})")
        writer.add_message(channel_ids[message.channel_id], message.log_time, bytes(payload), message.publish_time,
                           message.sequence)
    for record in reader.iter_metadata():
        writer.add_metadata(record.name, dict(record.metadata))
    for att in reader.iter_attachments():
        writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
    writer.finish()
    return out.getvalue(), "damaged payloads: " + ", ".join(notes)


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """One damaged copy of `data` and a note saying what was done (offsets in bytes)."""
    buf = bytearray(data)
    n = len(buf)
    if kind == "payload":
        return _damage_payloads(data, rng)
    if kind == "bitflip":
        offsets = rng.integers(0, n, int(rng.integers(1, 9)))
        for off in offsets:
            buf[off] ^= 1 << int(rng.integers(0, 8))
        return bytes(buf), f"bit flips at {sorted(int(o) for o in offsets)}"
    if kind == "zero":
        start = int(rng.integers(0, n))
        length = int(rng.integers(1, 4096))
        buf[start:start + length] = bytes(len(buf[start:start + length]))
        return bytes(buf), f"zeroed [{start}, {start + length})"
    if kind == "splice":  # a range of the file copied over another place
        src, dst = (int(x) for x in rng.integers(0, n, 2))
        length = int(rng.integers(8, 8192))
        piece = data[src:src + length]
        buf[dst:dst + len(piece)] = piece
        return bytes(buf[:n]), f"spliced [{src}, {src + length}) over {dst}"
    if kind == "truncate":
        cut = int(rng.integers(0, n))
        return bytes(buf[:cut]), f"truncated to {cut} bytes"
    if kind == "header":  # the first records (magic, header, early schemas) scrambled
        span = min(n, int(rng.integers(8, 512)))
        buf[:span] = rng.integers(0, 256, span, dtype=np.uint8).tobytes()
        return bytes(buf), f"scrambled the first {span} bytes"
    raise ValueError(kind)


class Hang(BaseException):
    """Raised by the alarm; a BaseException so that no `except Exception` in the code under test eats it."""


@dataclass
class Finding:
    argv: list[str]
    note: str
    what: str  # "traceback", "hang", "exit code N"
    detail: str

    def __str__(self) -> str:
        return f"{' '.join(self.argv)} [{self.note}]: {self.what}\n{self.detail}"


def warm_imports() -> None:
    """Import what the verbs import lazily, so that a run's time limit never cuts a first import of torch short
    (which would leave it half-initialised for every later run)."""
    import mujoco  # noqa: F401
    import rerun  # noqa: F401
    import torch  # noqa: F401
    import torchmetrics.image.fid  # noqa: F401

    import evaluator.eval  # noqa: F401
    import vptwin_rt.predictor.training  # noqa: F401
    import vptwin_rt.twin.bank  # noqa: F401
    from vptwin_rt.cli import _load_verbs

    _load_verbs()


def run_verb(argv: list[str], limit_s: int) -> tuple[int | None, str, str]:
    """(exit code or None, what went wrong or '', captured stderr) of `vptwin ARGV` called in-process."""
    from vptwin_rt.cli import main

    def on_alarm(signum, frame):
        raise Hang()

    err = io.StringIO()
    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(limit_s)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            rc = main(argv)
    except Hang:
        return None, "hang", err.getvalue()
    except SystemExit as exc:  # argparse
        return exc.code if isinstance(exc.code, int) else 2, "", err.getvalue()
    except BaseException:  # noqa: BLE001 - the finding is the traceback itself
        return None, "traceback", traceback.format_exc()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    return rc, "", err.getvalue()


def check(argv: list[str], note: str, limit_s: int) -> tuple[int | None, Finding | None]:
    """(exit code, finding or None) of one run."""
    rc, what, detail = run_verb(argv, limit_s)
    if what:
        return rc, Finding(argv, note, what, detail)
    if rc not in (0, 1):
        return rc, Finding(argv, note, f"exit code {rc}", detail)
    if rc == 1 and not detail.strip():
        return rc, Finding(argv, note, "exit 1 without a message", detail)
    return rc, None


@dataclass
class FuzzReport:
    runs: int = 0
    findings: list[Finding] = field(default_factory=list)
    exits: Counter = field(default_factory=Counter)  # (verb, exit code) -> runs

    def line(self) -> str:
        per_verb = ", ".join(f"{verb} {n0}/{n1}" for verb, (n0, n1) in self.per_verb().items())
        return (f"{self.runs} runs, {len(self.findings)} findings "
                f"({sum(f.what == 'traceback' for f in self.findings)} tracebacks, "
                f"{sum(f.what == 'hang' for f in self.findings)} hangs); exit 0/1 per verb: {per_verb}")

    def per_verb(self) -> dict[str, tuple[int, int]]:
        verbs = sorted({verb for verb, _ in self.exits})
        return {v: (self.exits[(v, 0)], self.exits[(v, 1)]) for v in verbs}


# Each verb that reads logs, with the least work that still reads the damaged file: (name, argv maker).
# The maker gets the damaged file and a scratch folder.
VerbArgs = Callable[[Path, Path], list[str]]
CHEAP_VERBS: dict[str, VerbArgs] = {
    "log info": lambda f, d: ["log", "info", str(f)],
    "log validate": lambda f, d: ["log", "validate", str(f)],
    "log recover": lambda f, d: ["log", "recover", str(f), str(d / "recovered.mcap"), "--overwrite"],
    "index": lambda f, d: ["index", str(f), "--db", str(d / "index.duckdb")],
}
HEAVY_VERBS: dict[str, VerbArgs] = {
    "replay": lambda f, d: ["replay", str(f), "--predictor", "copy-last", "--name", "fz", "--out", str(d / "pred"),
                            "--overwrite", "--json"],
    "view": lambda f, d: ["view", str(f), "--save", str(d / "view.rrd")],
    "eval": lambda f, d: ["eval", str(f), "--db", str(d / "eval.duckdb"), "--no-fid-fvd", "--skip-unavailable",
                          "--size", "0", "--force", "--json", "--weights-dir", str(d / "no-weights")],
    "train": lambda f, d: ["train", "--stage", "1", "--family", "grasp_cup", "--logs", str(f), "--out",
                           str(d / "model"), "--steps", "1", "--split", "any", "--quiet", "--json"],
    "rollouts": lambda f, d: ["rollouts", str(f), "--setting", "measured-catalog", "--seeds", "1", "--workers", "1",
                              "--overwrite", "--json"],
}


# `eval` reads prediction logs; every other verb is given the damaged episode itself.
PREDICTION_VERBS: tuple[str, ...] = ("eval",)


def make_sources(folder: Path) -> dict[str, Path]:
    """The undamaged inputs: a recorded 20-frame, 32 px episode and its copy-last predictions log."""
    from vptwin_rt.cli import main
    from vptwin_rt.twin.demo_logs import record_still

    warm_imports()
    folder.mkdir(parents=True, exist_ok=True)
    episode = record_still(folder / "ep.mcap", "grasp_cup", "center", size=32, frames=20, split="train")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["replay", str(episode), "--predictor", "copy-last", "--name", "fz", "--out", str(folder / "pred"),
                   "--json"])
    predictions = sorted((folder / "pred").glob("*.mcap"))
    assert rc == 0 and len(predictions) == 1, (rc, predictions)
    return {"episode": episode, "predictions": predictions[0]}


def fuzz(sources: dict[str, Path], work: Path, verbs: dict[str, VerbArgs], n: int, seed: int, limit_s: int,
         name: str = "damaged.mcap") -> FuzzReport:
    """Run `n` mutations of the sources through every verb of `verbs`."""
    rng = np.random.default_rng(seed)
    data = {kind: path.read_bytes() for kind, path in sources.items()}
    report = FuzzReport()
    for i in range(n):
        kind = MUTATIONS[i % len(MUTATIONS)]
        damaged_of = {source: mutate(blob, kind, rng) for source, blob in data.items()}
        for verb_name, make in verbs.items():
            damaged, note = damaged_of["predictions" if verb_name in PREDICTION_VERBS else "episode"]
            scratch = work / f"run{i}-{verb_name.replace(' ', '-')}"
            scratch.mkdir(parents=True)
            target = scratch / name
            target.write_bytes(damaged)
            rc, finding = check(make(target, scratch), f"mutation {i}: {note}", limit_s)
            report.runs += 1
            report.exits[(verb_name, rc)] += 1
            if finding is not None:
                report.findings.append(finding)
            shutil.rmtree(scratch, ignore_errors=True)
    return report
