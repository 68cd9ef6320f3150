"""Recordings that can be made again: one short episode of every family, recorded by the CLI in a fresh process
(so the numerics pin of `vptwin_rt/__init__.py` applies), must be the committed bytes.

A changed world, demonstration script, renderer, writer or library version moves a hash: if the change is
meant, the bench's recordings change with it (re-record its shards, results/bench-small/README.md) and the new
hashes below come from the failure message. Measured 2026-12-24 on an AVX-512 machine with the pin (an AVX-512
machine without it records other bytes; docs/world.md "Recordings that can be made again")."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from tests.conftest import run_cli

# `vptwin record --family all --episodes 1 --size 32 --seed 0`
EXPECTED = {
    "grasp_cup-center-green-0-0000.mcap": "0b505f20d09da531d07236c0918de749a78a6703594f2b36b670635c7b736749",
    "open_close_drawer-center-default-0-0000.mcap": "361b4660c68c527e62d5c0e9d93c0142ad256c8fedc5de1ed8f25050b0ef3d10",
    "pickup_cup_cloth-left-white-0-0000.mcap": "9da1318c6163e75db38e5afd1ed159fc99355909218d7d90935d777cb9fe1cb2",
    "place_cube_drawer-left-red-0-0000.mcap": "ec376030d6417522fe81a48912fba3b742d631a50077dcb7497423300a8c2efe",
    "remove_cloth-left-white-0-0000.mcap": "27cdaeb2e00553d71d6da37e5a57e95eb22a39f77b0cadc72b73524e8a20aecb",
    "wipe_table-center-blue-0-0000.mcap": "1d8b133f6b688c0952a4231bed59537dc1feee81d012755784157ebac199a34f",
}


@pytest.mark.slow  # six recordings, ~30 s: CI runs it, the fast lane does not
def test_every_family_records_the_committed_bytes(tmp_path: Path) -> None:
    result = run_cli("record", "--family", "all", "--episodes", "1", "--size", "32", "--seed", "0", "--out", tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    got = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(tmp_path.glob("*.mcap"))}
    assert got == EXPECTED, "recorded bytes changed; the new hashes:\n" + "\n".join(
        f'    "{name}": "{sha}",' for name, sha in got.items())
