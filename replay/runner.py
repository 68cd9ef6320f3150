"""`vptwin replay`: run a predictor plugin over episode logs and write each episode's predictions as a new log.

For every episode the runner gathers what a `PredictionRequest` needs — the observed frame(s) at the start
index, the episode's 14-D actions from there on, and the conditioning rollout clips (from the episode's own
seed channels, or from its rollout bank `<episode>.rollouts-<setting>.mcap` found next to it or under
`rollouts_dir`; the runner alone chooses which, and the predictor is shown exactly the rollouts the request
carries) — calls `predictor.predict`, and writes `<out>/<episode_id>.pred-<name>.mcap`:

* the predicted frames on `/prediction/<name>/image`, at exactly the source frames' timestamps (frames
  `start + n_context .. T-1`; the conditioning frames are the predictor's input and are not written);
* one `PredictionInfo` (model id, checkpoint hash, context k, start frame, source episode and its sha256,
  the predictor spec, and the replay's `PredictionOptions`) on `/prediction/<name>/info`;
* the source episode's metadata with `source_episode` = its episode id, the evaluation seed and provenance
  (`PredictionProvenance`) naming the source file, the rollout file and the model by path and hash.

Source logs are never written to. A run is resumable: an existing prediction log whose `replay_key` (a hash of
model and options) matches is skipped; one with a different key is an error unless `overwrite`.

Failure episodes (`outcome = failure`: observation and target are the log's camera frames = twin seed 0,
conditioning = seeds 1..10) can start at the perturbation onset (`start="perturbed"`), read from the
provenance key `failure.onset` written by `vptwin failures`.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from recorder import EpisodeWriter
from replay.log import EpisodeLog, expand_logs, open_log
from schemas import messages as m
from schemas import topics
from schemas.artifacts import PREDICTION_MARK, bank_path, bank_source, classify_path, prediction_path
from schemas.records import (
    INTERRUPTED_KEY,
    ONSET_KEY,
    SETTINGS,
    EpisodeMeta,
    PredictionOptions,
    PredictionProvenance,
    failed_seeds,
    failure_onset,
)
from vptwin_rt.config.evaluate import FAILED_POOL, START_MODES, ReplayConfig
from vptwin_rt.errors import SchemaError, VPTwinError
from vptwin_rt.files import content_key, file_sha256
from vptwin_rt.predictor.context import choose_context, conditioning_seeds
from vptwin_rt.predictor.interface import PredictionRequest, load_predictor
from vptwin_rt.scaleout import run_jobs


@dataclass
class ReplayResult:
    source: Path
    out: Path | None
    status: str  # "written" | "skipped" | "excluded"
    reason: str = ""
    n_frames: int = 0  # frames predicted
    seconds: float = 0.0  # predict + write time

    def to_json(self) -> dict[str, Any]:
        return {"source": str(self.source), "out": str(self.out) if self.out else None, "status": self.status,
                "reason": self.reason, "n_frames": self.n_frames, "seconds": round(self.seconds, 4)}


@dataclass
class EpisodeSource:
    """Where one episode's pieces live (the target log, the rollout log) and what it is."""

    episode_id: str
    meta: EpisodeMeta  # the episode's metadata (setting taken from its rollout bank when there is one)
    target_path: Path  # log whose camera frames are the ground truth and the observed frames
    rollouts_path: Path | None  # log holding the seed channels (may equal target_path)
    is_failure: bool
    given: Path  # the path the user passed



def _bank_for(episode_path: Path, setting: str | None, rollouts_dir: Path | None) -> Path | None:
    """The rollout bank of an episode log: next to it or under rollouts_dir, for `setting` (or the only one)."""
    folders = [rollouts_dir] if rollouts_dir is not None else []
    folders.append(episode_path.parent)
    settings = [setting] if setting else list(SETTINGS)
    for folder in folders:
        found = [bank_path(folder / episode_path.name, s) for s in settings]
        found = [p for p in found if p.is_file()]
        if len(found) > 1:
            names = ", ".join(p.name for p in found)
            raise VPTwinError(f"{episode_path}: rollout banks for several settings ({names}); pick one: --setting")
        if found:
            return found[0]
    return None


