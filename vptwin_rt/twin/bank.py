"""The rollout bank: ten randomized twin rollouts of an episode's recorded actions, time-aligned to its frames.

`build_bank(log, setting)` reads an episode log, authors its twin (one content-addressed UsdPhysics stage per
seed under `<log dir>/twins/`, each also attached to the output), replays the recorded 14-D actions in seed 0
(nominal) and seeds 1..9, renders every frame at exactly the real frame's timestamp, runs the success filter on
seed 0, and writes `<episode>.rollouts-<setting>.mcap` — the source log is never rewritten. The output repeats
the real frames and actions (so `log.windows()` yields aligned training windows from this one file), carries
one image channel + one params record + one object-pose channel per seed, and its metadata carries the filter
verdict. In the vlm-authored setting a rejected episode keeps its rollouts but gets an empty split, so it does
not enter training sets.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from replay import open_log
from schemas import topics
from schemas.artifacts import BANK_MARK, bank_path, is_derived  # noqa: F401  (bank_path, is_derived: re-exported)
from schemas.records import (
    FAILED_SEEDS_KEY,  # noqa: F401  (re-exported: what a bank's provenance names its failed seeds by)
    INTERRUPTED_KEY,
    BankProvenance,
    EpisodeMeta,
    SeedParams,
    failed_seeds,  # noqa: F401  (re-exported: the bench reads it here)
)
from vptwin_rt.errors import VPTwinError
from vptwin_rt.progress import progress_bar
from vptwin_rt.scaleout import run_jobs
from vptwin_rt.twin import author as A
from vptwin_rt.twin import perception
from vptwin_rt.twin import success as S
from vptwin_rt.twin.randomize import SETTINGS, SeedSample


def bank_incomplete(bank: Path, source: Path, seeds: int) -> str:
    """Why an existing bank is not the complete result of banking `source` with `seeds` seeds ("" if it is)."""
    return derived_incomplete(bank, source, list(range(seeds)))


def derived_incomplete(path: Path, source: Path, seed_ids: list[int]) -> str:
    """Why an existing derived log (a bank, a failure episode) is not complete ("" if it is), decided from the
    summaries: the seeds `seed_ids`, each with one frame per frame of `source`, and no interrupt recorded."""
    try:
        with open_log(source) as src:
            n_frames = src.message_count(topics.CAMERA.name)
        with open_log(path) as log:
            if INTERRUPTED_KEY in log.meta.provenance:
                return "its writer was interrupted"
            if log.seed_ids() != seed_ids:
                return f"seeds {log.seed_ids()}, expected {seed_ids[0]}..{seed_ids[-1]}"
            if log.message_count(topics.CAMERA.name) != n_frames:
                return f"{log.message_count(topics.CAMERA.name)} of the episode's {n_frames} frames"
            short = [k for k in seed_ids if log.message_count(topics.seed_camera(k).name) != n_frames]
            if short:
                return f"seed {short[0]} does not have the episode's {n_frames} frames"
    except VPTwinError as exc:
        return f"unreadable: {exc}"
    return ""


@dataclass
class Episode:
    """What a bank needs from a source log."""

    path: Path
    meta: EpisodeMeta
    times: np.ndarray
    frames: np.ndarray
    actions: np.ndarray
    q0: np.ndarray | None


def read_episode(path: Path) -> Episode:
    with open_log(path) as log:
        meta = log.meta
        times, frames, actions = log.frames_and_actions()
        if len(times) == 0:
            raise VPTwinError(f"{path}: no camera frames")
        q0 = None
        if "/robot/joint_state" in log.channels:
            _, q = log.joint_states()
            q0 = q[0].astype(float) if len(q) else None
    return Episode(Path(path), meta, times, frames, actions.astype(float), q0)


def make_plan(ep: Episode, setting: str, parser: perception.SceneParser | None = None) -> A.TwinPlan:
    if setting == "measured-catalog":
        return A.catalog_plan(ep.meta.episode_id, ep.meta.family, ep.meta.placement, ep.meta.variant)
    parser = parser or perception.OfflineSceneParser()
    idx = perception.keyframe_indices(len(ep.frames))
    stills = {f: ep.frames[i] for f, i in zip(perception.KEYFRAMES, idx)}
    parse = parser.parse(stills, family_hint=ep.meta.family)
    return A.vlm_plan(ep.meta.episode_id, ep.meta.family, ep.meta.variant, parse)


@dataclass
class SeedRollout:
    seed: int
    frames: np.ndarray  # (N, H, W, 3)
    names: list[str]
    pos: np.ndarray  # (N + 1, n, 3): the state after the last action too (the outcome needs it)
    quat: np.ndarray
    joint_states: np.ndarray  # (N, 14)


def run_seed(stage_path: str, seed: int, actions: np.ndarray, q0: np.ndarray | None,
             size: tuple[int, int]) -> SeedRollout:
    """Replay `actions` in the twin of `stage_path`: frame i is rendered before action i (as recorded)."""
    sim = A.simulator_from_stage(Path(stage_path), size)
    try:
        frames, pos, quat, joints = [], [], [], []
        for _, rgb, _, p, q in A.replay(sim, actions, q0):
            frames.append(rgb)
            pos.append(p)
            quat.append(q)
            joints.append(sim.joint_state())
        names, p, q = sim.object_poses()
        pos.append(p)
        quat.append(q)
        return SeedRollout(seed, np.stack(frames), list(names), np.stack(pos), np.stack(quat), np.stack(joints))
    finally:
        sim.close()


@dataclass
class BankResult:
    path: Path
    skipped: bool
    accepted: bool | None = None
    reason: str = ""
    usd: dict[int, str] = field(default_factory=dict)


def seed_params(sample: SeedSample, sha: str) -> SeedParams:
    physics: dict[str, float | str] = {k: float(v) for k, v in sorted(sample.params.items())}
    physics["severity"] = sample.severity or "nominal"
    return SeedParams(seed=sample.seed, setting=sample.setting, physics=physics,
                      perturbation_axis=sample.placement.axis if sample.placement.mm else "",
                      perturbation_mm=float(sample.placement.mm), twin_usd=sha)


def _failed(family: str, variant: str, rollouts: dict[int, SeedRollout]) -> list[int]:
    """Seeds whose rollout fails the family's success check (the same filter seed 0 passes through)."""
    return [k for k, roll in sorted(rollouts.items()) if not S.success_filter(family, variant, roll).accepted]


