"""scripts/seed_spread.py re-runs a committed shard's train and replay commands with another training seed, in a
folder beside the bench's: every output the seed-0 command names must be renamed, or the new seed would
overwrite (or silently reuse) the shard's own models, latents and predictions."""

from __future__ import annotations

import importlib.util
import json
import shlex
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARDS = sorted((REPO / "results" / "bench-small").glob("*/shard.json"))


def _load():
    spec = importlib.util.spec_from_file_location("seed_spread", REPO / "scripts" / "seed_spread.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _option(argv: list[str], name: str) -> str | None:
    return argv[argv.index(name) + 1] if name in argv else None


@pytest.mark.parametrize("shard", SHARDS, ids=lambda p: p.parent.name)
def test_every_output_of_a_seeded_command_is_its_own(shard):
    spread = _load()
    meta = json.loads(shard.read_text())
    (family,) = meta["families"]
    plan = spread.seed0_commands({s["id"]: s["command"] for s in meta["steps"]}, family)
    commands = [c for step in plan.values() for c in step]
    assert len(commands) == 5  # stage 1, both stage-2 models, both replays
    for command in commands:
        before, after = shlex.split(command), spread.seeded(command, family, 3)
        assert [a for a in after if a.startswith("real/")] == [b for b in before if b.startswith("real/")]
        # What a seed trains or caches: the models and the latents encoded by its own stage 1.
        outputs = ["--stage1", "--latent-cache", "--predictor"] + (["--out"] if before[1] == "train" else ["--name"])
        for name in outputs:
            old, new = _option(before, name), _option(after, name)
            if old is not None and old not in ("copy-last", "sim-seed0"):
                assert new != old and new.endswith("-s3"), (command[:60], name, old, new)
        if "--seed" in before:
            assert _option(after, "--seed") == "3"
