"""The committed trial protocol of the critic experiment (`protocol.json` beside this file).

Each planning family has a val and a test list of trials; a trial is a proxy-real world seed and a layout
(placement, variant). Val and test use different seeds (10000 + i and 20000 + i) and different (placement,
variant) schedules (two shuffles of every combination, drawn with different seeds, repeated until 30 trials),
so a threshold chosen on val meets other scenes on test. `python -m vptwin_rt.critic.protocol` writes the file
again; `tests/test_critic_experiment.py` checks the committed file equals what this code writes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from schemas.records import PLANNING_FAMILIES
from vptwin_rt.errors import VPTwinError
from vptwin_rt.world.families import get_family

SPLITS = ("val", "test")
TRIALS_PER_SPLIT = 30
CANDIDATES = 4  # candidate whole plans per trial
_SEED_BASE = {"val": 10_000, "test": 20_000}
_SHUFFLE_SEED = {"val": 0xC417, "test": 0x7E57}
PROTOCOL_FILE = "protocol.json"


@dataclass(frozen=True)
class Trial:
    family: str
    split: str
    index: int
    seed: int  # the proxy-real world's reset seed (hidden physics, placement error) and the proposal noise's
    placement: str
    variant: str

    @property
    def trial_id(self) -> str:
        return f"critic-{self.family}-{self.split}-{self.index:03d}"


def _schedule(family: str, split: str, n: int) -> list[tuple[str, str]]:
    fam = get_family(family)
    combos = [(p, v) for v in fam.variants for p in fam.placements]
    rng = np.random.default_rng(_SHUFFLE_SEED[split])
    out: list[tuple[str, str]] = []
    while len(out) < n:
        out += [combos[i] for i in rng.permutation(len(combos))]
    return out[:n]


def build(trials: int = TRIALS_PER_SPLIT) -> dict:
    """The protocol document: every planning family's val and test trials."""
    doc: dict = {"version": 1, "candidates": CANDIDATES, "families": {}}
    for family in PLANNING_FAMILIES:
        doc["families"][family] = {
            split: [asdict(Trial(family, split, i, _SEED_BASE[split] + i, p, v))
                    for i, (p, v) in enumerate(_schedule(family, split, trials))]
            for split in SPLITS}
    return doc


def load(path: Path | None = None) -> dict:
    """The committed protocol (or the one at `path`)."""
    text = Path(path).read_text() if path else resources.files("vptwin_rt.critic").joinpath(PROTOCOL_FILE).read_text()
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise VPTwinError(f"{path or PROTOCOL_FILE}: not a protocol file ({exc})") from None


def trials(family: str, split: str, limit: int | None = None, protocol: dict | None = None) -> list[Trial]:
    """The protocol's trials of `family` and `split` (the first `limit` of them)."""
    if split not in SPLITS:
        raise VPTwinError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
    doc = protocol or load()
    if family not in doc["families"]:
        raise VPTwinError(f"the critic protocol has no trials of {family!r}; it covers "
                          f"{', '.join(doc['families'])}")
    rows = doc["families"][family][split]
    if limit is not None:
        if limit < 1:
            raise VPTwinError(f"--trials must be at least 1, got {limit}")
        rows = rows[:limit]
    return [Trial(**r) for r in rows]


if __name__ == "__main__":
    target = Path(__file__).with_name(PROTOCOL_FILE)
    target.write_text(json.dumps(build(), indent=1) + "\n")
    print(f"wrote {target}")
