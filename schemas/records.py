"""Plain-data records the library passes around and the steps hand each other: the contract between the steps
(docs/layers.md). The protobuf messages, the MCAP metadata record and the provenance and options maps are their
wire form; each record reads what logs written before it hold, mapping a key or value it spells otherwise now."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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

# The conditioning pools: the rollout seeds that may condition an episode's prediction, in slot order (training
# and replay alike). A bank's seed 0 is the nominal twin; a failure log's seed 0 is its own observation and
# target, so its pool is the randomized rollouts 1..10 that `vptwin failures` writes.
SUCCESS_CONTEXT_SEEDS: tuple[int, ...] = tuple(range(0, 10))
FAILURE_CONTEXT_SEEDS: tuple[int, ...] = tuple(range(1, 11))

# Provenance keys more than one step reads or writes (each record below spells the rest of its own).
INTERRUPTED_KEY = "interrupted"  # the writer's: why the file was closed early (a derived log is then incomplete)
ONSET_KEY = "failure.onset"  # a failure log's perturbation onset frame (carried into its predictions)
FAILED_SEEDS_KEY = "bank.failed_seeds"  # a rollout bank's: seeds whose rollout fails the success check
USD_SEED0_KEY = "twin.usd_seed0"  # banks' and failure logs': the nominal twin's USD (sha256)
REPLAY_NAME_KEY = "replay.name"  # a prediction log's: the stream's name (what marks a prediction log)


def parse_seed_list(text: str) -> list[int]:
    """A comma list of seed numbers ("2,5"; "" for none), as `format_seed_list` writes it; ValueError otherwise
    (the caller names the field)."""
    return [int(v) for v in text.split(",") if v.strip()]


def format_seed_list(seeds: Iterable[int]) -> str:
    return ",".join(str(int(k)) for k in seeds)


# EpisodeMeta's wire form (protobuf `vptwin.v1.EpisodeMeta` and the metadata record's keys), in field order. v1 is
# frozen and recordings' bytes are pinned (tests/test_recording_hashes.py), so its one `seed` carries the world
# seed, or in a prediction log the evaluation seed: EpisodeMeta names the two apart and maps them on the wire.
SEED_KEY = "seed"
_WIRE_KEYS: tuple[str, ...] = ("episode_id", "family", "variant", "placement", "split", "setting", "outcome",
                               "failure_mode", "fps", "width", "height", SEED_KEY, "source_episode", "provenance")
_WIRE_PARSE = {"fps": float, "width": int, "height": int, SEED_KEY: int}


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
    world_seed: int = 0  # what the world was reset with (a recording, a trial); 0 in a derived log
    source_episode: str = ""  # for derived logs (rollouts, failures, predictions): the episode they come from
    provenance: dict[str, str] = field(default_factory=dict)
    eval_seed: int = 0  # a prediction log's evaluation seed (`vptwin replay --seed`); 0 in every other log

    @property
    def is_prediction(self) -> bool:
        """A prediction log (its provenance names the replay's stream), whose wire `seed` is the evaluation seed."""
        return REPLAY_NAME_KEY in self.provenance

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

    def to_wire(self) -> dict[str, Any]:
        """The wire's fields by their wire names, typed (what `vptwin log info` shows)."""
        held, lost = ("eval_seed", "world_seed") if self.is_prediction else ("world_seed", "eval_seed")
        if getattr(self, lost):
            raise SchemaError(f"{self.episode_id}: {lost} {getattr(self, lost)} cannot be written: the wire's one "
                              f"seed holds the {held} of {'a' if self.is_prediction else 'no'} prediction log")
        seed = getattr(self, held)
        return {k: seed if k == SEED_KEY else dict(self.provenance) if k == "provenance" else getattr(self, k)
                for k in _WIRE_KEYS}

    @classmethod
    def from_wire(cls, values: Mapping[str, Any]) -> EpisodeMeta:
        meta = cls(**{k: v for k, v in values.items() if k != SEED_KEY})
        setattr(meta, "eval_seed" if meta.is_prediction else "world_seed", int(values.get(SEED_KEY, 0)))
        return meta

    # MCAP metadata records hold str -> str only.
    def to_strings(self) -> dict[str, str]:
        return {k: json.dumps(v, sort_keys=True) if isinstance(v, dict) else str(v) for k, v in self.to_wire().items()}

    @classmethod
    def from_strings(cls, record: dict[str, str]) -> EpisodeMeta:
        """Parse a metadata record; SchemaError (one line, the field named) when it is malformed."""
        values: dict[str, Any] = {}
        for key in _WIRE_KEYS:
            if key not in record:
                continue
            raw = record[key]
            try:
                if key == "provenance":
                    parsed = json.loads(raw)
                    if not isinstance(parsed, dict):
                        raise ValueError("not a JSON object")
                    values[key] = {str(k): str(v) for k, v in parsed.items()}
                else:
                    values[key] = _WIRE_PARSE.get(key, str)(raw)
            except ValueError as exc:
                raise SchemaError(f"metadata field {key} = {raw[:60]!r} is malformed ({exc})") from exc
        missing = [k for k in ("episode_id", "family") if k not in values]
        if missing:
            raise SchemaError(f"metadata lacks {', '.join(missing)}")
        return cls.from_wire(values)

    def to_proto(self, t_ns: int = 0) -> m.EpisodeMetaMsg:
        return m.EpisodeMetaMsg(timestamp=m.timestamp(t_ns), **self.to_wire())

    @classmethod
    def from_proto(cls, msg: m.EpisodeMetaMsg) -> EpisodeMeta:
        return cls.from_wire({k: dict(msg.provenance) if k == "provenance" else getattr(msg, k) for k in _WIRE_KEYS})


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


# -- provenance: what a derived log was made from, as its metadata's `provenance` map --------------------------
@dataclass(frozen=True)
class BankProvenance:
    """A rollout bank's provenance (written by `vptwin rollouts`): the success filter's verdict on seed 0, the
    nominal twin, the number of seeds, and the seeds whose rollout fails the success check."""

    verdict: Mapping[str, str]  # the success filter's record, `filter.*` (`vptwin_rt.twin.success.Verdict`)
    usd_seed0: str
    seeds: int
    failed_seeds: tuple[int, ...]
    scene_slots: str | None = None  # a scene parse's slots, "name=slot,..." (None: a measured-catalog twin)
    twin_dir: str = "twins"  # the authored USD files' folder, next to the bank

    def to_provenance(self) -> dict[str, str]:
        out = {**self.verdict, USD_SEED0_KEY: self.usd_seed0, "bank.seeds": str(self.seeds),
               "twin.dir": self.twin_dir, FAILED_SEEDS_KEY: format_seed_list(self.failed_seeds)}
        if self.scene_slots is not None:
            out["twin.scene_slots"] = self.scene_slots
        return out


def failed_seeds(meta: EpisodeMeta, path: Path | None = None) -> list[int] | None:
    """A rollout bank's failed rollouts in seed order (the fail-context pool), or None for a bank written before
    banks recorded them (rebuild it with `vptwin rollouts --overwrite`). Read by the replay runner and the bench."""
    raw = meta.provenance.get(FAILED_SEEDS_KEY)
    if raw is None:
        return None
    try:
        return parse_seed_list(raw)
    except ValueError:
        raise VPTwinError(f"{path or meta.episode_id}: provenance[{FAILED_SEEDS_KEY!r}] = {raw!r} is not a seed list"
                          ) from None


@dataclass(frozen=True)
class FailureProvenance:
    """A counterfactual failure log's provenance (written by `vptwin failures`; the replay reads its onset)."""

    plan: Mapping[str, str]  # the perturbation plan, `failure.<field>` (`vptwin_rt.twin.failures.FailurePlan`)
    outcome_mode: str
    outcome_reason: str
    attempt: int
    usd_seed0: str

    def __post_init__(self) -> None:
        if ONSET_KEY not in self.plan:
            raise SchemaError(f"a failure plan's record lacks {ONSET_KEY!r}: {sorted(self.plan)}")

    def to_provenance(self) -> dict[str, str]:
        return {**self.plan, "failure.outcome_mode": self.outcome_mode, "failure.outcome_reason": self.outcome_reason,
                "failure.attempt": str(self.attempt), USD_SEED0_KEY: self.usd_seed0,
                "observation": "twin seed 0 (perturbed actions)",
                "conditioning_seeds": format_seed_list(FAILURE_CONTEXT_SEEDS)}  # logs written before: "1-10"


def failure_onset(provenance: Mapping[str, str]) -> int | None:
    """The perturbation onset frame a failure log (or a prediction of one) records; None when it records none."""
    raw = provenance.get(ONSET_KEY)
    if raw is None:
        return None
    try:
        return int(raw)
    except ValueError:
        raise SchemaError(f"provenance[{ONSET_KEY!r}] = {raw!r} is not a frame index") from None


# A prediction log's provenance, field -> key, in the order they are written.
_PREDICTION_KEYS = {"source_path": "source.path", "source_sha256": "source.sha256", "source_topic": "source.topic",
                    "rollouts_path": "rollouts.path", "rollouts_sha256": "rollouts.sha256",
                    "predictor_spec": "predictor.spec", "model_id": "model.id",
                    "checkpoint_hash": "model.checkpoint_hash", "replay_name": REPLAY_NAME_KEY}
# ... and how it ran, field -> (key, the default that is not written)
_PREDICTION_HOW = {"device": ("predictor.device", "cpu"), "precision": ("predictor.precision", "float32")}


@dataclass(frozen=True)
class PredictionProvenance:
    """What a prediction log was made from (written by the replay runner; eval and view find its source episode
    by it): the source episode's file and content, its rollout bank's, the predictor and the stream's name."""

    source_path: str
    source_sha256: str
    source_topic: str
    rollouts_path: str  # "" without a bank
    rollouts_sha256: str
    predictor_spec: str
    model_id: str
    checkpoint_hash: str
    replay_name: str
    failure_onset: int | None = None  # the source failure log's, carried over
    # Where the predictor's networks ran, in which precision: written only when not the CPU's float32, so the
    # logs of CPU runs (every log before the option) keep their bytes; absent reads as the defaults.
    device: str = "cpu"
    precision: str = "float32"

    def to_provenance(self) -> dict[str, str]:
        out = {key: getattr(self, name) for name, key in _PREDICTION_KEYS.items()}
        if self.failure_onset is not None:
            out[ONSET_KEY] = str(self.failure_onset)
        for name, (key, default) in _PREDICTION_HOW.items():
            if getattr(self, name) != default:
                out[key] = getattr(self, name)
        return out

    @classmethod
    def from_provenance(cls, provenance: Mapping[str, str]) -> PredictionProvenance:
        return cls(**{name: provenance.get(key, "") for name, key in _PREDICTION_KEYS.items()},
                   failure_onset=failure_onset(provenance),
                   **{name: provenance.get(key, default) for name, (key, default) in _PREDICTION_HOW.items()})


# -- a prediction stream's options: `PredictionInfo.options`, what the stream was replayed with ---------------
def _seed_tuple(text: str) -> tuple[int, ...]:
    return tuple(parse_seed_list(text))


# field -> (key in the options map, its parser), in the order they are written (the training seeds when known).
_OPTION_KEYS: dict[str, tuple[str, Any]] = {
    "observed_frames": ("n_context", int), "start_mode": ("start", str), "eval_seed": ("eval_seed", int),
    "context_seeds": ("context_seeds", _seed_tuple), "context_label": ("context_label", str),
    "model_group": ("model_group", str), "uses_seeds": ("uses_seeds", lambda v: v == "true"),
    "setting": ("setting", str), "rollouts_sha256": ("rollouts_sha256", str), "replay_key": ("replay_key", str),
    "predictor_options": ("predictor_options", json.loads), "stage1_seed": ("stage1_seed", int),
    "train_seed": ("stage2_seed", int),
}
# Logs replayed before the training seeds were options name the seed only in the bench's run name.
_RUN_NAME_SEED = re.compile(r":[^:]*-s(\d+)$")


@dataclass(frozen=True)
class PredictionOptions:
    """What a prediction stream was made with besides its model (`PredictionInfo`'s own fields: model id,
    checkpoint hash, `context_k` = the distinct rollouts shown, start frame, source): written by the replay
    runner and the runtime's predictor service, read by `vptwin eval` into the `predictions` row."""

    observed_frames: int = 1  # the episode's frames the predictor observed before predicting
    start_mode: str = "first"  # first | perturbed
    eval_seed: int = 0  # the evaluation seed: the context draw and the predictor's noise
    context_seeds: tuple[int, ...] = ()  # the rollouts shown, in slot order (what context_k counts)
    context_label: str = ""  # the name of the context pool in reports, e.g. fail
    model_group: str = ""  # the model the stream belongs to (several training seeds share one)
    uses_seeds: bool = False  # the predictor is conditioned on rollouts
    setting: str = ""  # the rollout bank's setting
    rollouts_sha256: str = ""
    replay_key: str = ""  # the content key of what determines the frames (a replay of the same key is skipped)
    predictor_options: Mapping[str, Any] = field(default_factory=dict)  # the predictor's own keywords
    stage1_seed: int | None = None  # the checkpoint's training seeds (None: untrained, or unknown)
    train_seed: int | None = None  # stage 2's, the run's

    def to_options(self) -> dict[str, str]:
        out = {}
        for name, (key, _) in _OPTION_KEYS.items():
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool):
                out[key] = str(value).lower()
            elif isinstance(value, tuple):
                out[key] = format_seed_list(value)
            elif isinstance(value, Mapping):
                out[key] = json.dumps(dict(value), sort_keys=True, default=str)
            else:
                out[key] = str(value)
        return out

    @classmethod
    def from_info(cls, info: m.PredictionInfo) -> PredictionOptions:
        """The options of a stream's info record; SchemaError naming the key when one is malformed. Keys a log
        lacks take their defaults; without `stage2_seed` (replayed before the training seeds were options) the
        training seed comes from the bench's run name at the end of the model id (`...:vptwin-s1`)."""
        options = dict(info.options)
        kwargs: dict[str, Any] = {}
        for name, (key, parse) in _OPTION_KEYS.items():
            if key in options:
                try:
                    kwargs[name] = parse(options[key])
                except ValueError as exc:
                    raise SchemaError(f"prediction options: {key} = {options[key][:60]!r} is malformed ({exc})"
                                      ) from exc
        if _OPTION_KEYS["train_seed"][0] not in options:
            named = _RUN_NAME_SEED.search(info.model_id or "")
            kwargs["train_seed"] = int(named.group(1)) if named else None
            kwargs.pop("stage1_seed", None)
        return cls(**kwargs)


