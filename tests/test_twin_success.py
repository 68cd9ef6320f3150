"""The success filter judges seed 0 from the paper's inspection stills only, like the VLM judge."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from vptwin_rt.twin.success import inspection_fractions, still_indices, success_filter


def _cup_rollout(lift_frames: slice, n: int = 101, lift: float = 0.10) -> SimpleNamespace:
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 2] = 0.744
    pos[lift_frames, 0, 2] += lift
    quat = np.tile([1.0, 0, 0, 0], (n, 1, 1))
    return SimpleNamespace(names=["cup"], pos=pos, quat=quat)


def test_grasp_lift_seen_in_the_dense_mid_stills_is_accepted():
    assert still_indices(101, inspection_fractions("grasp_cup")) == [0, 50, 60, 70, 75, 80, 100]
    verdict = success_filter("grasp_cup", "green", _cup_rollout(slice(55, 85)))
    assert verdict.accepted, verdict.reason
    assert verdict.keyframes["at_70pct"].endswith("84.4")  # cup z in cm at the 70 % still


def test_lift_only_between_stills_is_invisible_to_the_judge():
    # Lifted from 20 % to 45 %: a trajectory check sees it, no inspection still does.
    verdict = success_filter("grasp_cup", "green", _cup_rollout(slice(20, 46)))
    assert not verdict.accepted and verdict.failure_mode == "not_lifted"
    assert verdict.trajectory_check.startswith("success")


def test_cup_left_in_the_air_fails():
    verdict = success_filter("grasp_cup", "green", _cup_rollout(slice(55, None)))
    assert not verdict.accepted and verdict.failure_mode == "not_placed"


def test_drawer_judged_at_0_50_100_percent():
    n = 91
    names = ["drawer", "drawer/cabinet"]
    pos = np.zeros((n, 2, 3))
    opening = np.interp(np.arange(n), [0, 30, 45, 60, 90], [0, 0.12, 0.12, 0.0, 0.0])
    pos[:, 0, 1] = -opening
    quat = np.tile([1.0, 0, 0, 0], (n, 2, 1))
    ok = success_filter("open_close_drawer", "default", SimpleNamespace(names=names, pos=pos, quat=quat))
    assert ok.accepted, ok.reason
    pos[:, 0, 1] = -np.interp(np.arange(n), [0, 10, 20, 30, 90], [0, 0.12, 0.12, 0.0, 0.0])  # open only early
    missed = success_filter("open_close_drawer", "default", SimpleNamespace(names=names, pos=pos, quat=quat))
    assert not missed.accepted and missed.failure_mode == "never_opened"
