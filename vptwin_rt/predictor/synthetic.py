"""A small synthetic stand-in for the rig, for tests and benchmarks (no simulator, no logs).

A textured table, an "arm" disk whose position is set by action dims 0-1, and a box it pushes with a hidden
per-episode gain. Rollout seed k replays the same actions with the push gain perturbed and a simulation
look (flat colours, no texture, a 2-pixel camera shift). A synthesized failure has the box stuck (gain 0)
and uses seed 0 as its observation, as the paper's failure episodes do.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vptwin_rt.predictor.config import MicroConfig, PredictorConfig
from vptwin_rt.predictor.data import Episode


def _render(size: int, arm: np.ndarray, box: np.ndarray, background: np.ndarray, box_colour: np.ndarray,
            shift: int = 0) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    frames = np.repeat(background[None], len(arm), axis=0)
    radius, half = size * 0.07, size * 0.06
    for i, ((ax, ay), (bx, by)) in enumerate(zip(arm + shift, box + shift, strict=True)):
        box_mask = (np.abs(xx - bx) < half) & (np.abs(yy - by) < half)
        frames[i][box_mask] = box_colour
        arm_mask = (xx - ax) ** 2 + (yy - ay) ** 2 < radius**2
        frames[i][arm_mask] = (0.15, 0.15, 0.2)
    return (np.clip(frames, 0, 1) * 255).round().astype(np.uint8)


def _simulate(arm: np.ndarray, box0: np.ndarray, gain: float, size: int) -> np.ndarray:
    box = np.empty_like(arm)
    box[0] = box0
    contact = size * 0.13
    for t in range(1, len(arm)):
        box[t] = box[t - 1]
        if np.linalg.norm(arm[t] - box[t - 1]) < contact:
            box[t] = box[t - 1] + gain * (arm[t] - arm[t - 1])
        box[t] = np.clip(box[t], size * 0.1, size * 0.9)
    return box


def synthetic_episode(index: int, frames: int = 40, size: int = 128, seeds: int = 10,
                      failure: bool = False, rng_seed: int = 0) -> Episode:
    rng = np.random.default_rng([rng_seed, index])
    # Arm path: from a random start towards the box and through it (so contacts happen), smooth jitter.
    box0 = rng.uniform(0.35, 0.65, 2) * size
    start = rng.uniform(0.1, 0.9, 2) * size
    through = box0 + (box0 - start) / max(np.linalg.norm(box0 - start), 1e-6) * size * 0.25
    u = np.linspace(0, 1, frames)[:, None]
    arm = start + (through - start) * u + np.cumsum(rng.normal(0, size * 0.004, (frames, 2)), axis=0)
    arm = np.clip(arm, 0, size - 1).astype(np.float32)
    actions = np.zeros((frames, 14), np.float32)
    actions[:, :2] = arm / size * 2 - 1  # position targets of the arm, in [-1, 1]
    actions[:, 2:] = rng.normal(0, 0.05, (frames, 12))
    gain = 0.0 if failure else float(rng.uniform(0.4, 1.2))

    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    table = rng.uniform(0.45, 0.75, 3).astype(np.float32)
    texture = 0.06 * np.sin(2 * np.pi * (rng.uniform(2, 6) * xx + rng.uniform(1, 4) * yy))[..., None]
    real_bg = table + texture + 0.05 * (yy[..., None] - 0.5)
    box_colour = rng.uniform(0.1, 1.0, 3).astype(np.float32)
    real_box = _simulate(arm, box0, gain, size)
    real = _render(size, arm, real_box, real_bg, box_colour)

    sim_bg = np.broadcast_to(np.clip(table + 0.05, 0, 1), (size, size, 3)).astype(np.float32)
    clips = {}
    first_seed = 1 if failure else 0
    for k in range(seeds + first_seed):
        seed_gain = gain * float(np.exp(rng.uniform(-0.4, 0.4))) if k else gain
        if failure and k == 0:  # the failure's own seed-0 render is its observation
            clips[k] = real
            continue
        clips[k] = _render(size, arm, _simulate(arm, box0, seed_gain, size), sim_bg, box_colour * 0.9, shift=2)
    order = list(range(first_seed, first_seed + seeds))
    observation = clips.pop(0) if failure else real
    return Episode(f"synthetic-{'fail' if failure else 'ok'}-{index}", observation, actions,
                   {k: clips[k] for k in order}, order, failure, "grasp_cup")


def synthetic_episodes(count: int, frames: int = 40, size: int = 128, seeds: int = 10, failures: int = 0,
                       rng_seed: int = 0) -> list[Episode]:
    """`count` success episodes followed by `failures` synthesized failures."""
    return ([synthetic_episode(i, frames, size, seeds, False, rng_seed) for i in range(count)]
            + [synthetic_episode(count + i, frames, size, seeds, True, rng_seed) for i in range(failures)])



def micro_config(**overrides) -> PredictorConfig:
    """`MicroConfig` with overrides (tests: never checkpointed after every step)."""
    return replace(MicroConfig(), **{"checkpoint_every": 10_000, **overrides})
