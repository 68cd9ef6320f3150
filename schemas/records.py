"""Plain-data records the library passes around (the protobuf messages are their wire form)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from schemas import messages as m
from schemas.errors import SchemaError, VPTwinError

FAMILIES: tuple[str, ...] = (
    "wipe_table", "grasp_cup", "pickup_cup_cloth", "remove_cloth", "open_close_drawer", "place_cube_drawer",
)
SETTINGS: tuple[str, ...] = ("measured-catalog", "vlm-authored")
PLANNING_FAMILIES: tuple[str, ...] = ("grasp_cup", "open_close_drawer")  # the paper's real-robot critic tasks
SPLITS: tuple[str, ...] = ("train", "val", "test", "")
OUTCOMES: tuple[str, ...] = ("success", "failure", "")

METADATA_RECORD = "vptwin.episode"  # name of the MCAP metadata record mirroring EpisodeMeta (written at close)
START_METADATA_RECORD = "vptwin.episode.start"  # the same, as known when recording started (for recovery)
FAILED_SEEDS_KEY = "bank.failed_seeds"  # a rollout bank's provenance: seeds whose rollout fails the success check


@dataclass
class EpisodeMeta:
    """What an episode log is: required for every VPTwin log (validated by `vptwin log validate`)."""

    episode_id: str
    family: str
    variant: str = ""
    placement: str = ""
    split: str = ""
    setting: str = ""  # "" for real episodes; measured-catalog / vlm-authored for twin-derived logs
    outcome: str = ""  # success / failure; "" while unknown
    failure_mode: str = ""
    fps: float = 15.0
    width: int = 0
    height: int = 0
    seed: int = 0
    source_episode: str = ""  # for derived logs (rollouts, failures, predictions): the episode they come from
    provenance: dict[str, str] = field(default_factory=dict)

    def problems(self) -> list[str]:
        """What is wrong with this metadata, as readable phrases (empty when valid)."""
        found = []
        if not self.episode_id:
            found.append("episode_id is empty")
        if self.family not in FAMILIES:
            found.append(f"family {self.family!r} is not one of {', '.join(FAMILIES)}")
        if self.setting and self.setting not in SETTINGS:
            found.append(f"setting {self.setting!r} is not one of {', '.join(SETTINGS)}")
        if self.split not in SPLITS:
            found.append(f"split {self.split!r} is not one of train, val, test")
        if self.outcome not in OUTCOMES:
            found.append(f"outcome {self.outcome!r} is not success or failure")
        if not self.fps > 0:
            found.append(f"fps {self.fps} is not positive")
        return found

    # MCAP metadata records hold str -> str only.
    def to_strings(self) -> dict[str, str]:
        out = {}
        for key, value in asdict(self).items():
            out[key] = json.dumps(value, sort_keys=True) if isinstance(value, dict) else str(value)
        return out

    @classmethod
    def from_strings(cls, record: dict[str, str]) -> EpisodeMeta:
        """Parse a metadata record; SchemaError (one line, the field named) when it is malformed."""
        kwargs = {}
        for f in fields(cls):
            if f.name not in record:
                continue
            raw = record[f.name]
            try:
                if f.name == "provenance":
                    parsed = json.loads(raw)
                    if not isinstance(parsed, dict):
                        raise ValueError("not a JSON object")
                    kwargs[f.name] = {str(k): str(v) for k, v in parsed.items()}
                elif f.name in ("width", "height", "seed"):
                    kwargs[f.name] = int(raw)
                elif f.name == "fps":
                    kwargs[f.name] = float(raw)
                else:
                    kwargs[f.name] = raw
            except ValueError as exc:
                raise SchemaError(f"metadata field {f.name} = {raw[:60]!r} is malformed ({exc})") from exc
        missing = [f.name for f in fields(cls) if f.name in ("episode_id", "family") and f.name not in kwargs]
        if missing:
            raise SchemaError(f"metadata lacks {', '.join(missing)}")
        return cls(**kwargs)

    def to_proto(self, t_ns: int = 0) -> m.EpisodeMetaMsg:
        values = asdict(self)
        return m.EpisodeMetaMsg(timestamp=m.timestamp(t_ns), **values)

    @classmethod
    def from_proto(cls, msg: m.EpisodeMetaMsg) -> EpisodeMeta:
        kwargs = {f.name: getattr(msg, f.name) for f in fields(cls) if f.name != "provenance"}
        return cls(provenance=dict(msg.provenance), **kwargs)


@dataclass
class SeedParams:
    """What simulation rollout seed k was sampled with (carried by its channel)."""

    seed: int
    setting: str = ""
    physics: dict[str, float | str] = field(default_factory=dict)
    perturbation_axis: str = ""  # "", "+x", "-x", "+y", "-y"
    perturbation_mm: float = 0.0
    twin_usd: str = ""  # sha256 of the authored USD the rollout ran in

    def to_proto(self, t_ns: int = 0) -> m.SeedRollout:
        return m.SeedRollout(
            timestamp=m.timestamp(t_ns), seed=self.seed, setting=self.setting,
            physics={k: json.dumps(v) for k, v in self.physics.items()},
            perturbation_axis=self.perturbation_axis, perturbation_mm=self.perturbation_mm, twin_usd=self.twin_usd,
        )

    @classmethod
    def from_proto(cls, msg: m.SeedRollout) -> SeedParams:
        return cls(seed=msg.seed, setting=msg.setting, physics={k: json.loads(v) for k, v in msg.physics.items()},
                   perturbation_axis=msg.perturbation_axis, perturbation_mm=msg.perturbation_mm,
                   twin_usd=msg.twin_usd)


def failed_seeds(meta: EpisodeMeta, path: Path | None = None) -> list[int] | None:
    """A rollout bank's failed rollouts in seed order (the fail-context pool), or None for a bank written before
    banks recorded them (rebuild it with `vptwin rollouts --overwrite`). Written by `vptwin_rt.twin.bank`, read
    by the replay runner and the bench."""
    raw = meta.provenance.get(FAILED_SEEDS_KEY)
    if raw is None:
        return None
    try:
        return [int(v) for v in raw.split(",") if v.strip()]
    except ValueError:
        raise VPTwinError(f"{path or meta.episode_id}: provenance[{FAILED_SEEDS_KEY!r}] = {raw!r} is not a seed list"
                          ) from None
