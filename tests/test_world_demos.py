"""Scripted demonstrations succeed on the proxy-real world from every listed placement (most seeded trials)."""

import numpy as np
import pytest

from vptwin_rt.world.demos import run_demo
from vptwin_rt.world.families import FAMILIES, assign_splits, episode_schedule


def _rate(family: str, seeds: range) -> tuple[float, list[str]]:
    fam = FAMILIES[family]
    results, failures = [], []
    for placement in fam.placements:
        for s in seeds:
            variant = fam.variants[s % len(fam.variants)]
            ep = run_demo(family, placement, variant, seed=s, size=32)
            results.append(ep.outcome.success)
            if not ep.outcome.success:
                failures.append(f"{placement}/{variant}/s{s}: {ep.outcome.reason}")
    return float(np.mean(results)), failures


@pytest.mark.parametrize("family", ["grasp_cup", "open_close_drawer", "wipe_table", "place_cube_drawer"])
def test_rigid_and_towel_demos_succeed(family):
    rate, failures = _rate(family, range(2) if family != "place_cube_drawer" else range(1))
    assert rate >= 0.7, failures


@pytest.mark.slow
def test_pickup_cup_cloth_demo_succeeds():
    rate, failures = _rate("pickup_cup_cloth", range(1))
    assert rate >= 0.6, failures


@pytest.mark.slow
@pytest.mark.xfail(reason="the scripted cloth pinch does not yet grip the 11x12 cloth; see docs/world.md", strict=False)
def test_remove_cloth_demo_succeeds():
    rate, failures = _rate("remove_cloth", range(1))
    assert rate >= 0.6, failures


def test_same_seed_same_episode():
    a = run_demo("grasp_cup", "near", "blue", seed=7, size=32)
    b = run_demo("grasp_cup", "near", "blue", seed=7, size=32)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.poses.pos, b.poses.pos)
    c = run_demo("grasp_cup", "near", "blue", seed=8, size=32)
    assert not np.array_equal(a.actions, c.actions)  # the operator varies with the seed
    assert a.true_objects[0].mass != c.true_objects[0].mass  # and so does the hidden physics


def test_splits_follow_the_paper_proportions():
    keys = episode_schedule("grasp_cup", 400)
    splits = assign_splits("grasp_cup", keys)
    assert splits == assign_splits("grasp_cup", keys)
    counts = {s: splits.count(s) for s in ("train", "val", "test")}
    train, val, test = FAMILIES["grasp_cup"].split_counts
    assert counts["val"] / 400 == pytest.approx(val / (train + val + test), abs=0.02)
    assert counts["test"] / 400 == pytest.approx(test / (train + val + test), abs=0.02)
    for key in set(keys):  # counts are fixed within each variant group
        group = [s for k, s in zip(keys, splits) if k == key]
        assert group.count("val") == round(len(group) * val / (train + val + test))