# -- outcome labels: where no object poses measure an outcome (a real rig), someone says it ------------------
UNLABELLED = "unlabelled"  # a TrialOutcome's failure_mode (and a recording's) while nobody has said the outcome
LABELLERS: tuple[str, ...] = ("operator", "vlm")


@dataclass(frozen=True)
class OutcomeLabel:
    """An outcome someone decided (`/episode/label`): success or failure, by whom (`by`: operator or vlm) and
    their name (`labeller`: the operator's, or the VLM backend's id), of one trial (`trial_id`) or, with "",
    of the episode the log holds. Written at the end of a trial or recording, or afterwards by `vptwin label`;
    `EpisodeLog.trial_outcomes` and the metadata's outcome read it in place of an outcome nobody measured."""

    success: bool
    by: str
    labeller: str = ""
    failure_mode: str = ""  # a failure's kind, where the labeller names one
    reason: str = ""
    trial_id: str = ""
    wall_time_ns: int = 0

    def __post_init__(self) -> None:
        if self.by not in LABELLERS:
            raise SchemaError(f"an outcome label is made by {' or '.join(LABELLERS)}, not {self.by!r}")
        if self.success and self.failure_mode:
            raise SchemaError(f"a success has no failure mode (got {self.failure_mode!r})")

    @property
    def outcome(self) -> str:
        """The metadata's outcome this label gives."""
        return "success" if self.success else "failure"

    def to_proto(self, t_ns: int = 0) -> m.OutcomeLabel:
        return m.OutcomeLabel(timestamp=m.timestamp(t_ns), trial_id=self.trial_id, success=self.success,
                              failure_mode=self.failure_mode, by=self.by, labeller=self.labeller, reason=self.reason,
                              wall_time_ns=self.wall_time_ns)

    @classmethod
    def from_proto(cls, msg: m.OutcomeLabel) -> OutcomeLabel:
        return cls(success=msg.success, by=msg.by, labeller=msg.labeller, failure_mode=msg.failure_mode,
                   reason=msg.reason, trial_id=msg.trial_id, wall_time_ns=msg.wall_time_ns)

    def apply(self, outcome: m.TrialOutcome) -> m.TrialOutcome:
        """`outcome` (an unlabelled trial's) with this label's success and failure mode."""
        out = type(outcome)()
        out.CopyFrom(outcome)
        out.executed_success, out.failure_mode = self.success, self.failure_mode
        return out


def label_for(labels: Iterable[OutcomeLabel], trial_id: str) -> OutcomeLabel | None:
    """The latest label of `trial_id` (a label with no trial id labels every trial of its log)."""
    found = None
    for label in labels:
        if label.trial_id in (trial_id, ""):
            found = label
    return found
