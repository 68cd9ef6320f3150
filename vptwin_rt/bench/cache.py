"""When a bench step is done: content keys and the stamps that record them.

A step's key is `files.content_key` (the same helper `vptwin replay` keys its prediction logs with) over the
step's parameters and the content hashes of its inputs (files' sha256, or the keys of the steps it depends
on). A finished step writes a stamp, `<out>/.bench/<step id>.json`, atomically: its key, its outputs with
their sha256, its wall seconds and the command that ran. A step is done when its stamp's key equals the key
computed now and every output still hashes as recorded. Steps that work per episode keep one key and one
set of outputs per item in the stamp, so a changed episode redoes only its own item. Before such a step runs
its command it writes `<step id>.pending.json` (the items it is about to make, with their keys, and the
time): when the run is cut short, the next one takes every item whose outputs were all written after that
time under the same key as done, instead of making the whole step again (the writers are atomic: a file
under its final name is complete). A training step writes the same record (its one item: the step's key), so
that a run cut short goes on from its last checkpoint when the next run has the same key.

Hashing every log on every run would cost minutes at the larger scales, so sha256s are remembered per file
by (size, mtime, inode) in `<out>/.bench/hashes.json`; a file whose stat changed is hashed again (touching a
file without changing its bytes therefore changes no key).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from vptwin_rt.files import atomic_write_text, content_key, file_sha256
from vptwin_rt.provenance import code_version

STAMP_DIR = ".bench"  # under the bench's --out
HASH_FILE = "hashes.json"


@dataclass
class Item:
    """One episode's share of a per-episode step: its key and the files it wrote (relative path -> sha256)."""

    key: str
    outputs: dict[str, str] = field(default_factory=dict)


@dataclass
class Stamp:
    step: str
    key: str
    outputs: dict[str, str] = field(default_factory=dict)  # relative path -> sha256
    items: dict[str, Item] = field(default_factory=dict)  # item id -> Item (per-episode steps)
    seconds: float = 0.0
    command: str = ""
    # With --jobs: the step's share of the run's wall time (each interval split equally among the steps that
    # ran in it), so a report can add up the time the run took; None when it ran alone (share = seconds).
    share: float | None = None
    # The code that made the outputs (`provenance.code_version`; a per-episode step whose episodes came from
    # several runs lists each version, comma-separated); "" in stamps from before it was recorded.
    code: str = ""

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Stamp:
        data = json.loads(text)
        data["items"] = {k: Item(**v) for k, v in data.get("items", {}).items()}
        return cls(**data)


class Cache:
    """Stamps and remembered file hashes of one bench output folder."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.dir = self.root / STAMP_DIR
        self._hashes: dict[str, list] = {}
        path = self.dir / HASH_FILE
        if path.is_file():
            try:
                self._hashes = json.loads(path.read_text())
            except (json.JSONDecodeError, OSError):
                self._hashes = {}  # a damaged memo only costs hashing again

    # -- file content -------------------------------------------------------------------------------------
    def rel(self, path: Path) -> str:
        path = Path(path).resolve()
        try:
            return str(path.relative_to(self.root.resolve()))
        except ValueError:
            return str(path)

    def sha256(self, path: Path) -> str | None:
        """The file's sha256 (None when it is missing), from the memo when its stat did not change."""
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return None
        sig = [st.st_size, st.st_mtime_ns, st.st_ino]
        name = self.rel(path)
        known = self._hashes.get(name)
        if known and known[:3] == sig:
            return known[3]
        digest = file_sha256(path)
        self._hashes[name] = [*sig, digest]
        return digest

    def hashes(self, paths) -> dict[str, str]:
        """{relative path: sha256} of existing files (missing ones are left out)."""
        out = {}
        for p in paths:
            digest = self.sha256(p)
            if digest is not None:
                out[self.rel(p)] = digest
        return out

    def still_there(self, outputs: dict[str, str]) -> bool:
        """Every recorded output exists and hashes as recorded."""
        return all(self.sha256(self.root / name if not os.path.isabs(name) else Path(name)) == digest
                   for name, digest in outputs.items())

    def save_hashes(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.dir / HASH_FILE, json.dumps(self._hashes, sort_keys=True))

    # -- stamps -------------------------------------------------------------------------------------------
    def stamp_path(self, step_id: str) -> Path:
        return self.dir / f"{step_id.replace('/', '__')}.json"

    def read(self, step_id: str) -> Stamp | None:
        path = self.stamp_path(step_id)
        if not path.is_file():
            return None
        try:
            return Stamp.from_json(path.read_text())
        except (json.JSONDecodeError, TypeError, KeyError, OSError):
            return None  # a damaged stamp: the step is not done

    def write(self, stamp: Stamp) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.stamp_path(stamp.step), stamp.to_json())
        self.save_hashes()

    def done(self, step_id: str, key: str) -> Stamp | None:
        """The stamp when the step with `key` is done (see module doc), else None."""
        stamp = self.read(step_id)
        if stamp is None or stamp.key != key or not self.still_there(stamp.outputs):
            return None
        if not all(self.still_there(item.outputs) for item in stamp.items.values()):
            return None
        return stamp

    def stale_items(self, step_id: str, keys: dict[str, str]) -> list[str]:
        """Items (in the order of `keys`) whose recorded key differs or whose outputs changed."""
        stamp = self.read(step_id)
        old = stamp.items if stamp is not None else {}
        return [i for i, key in keys.items()
                if i not in old or old[i].key != key or not self.still_there(old[i].outputs)]

    # -- an interrupted per-episode step -------------------------------------------------------------------
    def pending_path(self, step_id: str) -> Path:
        return self.dir / f"{step_id.replace('/', '__')}.pending.json"

    def write_pending(self, step_id: str, keys: dict[str, str]) -> None:
        """Record that the items `keys` (item id -> key) are being made from now on."""
        self.dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.pending_path(step_id), json.dumps({"started_ns": time.time_ns(), "items": keys,
                                                                 "code": code_version()}))

    def read_pending(self, step_id: str) -> dict:
        """The step's pending record: started_ns, items (id -> key), code; {} without one (or a damaged one)."""
        try:
            record = json.loads(self.pending_path(step_id).read_text())
            return record if isinstance(record, dict) and isinstance(record.get("items"), dict) else {}
        except (OSError, ValueError):
            return {}

    def clear_pending(self, step_id: str) -> None:
        self.pending_path(step_id).unlink(missing_ok=True)

    def recover_pending(self, step_id: str, keys: dict[str, str], outputs: dict[str, list[Path]]) -> dict[str, Item]:
        """The items of `keys` that an interrupted run finished: pending under the same key, with every one of
        their `outputs` written after that run started."""
        pending = self.read_pending(step_id)
        try:
            started, pending_keys = int(pending["started_ns"]), pending["items"]
        except (KeyError, TypeError, ValueError):
            return {}  # no record (or a damaged one): nothing to take over
        done = {}
        for item, key in keys.items():
            paths = outputs.get(item) or []
            if pending_keys.get(item) != key or not paths:
                continue
            try:
                if all(os.stat(p).st_mtime_ns >= started for p in paths):
                    done[item] = Item(key, self.hashes(paths))
            except FileNotFoundError:
                continue
        return done


def step_key(params: dict, inputs: dict[str, str]) -> str:
    """A step's key: its parameters and the content hashes (or step keys) of what it reads."""
    return content_key({"params": params, "inputs": inputs})
