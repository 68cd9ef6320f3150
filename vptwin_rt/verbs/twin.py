"""`vptwin rollouts` (the rollout bank) and `vptwin failures` (counterfactual failure episodes)."""

from __future__ import annotations

import json
from pathlib import Path

from vptwin_rt.cli import verb
from vptwin_rt.config.twin import FailuresConfig, RolloutsConfig


@verb("rollouts", help="Build the rollout bank: randomized twin rollouts of each episode's recorded actions",
      config=RolloutsConfig)
def rollouts(c: RolloutsConfig) -> int:
    from vptwin_rt.twin.bank import build_banks  # lazy: cv2, mujoco, pxr

    results = build_banks(c.episode_logs(), c.setting, seeds=c.seeds, workers=c.workers, overwrite=c.overwrite,
                          ray=c.ray, parser=c.scene_parser())
    for r in results:
        if c.json:
            print(json.dumps({"path": str(r.path), "skipped": r.skipped, "accepted": r.accepted,
                              "reason": r.reason}))
        else:
            state = "exists, skipped" if r.skipped else ("accepted" if r.accepted else "rejected")
            print(f"{r.path}: {state}{' - ' + r.reason if r.reason else ''}")
    return 0


@verb("failures", help="Synthesize counterfactual failure episodes (grasp, drawer never-open / fail-close)",
      config=FailuresConfig)
def failures(c: FailuresConfig) -> int:
    from vptwin_rt.twin.synth import synthesize  # lazy: cv2, mujoco, pxr

    results = synthesize(c.episode_logs(), Path(c.out), setting=c.setting, modes=c.mode_list(),
                         attempts=c.attempts, workers=c.workers, overwrite=c.overwrite)
    for r in results:
        if c.json:
            print(json.dumps({"source": str(r.source), "mode": r.mode, "path": str(r.path) if r.path else None,
                              "attempts": r.attempts, "reason": r.reason}))
        else:
            print(f"{r.source} [{r.mode}]: {r.path or 'none'} ({r.attempts} plans) - {r.reason}")
    return 0
