"""The planner's rollout engine at run time: `TwinRollouts`' interface, with every rollout computed by the sim
pool. The committed prefix lives here (the worker replays it from the start state: MuJoCo is deterministic)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import topics
from vptwin_rt.planner.twin import Rollout
from vptwin_rt.runtime.client import SIM, RuntimeClient
from vptwin_rt.runtime.services import state_arrays
from vptwin_rt.twin import author as A
from vptwin_rt.world import objects as O


@dataclass
class RemoteRollout(Rollout):
    actions: np.ndarray | None = None  # what was rolled out (the prefix grows by it on commit)


class RemoteTwin:
    def __init__(self, client: RuntimeClient, trial_id: str, family: str, placement: str, variant: str, seeds: int,
                 size: tuple[int, int], twin_dir: Path, q0: np.ndarray, node: str = SIM) -> None:
        self.client, self.node = client, node
        self.args = (trial_id, family, placement, variant)
        self.seed_ids, self.size, self.q0 = list(range(seeds)), size, np.asarray(q0, float)
        self.objects = A.catalog_plan(trial_id, family, placement, variant).seed(0)[1]  # geometry only, no sim
        self._prefix: list[np.ndarray] = []

    @property
    def drawer(self) -> O.Drawer | None:
        return next((o for o in self.objects if isinstance(o, O.Drawer)), None)

    def _prefix_actions(self) -> np.ndarray | None:
        return np.concatenate(self._prefix) if self._prefix else None

    def rollout(self, actions: np.ndarray, seeds: list[int] | None = None, render: bool = True) -> RemoteRollout:
        seeds = self.seed_ids if seeds is None else seeds
        ids, clips, st = self.client.rollout(*self.args, seeds, self.size, self.q0, self._prefix_actions(), actions,
                                             render, node=self.node)
        return RemoteRollout(clips=clips, seed_ids=ids, end_states=[], actions=np.asarray(actions, np.float32),
                             **state_arrays(st))

    def initial_object_poses(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        hold = np.tile(self.q0, (1, 1)).reshape(1, topics.ACTION_DIM)
        roll = self.rollout(hold, render=False)  # all seeds, so the worker builds the trial's twin once
        return roll.names, roll.pos[0], roll.quat[0]

    def commit(self, rollout: RemoteRollout) -> None:
        self._prefix.append(rollout.actions)

    def close(self) -> None:
        pass