def resolve_episode(path: Path, setting: str | None, rollouts_dir: Path | None) -> EpisodeSource:
    """What the replay needs to know about the log the user passed (an episode, a bank or a failure log)."""
    with open_log(path) as log:
        meta = log.meta
        has_camera = topics.CAMERA.name in log.channels
        has_seeds = bool(log.seed_ids())
    is_failure = meta.outcome == "failure" or bool(meta.failure_mode)
    if is_failure:
        if not has_camera:
            raise VPTwinError(f"{path}: failure log without camera frames (the seed-0 observation)")
        return EpisodeSource(meta.episode_id, meta, path, path if has_seeds else None, True, path)
    if classify_path(path) == "rollouts" or (meta.source_episode and has_seeds):
        if setting and meta.setting and meta.setting != setting:
            raise VPTwinError(f"{path}: rollout bank of setting {meta.setting!r}, but --setting is {setting!r}")
        episode_id = meta.source_episode or meta.episode_id
        target = path
        if not has_camera:  # a bank that does not repeat the real frames: the episode log lies next to it
            target = bank_source(path)
            if not target.is_file():
                raise VPTwinError(f"{path}: rollout bank without camera frames and no source episode at {target}")
        return EpisodeSource(episode_id, meta, target, path, False, path)
    if not has_camera:
        raise VPTwinError(f"{path}: no camera frames ({topics.CAMERA.name}) to predict")
    bank = None if (has_seeds and setting in (None, meta.setting)) else _bank_for(path, setting, rollouts_dir)
    if bank is None and has_seeds:
        bank = path
    if bank is not None and bank != path:
        with open_log(bank) as bank_log:
            meta = replace(meta, setting=bank_log.meta.setting or meta.setting,
                           split=meta.split or bank_log.meta.split)
    return EpisodeSource(meta.episode_id, meta, path, bank, False, path)


def gather_sources(config: ReplayConfig) -> tuple[list[EpisodeSource], list[ReplayResult]]:
    """One source per episode (an episode given with its bank counts once), in the order given."""
    sources: dict[str, EpisodeSource] = {}
    excluded: list[ReplayResult] = []
    for path in expand_logs(config.logs):
        if classify_path(path) in ("predictions", "partial"):
            continue
        with open_log(path) as log:
            if topics.TRIAL_OUTCOME.name in log.channels and topics.CAMERA.name not in log.channels:
                continue  # planning-trial logs hold no episode to predict
        source = resolve_episode(path, config.setting, config.rollouts_dir)
        if config.split is not None and source.meta.split != config.split:
            excluded.append(ReplayResult(path, None, "excluded", f"split {source.meta.split!r} != {config.split!r}"))
            continue
        if config.start == "perturbed" and not source.is_failure:
            excluded.append(ReplayResult(path, None, "excluded", "--start perturbed: not a failure episode"))
            continue
        previous = sources.get(source.episode_id)
        if previous is None or (previous.rollouts_path is None and source.rollouts_path is not None):
            sources[source.episode_id] = source
    return list(sources.values()), excluded


def onset_frame(meta: EpisodeMeta, path: Path) -> int:
    try:
        onset = failure_onset(meta.provenance)
    except SchemaError as exc:
        raise VPTwinError(f"{path}: {exc}") from None
    if onset is None:
        raise VPTwinError(f"{path}: --start perturbed needs the perturbation onset in provenance[{ONSET_KEY!r}]"
                          " (written by `vptwin failures`); this log has none")
    return onset


