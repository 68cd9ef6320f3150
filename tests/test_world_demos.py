"""Scripted demonstrations succeed on the proxy-real world from every listed placement (most seeded trials)."""

import numpy as np
import pytest

from vptwin_rt.world.demos import MAX_CORRECTIONS, plan_demo, run_demo
from vptwin_rt.world.families import FAMILIES, assign_splits, episode_schedule, make_layout
from vptwin_rt.world.outcomes import PoseTrajectory
from vptwin_rt.world.proxy_real import ProxyRealWorld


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


# the towel's demonstrations simulate the cloth (~25 s): out of the fast lane
@pytest.mark.parametrize("family", ["grasp_cup", "open_close_drawer",
                                    pytest.param("wipe_table", marks=pytest.mark.slow), "place_cube_drawer"])
def test_rigid_and_towel_demos_succeed(family):
    rate, failures = _rate(family, range(2) if family != "place_cube_drawer" else range(1))
    assert rate >= 0.7, failures


def test_wipe_strokes_no_longer_fold_the_pack_onto_the_fingers():
    # with +-1.5 cm press spots, 4-5.6 cm strokes and up to 11 mm deep presses these three left-slot seeds
    # folded the pack's edge up onto the fingers and carried it 4-9 cm off the table
    for seed in (2, 8, 10):
        ep = run_demo("wipe_table", "left", seed=seed, size=32)
        assert ep.outcome.success, f"seed {seed}: {ep.outcome.reason}"


@pytest.mark.slow
def test_pickup_cup_cloth_demo_succeeds():
    rate, failures = _rate("pickup_cup_cloth", range(1))
    assert rate >= 0.6, failures


@pytest.mark.slow
def test_remove_cloth_demo_succeeds():
    rate, failures = _rate("remove_cloth", range(1))
    assert rate >= 0.6, failures


@pytest.mark.slow
def test_remove_cloth_without_the_drag_is_rejected():
    # the same episode with the arms held at their first action: the cloth stays on the cup
    # (the hook holds the operator's fixes too, so each of them is tried and the episode is still rejected)
    ep = run_demo("remove_cloth", "center", seed=0, size=32, action_hook=lambda a: np.repeat(a[:1], len(a), axis=0))
    assert not ep.outcome.success
    assert ep.outcome.failure_mode == "still_covered"
    assert ep.corrections == MAX_CORRECTIONS


@pytest.mark.slow
def test_cloth_drag_now_holds_the_seeds_where_the_finger_slid_over_the_sheet():
    # commanded 3 mm over the table, the pressing corner sat on it (the servos droop 5-7 mm there) with the cloth
    # pushed out from under it; on these seeds neither stroke took the sheet off the cup (still_covered)
    for placement, seed in (("center", 5), ("right", 7), ("right", 9)):
        ep = run_demo("remove_cloth", placement, seed=seed, size=32)
        assert ep.outcome.success, f"{placement} seed {seed}: {ep.outcome.reason}"


@pytest.mark.slow
def test_a_sheet_left_on_the_cup_gets_one_more_stroke():
    # on this seed the finger slipped partway through both strokes (the sheet moved 14 cm): the operator sees
    # the cup still covered and drags once more, in the same episode, after the unchanged plan
    ep = run_demo("remove_cloth", "center", seed=301, size=32)
    assert ep.outcome.success, ep.outcome.reason
    # one stroke more or two: how far the sheet slips depends on floating-point detail of the installed numpy /
    # MuJoCo (docs/world.md; 2026-12-24's fresh environment needed both), the fix must run at least once
    assert 1 <= ep.corrections <= MAX_CORRECTIONS
    world = ProxyRealWorld(size=(32, 32))
    layout = make_layout("remove_cloth", "center", ep.variant)
    obs = world.reset(layout, seed=301)
    planned, _ = plan_demo(layout, PoseTrajectory.from_samples([obs.object_poses]), obs.joint_state, 301)
    world.close()
    assert len(ep.actions) > len(planned) + 60  # about 5 s of stroke at 15 Hz
    np.testing.assert_array_equal(ep.actions[: len(planned)], planned)


def test_servo_droop_predicts_where_a_held_arm_settles():
    from vptwin_rt.world import ik as ikm
    from vptwin_rt.world import rig
    from vptwin_rt.world.sim import Simulator

    sim = Simulator.from_objects([], size=(16, 16))
    kin = ikm.ArmKinematics("left")
    target = np.array([-0.35, 0.0, rig.TABLE_TOP_Z + 0.10])  # beside the left slot, as remove_cloth reaches
    heading = target[:2] - np.asarray(rig.ARM_BASES["left"][:2])
    res = ikm.solve(kin, ikm.pitched_rotation(heading, 80), target, rig.HOME_Q)
    assert res.ok
    q = res.q
    q14 = rig.home_q14()
    q14[:6] = q
    sim.reset(q14)
    for _ in range(45):  # 3 s holding q
        sim.step(q14)
    settled = sim.tcp_pose("left")[0]
    droop = kin.servo_droop(q)
    assert droop[2] < -0.003  # millimetres, not negligible
    np.testing.assert_allclose(settled, kin.fk(q)[0] + droop, atol=0.001)
    sim.close()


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
    for variant in {v for _, v in keys}:  # counts are fixed within each variant
        group = [s for (_, v), s in zip(keys, splits) if v == variant]
        assert group.count("val") == round(len(group) * val / (train + val + test))
        assert group.count("test") == round(len(group) * test / (train + val + test))
    small = assign_splits("grasp_cup", episode_schedule("grasp_cup", 30))
    assert small.count("test") == 4 and small.count("val") == 4  # ~7 episodes per variant already split