def write_bank(ep: Episode, plan: A.TwinPlan, samples: dict[int, tuple[SeedSample, Path, str]],
               rollouts: dict[int, SeedRollout], out: Path, overwrite: bool = False, calls: list = ()) -> BankResult:
    """`calls`: the VLMCall records of the scene parse (a VLM parser's), written on the registry's VLM topic."""
    verdict = S.success_filter(ep.meta.family, ep.meta.variant, rollouts[0])
    accepted = verdict.accepted
    meta = EpisodeMeta(
        episode_id=f"{ep.meta.episode_id}{BANK_MARK}{plan.setting}", family=ep.meta.family, variant=ep.meta.variant,
        placement=ep.meta.placement, split=ep.meta.split if (accepted or plan.setting == "measured-catalog") else "",
        setting=plan.setting, outcome=ep.meta.outcome, failure_mode=ep.meta.failure_mode, fps=ep.meta.fps,
        source_episode=ep.meta.episode_id,
        provenance=BankProvenance(
            verdict=verdict.record(), usd_seed0=samples[0][2], seeds=len(rollouts),
            failed_seeds=tuple(_failed(ep.meta.family, ep.meta.variant, rollouts)),
            scene_slots=None if plan.parse is None else ",".join(
                f"{k}={v}" for k, v in plan.parse["vptwin"]["slots"].items())).to_provenance(),
    )
    with EpisodeWriter(out, meta, overwrite=overwrite, derived=True) as w:  # an interrupt leaves it .partial
        for k, (_, path, sha) in sorted(samples.items()):
            w.attach(f"twin/seed{k}-{sha[:12]}.usda", "model/vnd.usda", path.read_bytes())
        if plan.parse is not None:
            import json

            w.attach("twin/scene_parse.json", "application/json", json.dumps(plan.parse, indent=1).encode())
        for call in calls:
            call.trial_id = ep.meta.episode_id
            call.timestamp.FromNanoseconds(int(ep.times[0]))
            w.add_message(topics.VLM_CALL, int(ep.times[0]), call)
        for i, t in enumerate(ep.times):
            w.add_frame(int(t), ep.frames[i])
            w.add_action(int(t), ep.actions[i])
        for k, roll in sorted(rollouts.items()):
            sample, _, sha = samples[k]
            params = seed_params(sample, sha)
            for i, t in enumerate(ep.times):
                w.add_seed_frame(k, int(t), roll.frames[i], params=params if i == 0 else None)
                w.add_object_poses(int(t), roll.names, roll.pos[i], roll.quat[i], seed=k)
    return BankResult(out, False, accepted, verdict.reason, {k: s[2] for k, s in samples.items()})


