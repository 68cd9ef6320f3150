"""ROLLOUT-PREFIX in the twin: the committed prefix followed by a candidate chunk, under seeds 0..K-1.

The twin is the measured-catalog twin of the reconstructed slot (`twin.author`), one UsdPhysics stage per seed.
Instead of replaying the committed prefix from s0 for every candidate, each seed's full MuJoCo integration state
is snapshot after the prefix is committed and restored before a candidate: MuJoCo is deterministic, so this is
the same rollout (tests/test_planner_twin.py checks it) at a fraction of the cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from vptwin_rt.twin import author as A
from vptwin_rt.world import objects as O
from vptwin_rt.world import rig

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass
class Rollout:
    """One candidate in every seed: clips are time-aligned with the chunk (frame i before action i, plus the
    frame after the last action), so T = N + 1."""

    clips: np.ndarray  # (K, T, H, W, 3) uint8
    seed_ids: list[int]
    names: list[str]  # seed-0 object pose names
    pos: np.ndarray  # (T, n, 3) seed 0
    quat: np.ndarray  # (T, n, 4)
    tcp: dict[str, np.ndarray]  # arm -> (T, 3) seed-0 TCP positions
    opening: np.ndarray | None  # (T,) seed-0 drawer opening, or None
    end_states: list[np.ndarray]  # per seed, MuJoCo state after the chunk
    end_q: np.ndarray  # (14,) seed-0 joint state after the chunk
    seed_pos: np.ndarray | None = None  # (K, T, n, 3) object positions in every seed (names as seed 0's)
    seed_quat: np.ndarray | None = None  # (K, T, n, 4)


def _get_state(sim) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(sim.model, _STATE))
    mujoco.mj_getState(sim.model, sim.data, out, _STATE)
    return out


def _set_state(sim, state: np.ndarray) -> None:
    mujoco.mj_setState(sim.model, sim.data, state, _STATE)
    mujoco.mj_forward(sim.model, sim.data)


class TwinRollouts:
    def __init__(self, trial_id: str, family: str, placement: str, variant: str, seeds: int,
                 size: tuple[int, int], twin_dir: Path, q0: np.ndarray):
        plan = A.catalog_plan(trial_id, family, placement, variant)
        twin_dir.mkdir(parents=True, exist_ok=True)
        self.seed_ids = list(range(seeds))
        self.objects = plan.seed(0)[1]
        self.usd: dict[int, str] = {}
        self.sims = []
        for k in self.seed_ids:
            _, path, sha = A.author_seed(plan, k, twin_dir)
            self.usd[k] = sha
            self.sims.append(A.simulator_from_stage(path, size))
        for sim in self.sims:
            sim.reset(q0)
        self.committed = [_get_state(sim) for sim in self.sims]

    def initial_object_poses(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Seed 0's object poses before any rollout (names, positions, wxyz quaternions)."""
        return self.sims[0].object_poses()

    @property
    def drawer(self) -> O.Drawer | None:
        return next((o for o in self.objects if isinstance(o, O.Drawer)), None)

    def observe(self, sim) -> tuple[list[str], np.ndarray, np.ndarray, dict[str, np.ndarray], float | None]:
        names, pos, quat = sim.object_poses()
        tcp = {arm: sim.tcp_pose(arm)[0] for arm in rig.ARMS}
        opening = sim.drawer_opening() if self.drawer is not None else None
        return names, pos.copy(), quat.copy(), tcp, opening

    def rollout(self, actions: np.ndarray, seeds: list[int] | None = None, render: bool = True) -> Rollout:
        """Run `actions` after the committed prefix in each seed (restoring the prefix state first)."""
        seeds = self.seed_ids if seeds is None else seeds
        clips, end_states, seed_pos, seed_quat = [], [], [], []
        rec: dict = {}
        end_q = None
        for k in seeds:
            sim = self.sims[k]
            _set_state(sim, self.committed[k])
            frames, poses, track = [], [], []
            for i in range(len(actions) + 1):
                if render:
                    frames.append(sim.render())
                if k == seeds[0]:
                    poses.append(self.observe(sim))
                _, p, q = sim.object_poses()  # every seed's objects: the bank's own outcome (a bank vote)
                track.append((p.copy(), q.copy()))
                if i < len(actions):
                    sim.step(actions[i])
            seed_pos.append(np.stack([t[0] for t in track]))
            seed_quat.append(np.stack([t[1] for t in track]))
            end_states.append(_get_state(sim))
            if render:
                clips.append(np.stack(frames))
            if k == seeds[0]:
                rec = {"names": poses[0][0], "pos": np.stack([p[1] for p in poses]),
                       "quat": np.stack([p[2] for p in poses]),
                       "tcp": {arm: np.stack([p[3][arm] for p in poses]) for arm in rig.ARMS},
                       "opening": None if poses[0][4] is None else np.array([p[4] for p in poses])}
                end_q = sim.joint_state()
        clip_arr = np.stack(clips) if clips else np.zeros((0,), np.uint8)
        return Rollout(clip_arr, list(seeds), end_states=end_states, end_q=end_q, seed_pos=np.stack(seed_pos),
                       seed_quat=np.stack(seed_quat), **rec)

    def render_current(self) -> np.ndarray:
        """One seed-0 frame of the committed state (what PROPOSE is shown next to the current image)."""
        _set_state(self.sims[0], self.committed[0])
        return self.sims[0].render()

    def commit(self, rollout: Rollout) -> None:
        for k, state in zip(rollout.seed_ids, rollout.end_states):
            self.committed[k] = state

    def close(self) -> None:
        for sim in self.sims:
            sim.close()
