"""`vptwin eval`'s inputs: which logs are prediction streams, trial logs or source episodes; each stream's
`predictions` row; its predicted and real frames at the same timestamps, at the evaluation size."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from replay.log import expand_logs, open_log
from schemas import topics
from schemas.records import UNLABELLED, PredictionOptions, PredictionProvenance, format_seed_list
from vptwin_rt.errors import SchemaError, VPTwinError
from vptwin_rt.files import file_sha256


@dataclass
class Stream:
    """One prediction stream of one log, with its source resolved (frames loaded on demand)."""

    pred_path: Path
    name: str
    row: dict[str, Any]  # the `predictions` row
    times: np.ndarray | None = None  # frame index in the source episode of each predicted frame
    t_ns: np.ndarray | None = None
    pred: np.ndarray | None = None
    real: np.ndarray | None = None


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 (N, H, W, 3) -> (N, size, size, 3), bilinear with antialiasing; unchanged when already that size."""
    if size <= 0 or frames.shape[1:3] == (size, size):
        return frames
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).to(torch.float32)
    y = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return y.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()


def classify_inputs(paths: Iterable[str | os.PathLike]) -> tuple[list[tuple[Path, str]], list[Path],
                                                                   dict[str, Path]]:
    """(prediction streams, trial logs, episode_id -> episode log) among the given logs."""
    streams, trials, episodes = [], [], {}
    for path in expand_logs(paths):
        with open_log(path) as log:
            names = log.prediction_names()
            for name in names:
                streams.append((path, name))
            if topics.TRIAL_OUTCOME.name in log.channels:
                trials.append(path)
            if not names and topics.CAMERA.name in log.channels:
                episodes.setdefault(log.meta.episode_id, path)
    return streams, trials, episodes


def stream_row(path: Path, name: str, episodes: dict[str, Path], size: int) -> dict[str, Any]:
    """The stream's `predictions` row, from its log's metadata and info record (its options and provenance
    typed: `schemas.records`, which maps what older logs hold)."""
    with open_log(path) as log:
        meta, info = log.meta, log.prediction_info(name)
        n_predicted = log.message_count(topics.prediction_camera(name).name)
    try:
        options = PredictionOptions.from_info(info)
        made_from = PredictionProvenance.from_provenance(meta.provenance)
    except SchemaError as exc:
        raise SchemaError(f"{path}: prediction {name!r}: {exc}") from None
    source = find_source(path, made_from, info, episodes)
    with open_log(source) as src:
        n_source = src.message_count(topics.CAMERA.name)
    return {
        "pred_path": str(path.resolve()), "name": name, "pred_sha256": file_sha256(path),
        "model": options.model_group or name, "model_id": info.model_id,
        "checkpoint_hash": info.checkpoint_hash, "predictor_spec": info.predictor_spec,
        "episode_id": info.source_episode or meta.source_episode, "family": meta.family,
        "setting": options.setting or meta.setting, "split": meta.split,
        "outcome": meta.outcome, "failure_mode": meta.failure_mode, "start_mode": options.start_mode,
        "start_frame": int(info.start_frame), "n_context": options.observed_frames,
        "context_k": int(info.context_k), "context_seeds": format_seed_list(options.context_seeds),
        "context_label": options.context_label, "eval_seed": options.eval_seed,
        "uses_seeds": options.uses_seeds, "source_path": str(source.resolve()),
        "source_sha256": info.source_sha256, "rollouts_path": made_from.rollouts_path,
        "n_source_frames": n_source, "n_predicted": n_predicted, "eval_size": size,
        "lpips_status": "", "lpips_reason": "", "train_seed": options.train_seed, "stage1_seed": options.stage1_seed,
    }


def find_source(path: Path, made_from: PredictionProvenance, info, episodes: dict[str, Path],
                hint: str = "pass its log to `vptwin eval` too") -> Path:
    """The log holding the real frames: the recorded path if its content is unchanged, else a given log
    (`episodes`: episode_id -> log); `hint` says how the user can give one (eval and view differ)."""
    recorded = made_from.source_path
    candidates = ([Path(recorded)] if recorded else []) + (
        [episodes[info.source_episode]] if info.source_episode in episodes else [])
    for candidate in candidates:
        if candidate.is_file() and (not info.source_sha256 or file_sha256(candidate) == info.source_sha256):
            return candidate
    where = recorded or "(no recorded path)"
    raise VPTwinError(f"{path}: source episode {info.source_episode!r} not found unchanged at {where}; {hint} "
                      "(its sha256 must match the one recorded at replay)")


def load_frames(stream: Stream, size: int) -> None:
    if stream.pred is not None:
        return
    with open_log(stream.pred_path) as log:
        times, pred = log.prediction_frames(stream.name)
    with open_log(stream.row["source_path"]) as src:
        real_times, real = src.frames()
    index = np.searchsorted(real_times, times)
    index = np.clip(index, 0, len(real_times) - 1)
    if len(times) == 0 or not np.array_equal(real_times[index], times):
        raise VPTwinError(f"{stream.pred_path}: predicted frames are not at the source episode's frame times "
                          f"({stream.row['source_path']})")
    stream.times, stream.t_ns = index.astype(np.int64), np.asarray(times, np.int64)
    stream.pred, stream.real = resize_frames(pred, size), resize_frames(real[index], size)


def trial_rows(path: Path, unlabelled: list[str] | None = None) -> list[dict[str, Any]]:
    """The log's `critic_trials` rows: each trial's outcome as measured, or as its label says (`/episode/label`);
    a trial nobody measured or labelled has none (it is neither a success nor a failure) and is added to
    `unlabelled` instead."""
    sha = file_sha256(path)
    with open_log(path) as log:
        meta = log.meta
        outcomes = log.trial_outcomes()
    if unlabelled is not None:
        unlabelled += [msg.trial_id for _, msg in outcomes if msg.failure_mode == UNLABELLED]
    outcomes = [(t_ns, msg) for t_ns, msg in outcomes if msg.failure_mode != UNLABELLED]
    return [{"trial_path": str(path.resolve()), "trial_id": msg.trial_id, "planner": msg.planner,
             "family": meta.family, "setting": meta.setting, "episode_id": meta.source_episode or meta.episode_id,
             "accepted": None if msg.no_decision else bool(msg.accepted),
             "executed_success": bool(msg.executed_success), "rounds": int(msg.rounds),
             "failure_mode": msg.failure_mode, "t_ns": int(t_ns), "trial_sha256": sha} for t_ns, msg in outcomes]