def build_banks(logs: list[Path], setting: str, seeds: int = 10, workers: int = 2, overwrite: bool = False,
                parser: perception.SceneParser | None = None, progress: bool = True,
                ray: str | None = None) -> list[BankResult]:
    """Bank every episode of `logs`; seed jobs of all episodes share a spawn pool of `workers` processes, or
    run as Ray tasks (`ray`: an address or `scaleout.LOCAL_RAY`) with the same bytes."""
    if setting not in SETTINGS:
        raise VPTwinError(f"unknown setting {setting!r}; expected one of {', '.join(SETTINGS)}")
    if seeds < 1:
        raise VPTwinError(f"--seeds must be at least 1, got {seeds}")
    results: list[BankResult] = []
    todo: list[tuple[Episode, A.TwinPlan, dict, Path, list]] = []
    redo: set[Path] = set()  # existing banks that are not complete: rebuilt in place
    for path in logs:
        out = bank_path(path, setting)
        if out.exists() and not overwrite:
            missing = bank_incomplete(out, path, seeds)
            if not missing:
                results.append(BankResult(out, True))
                continue
            print(f"{out}: incomplete ({missing}), building it again", file=sys.stderr)
            redo.add(out)
        ep = read_episode(path)
        plan = make_plan(ep, setting, parser)
        calls = parser.take_calls() if hasattr(parser, "take_calls") else []  # a VLM parser's exchanges
        twin_dir = path.parent / "twins"
        twin_dir.mkdir(exist_ok=True)
        samples = {k: A.author_seed(plan, k, twin_dir) for k in range(seeds)}
        todo.append((ep, plan, samples, out, calls))
    jobs = [(str(samples[k][1]), k, ep.actions, ep.q0, ep.frames.shape[1:3], n)
            for n, (ep, _, samples, _, _) in enumerate(todo) for k in sorted(samples)]
    done: dict[int, dict[int, SeedRollout]] = {n: {} for n in range(len(todo))}
    bar = progress_bar(total=len(jobs), desc=f"rollouts ({setting})", unit="seed", disable=not progress)

    def finish(n: int, roll: SeedRollout) -> None:
        done[n][roll.seed] = roll
        bar.update(1)
        ep, plan, samples, out, calls = todo[n]
        if len(done[n]) == len(samples):
            results.append(write_bank(ep, plan, samples, done.pop(n), out, overwrite or out in redo, calls))

    try:
        for job, roll in zip(jobs, run_jobs(run_seed, [job[:-1] for job in jobs], workers=workers, ray=ray),
                             strict=True):
            finish(job[-1], roll)
    finally:
        bar.close()
    return results