class Replayer:
    """Holds one loaded predictor and replays episodes through it (see module doc)."""

    def __init__(self, config: ReplayConfig) -> None:
        if config.start not in START_MODES:
            raise VPTwinError(f"--start must be one of {', '.join(START_MODES)}, got {config.start!r}")
        if config.context_frames < 1:
            raise VPTwinError(f"--context-frames must be at least 1, got {config.context_frames}")
        topics.check_name(config.name)
        self.config = config
        if Path(config.predictor).is_dir():  # the context is the runner's choice (`_context`), as for any predictor
            options = {"noise_seed": config.seed, "latent_cache": config.latent_cache_dir,
                       **config.predictor_options}  # e.g. decoder_steps
        elif ":" in config.predictor:
            options = dict(config.predictor_options)
        else:
            options = {}
            if config.predictor_options:
                raise VPTwinError(f"built-in predictor {config.predictor!r} takes no options")
        self.predictor = load_predictor(config.predictor, device=config.device, **options)
        # a checkpoint's networks: where they run (`--device`) and in which precision (an option)
        self.device = getattr(self.predictor, "device", None)

    # -- identity ------------------------------------------------------------------------------------------
    def replay_key(self, source_sha: str) -> str:
        """Hash of everything that determines the predicted frames: model, options and source content."""
        c = self.config
        parts = {"model_id": self.predictor.model_id, "checkpoint_hash": self.predictor.checkpoint_hash,
                 "spec": c.predictor, "context_k": c.context_k, "start": c.start, "seed": c.seed,
                 "context_frames": c.context_frames, "context_seeds": c.seed_pool,
                 "options": c.predictor_options, "source_sha256": source_sha}
        if self.device is not None and self.device.type != "cpu":  # the CPU's keys are those made before devices
            parts["device"] = self.device.type
        return content_key(parts)

    # -- one episode ---------------------------------------------------------------------------------------
    def run(self, source: EpisodeSource) -> ReplayResult:
        c = self.config
        out = prediction_path(c.out_dir, source.episode_id, c.name)
        source_sha = file_sha256(source.target_path)
        key = self.replay_key(source_sha)
        overwrite = c.overwrite
        if out.exists() and not c.overwrite:
            start = onset_frame(source.meta, source.given) if c.start == "perturbed" else 0
            with open_log(source.target_path) as target:
                n_expected = target.message_count(topics.CAMERA.name) - start - c.context_frames
            existing, n_frames, interrupted = _existing(out, c.name)
            if existing is not None and existing != key:
                raise VPTwinError(f"{out}: exists with a different model, options or source"
                                  " (pass --overwrite to replace it)")
            if existing == key and n_frames == n_expected and not interrupted:
                return ReplayResult(source.given, out, "skipped", "prediction exists for this model and options")
            overwrite = True  # an incomplete or unreadable log of this very job: done again
        started = time.perf_counter()
        with open_log(source.target_path) as target:
            t_ns, frames, actions = target.frames_and_actions()
        start = onset_frame(source.meta, source.given) if c.start == "perturbed" else 0
        n_context = c.context_frames
        if start + n_context >= len(t_ns):
            raise VPTwinError(f"{source.given}: {len(t_ns)} frames leave nothing to predict after frame "
                              f"{start} + {n_context} context frame(s)")
        only = self._pool(source)
        if only is not None and c.failed_pool and len(only) < max(c.context_k or 1, 1):
            return ReplayResult(source.given, None, "excluded", f"{len(only)} failed rollout(s) in its bank, "
                                f"k={c.context_k or 1} asked for")
        seed_ids, seed_frames, rollouts_sha = self._context(source, t_ns, start, frames.shape[1:], only)
        self._seed_rngs()

        request = PredictionRequest(context_frames=frames[start:start + n_context], actions=actions[start:],
                                    seed_frames=seed_frames, seed_ids=seed_ids, fps=source.meta.fps,
                                    anchor_frame=frames[0])
        predicted = np.asarray(self.predictor.predict(request))
        expected = (len(t_ns) - start - n_context, *frames.shape[1:])
        if predicted.shape != expected or predicted.dtype != np.uint8:
            raise VPTwinError(f"predictor {c.predictor!r} returned {predicted.dtype} {predicted.shape} for "
                              f"{source.episode_id}, expected uint8 {expected}")
        chosen = seed_ids or []
        info = m.PredictionInfo(
            name=c.name, model_id=self.predictor.model_id, checkpoint_hash=self.predictor.checkpoint_hash,
            context_k=len(chosen), start_frame=start, source_episode=source.episode_id,
            source_sha256=source_sha, predictor_spec=c.predictor,
            options=self._options(n_context, chosen, key, rollouts_sha, source),
        )
        meta = self._meta(source, source_sha, rollouts_sha)
        times = t_ns[start + n_context:]
        with EpisodeWriter(out, meta, overwrite=overwrite, derived=True) as writer:  # an interrupt: stays .partial
            for i, (t, frame) in enumerate(zip(times, predicted)):
                writer.add_prediction_frame(c.name, int(t), frame, info=info if i == 0 else None)
        return ReplayResult(source.given, out, "written", "", len(times), time.perf_counter() - started)

    def _pool(self, source: EpisodeSource) -> list[int] | None:
        """The seeds the context may come from: the configured list, or the episode's failed rollouts."""
        if not self.config.failed_pool:
            return self.config.seed_pool

        if source.rollouts_path is None or source.is_failure:
            raise VPTwinError(f"{source.given}: --context-seeds {FAILED_POOL} needs a successful episode's "
                              "rollout bank")
        with open_log(source.rollouts_path) as bank:
            failed = failed_seeds(bank.meta, source.rollouts_path)
        if failed is None:
            raise VPTwinError(f"{source.rollouts_path}: the bank records no per-seed outcomes; rebuild it with "
                              "`vptwin rollouts --overwrite`")
        return failed

    def _context(self, source: EpisodeSource, t_ns: np.ndarray, start: int, frame_shape: tuple[int, ...],
                 only: list[int] | None = None) -> tuple[list[int] | None, np.ndarray | None, str]:
        """(the seeds shown, their (K, T-start, H, W, 3) clips, the rollout file's sha256) the request carries: the
        one choice of context (`choose_context` over the episode's conditioning pool; the predictor is shown
        exactly these). None, None, "" for a predictor that takes no rollouts."""
        if not self.predictor.uses_seeds:
            return None, None, ""
        if source.rollouts_path is None:
            raise VPTwinError(f"{source.given}: predictor {self.config.predictor!r} needs simulation rollouts, "
                              "and no rollout bank was found (run `vptwin rollouts`, or pass --rollouts DIR)")
        with open_log(source.rollouts_path) as bank:
            pool = conditioning_seeds(bank.seed_ids(), source.is_failure)
            wanted = choose_context(pool, self.config.context_k, self.config.seed, only)
            clips = [self._aligned_seed(bank, k, t_ns)[start:] for k in wanted]
        shown = np.stack(clips) if clips else np.zeros((0, len(t_ns) - start, *frame_shape), np.uint8)  # k = 0
        return wanted, shown, file_sha256(source.rollouts_path)

    @staticmethod
    def _aligned_seed(bank: EpisodeLog, k: int, t_ns: np.ndarray) -> np.ndarray:
        ts, clip = bank.seed_frames(k)
        if not np.array_equal(ts, t_ns):
            raise VPTwinError(f"{bank.path}: seed {k} frames are not at the episode's {len(t_ns)} frame times")
        return clip

    def _options(self, n_context: int, chosen: list[int], key: str, rollouts_sha: str,
                 source: EpisodeSource) -> dict[str, str]:
        c = self.config
        seeds = getattr(self.predictor, "training_seeds", {})  # a checkpoint's, stage -> seed (2: the run's)
        return PredictionOptions(
            observed_frames=n_context, start_mode=c.start, eval_seed=c.seed, context_seeds=tuple(chosen),
            context_label=c.context_label, model_group=c.model_group, uses_seeds=bool(self.predictor.uses_seeds),
            setting=source.meta.setting, rollouts_sha256=rollouts_sha, replay_key=key,
            predictor_options=c.predictor_options, stage1_seed=seeds.get(1), train_seed=seeds.get(2),
        ).to_options()

    def _meta(self, source: EpisodeSource, source_sha: str, rollouts_sha: str) -> EpisodeMeta:
        c, base = self.config, source.meta
        made_from = PredictionProvenance(
            source_path=str(source.target_path.resolve()), source_sha256=source_sha, source_topic=topics.CAMERA.name,
            rollouts_path=str(source.rollouts_path.resolve()) if source.rollouts_path else "",
            rollouts_sha256=rollouts_sha, predictor_spec=c.predictor, model_id=self.predictor.model_id,
            checkpoint_hash=self.predictor.checkpoint_hash, replay_name=c.name,
            failure_onset=failure_onset(base.provenance), device=str(self.device or "cpu"),
            precision=getattr(self.predictor, "precision", "float32"))
        return EpisodeMeta(
            episode_id=f"{source.episode_id}{PREDICTION_MARK}{c.name}", family=base.family, variant=base.variant,
            placement=base.placement, split=base.split, setting=base.setting, outcome=base.outcome,
            failure_mode=base.failure_mode, fps=base.fps, eval_seed=c.seed, source_episode=source.episode_id,
            provenance=made_from.to_provenance(),
        )

    def _seed_rngs(self) -> None:
        """Plugins that draw from the global generators get the same draws on every run."""
        import torch

        random.seed(self.config.seed)
        np.random.seed(self.config.seed)
        torch.manual_seed(self.config.seed)


def _existing(path: Path, name: str) -> tuple[str | None, int, bool]:
    """(replay key, predicted frames, interrupted) of an existing prediction log, from its summary and info
    record; (None, 0, True) when it is unreadable or holds no such stream (so it is done again)."""
    try:
        with open_log(path) as log:
            if name not in log.prediction_names():
                return None, 0, True
            key = PredictionOptions.from_info(log.prediction_info(name)).replay_key or None
            n_frames = log.message_count(topics.prediction_camera(name).name)
            return key, n_frames, INTERRUPTED_KEY in log.meta.provenance
    except VPTwinError:
        return None, 0, True


def replay_logs(config: ReplayConfig, *, progress: bool = True) -> list[ReplayResult]:
    """Replay every episode of `config.logs` through `config.predictor` (see module doc); with `config.ray` (an
    address or `scaleout.LOCAL_RAY`) one Ray task per episode, each with this process's torch thread count."""
    from tqdm import tqdm

    sources, results = gather_sources(config)
    if not sources:
        raise VPTwinError("no episodes to replay" + (f" (all {len(results)} excluded: {results[0].reason})"
                                                     if results else ""))
    if config.ray is None:
        replayer = Replayer(config)  # checked and loaded once, before any episode
        done = (replayer.run(source) for source in sources)
    else:
        import torch

        Replayer(config)  # a bad predictor or option fails here, in one line, before any task starts
        done = run_jobs(replay_one, [(config, s) for s in sources], ray=config.ray, threads=torch.get_num_threads())
    for result in tqdm(done, total=len(sources), desc=f"replay {config.name}", unit="episode",
                       disable=not progress):
        results.append(result)
    return results


def replay_one(config: ReplayConfig, source: EpisodeSource) -> ReplayResult:
    """One episode through a predictor loaded for it (a Ray task's unit of work)."""
    return Replayer(config).run(source)
