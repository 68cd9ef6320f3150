"""Failure-perturbation sampler rules (Appendix "Fail-dest construction") over many draws with fixed seeds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from vptwin_rt.errors import VPTwinError
from vptwin_rt.twin import failures as F

N = 4000


def demo_actions(n: int = 90, arm: str = "right", start_open: bool = False) -> np.ndarray:
    """A synthetic demonstration: the active arm sweeps its joints; gripper closed -> open (t=20) -> closed (t=40)
    -> open (t=60), the passive arm nearly still."""
    a = np.zeros((n, 14))
    t = np.linspace(0, 1, n)
    s = F.ARM_SLICES[arm]
    a[:, s] = np.outer(np.sin(np.pi * t), [0.5, 0.4, -0.6, 0.2, 0.3, 0.1])
    other = F.ARM_SLICES["left" if arm == "right" else "right"]
    a[:, other] = 0.01 * t[:, None]
    g = np.full(n, 0.0 if not start_open else 0.07)
    g[20:40] = 0.07
    g[40:60] = 0.0
    g[60:] = 0.07
    if start_open:
        g[:40] = 0.07
    a[:, F.GRIPPER_INDEX[arm]] = g
    return a


def test_axis_sign_probabilities():
    rng = np.random.default_rng(1)
    signs = np.array([F.sample_signs(rng) for _ in range(N)])
    sx, sy, sz = signs.T
    assert not np.any((sx == 1) & (sz == 1))  # the forbidden combination is rewritten
    # Pr(s_x=-1) = 0.7 + Pr(s_x=+1, s_z=+1) = 0.7 + 0.3 * 0.3 after the rewrite; s_y, s_z untouched.
    assert stats.binomtest(int((sx == -1).sum()), N, 0.79).pvalue > 0.01
    assert stats.binomtest(int((sy == 1).sum()), N, 0.7).pvalue > 0.01
    assert stats.binomtest(int((sz == -1).sum()), N, 0.7).pvalue > 0.01


def test_plan_distributions():
    rng = np.random.default_rng(2)
    actions = demo_actions()
    plans = [F.sample_plan("grasp", actions, rng) for _ in range(1500)]
    scale = np.array([p.scale for p in plans])
    amp = np.array([p.wander_amplitude_m for p in plans])
    period = np.array([p.wander_period_frames for p in plans])
    assert stats.kstest(scale, stats.uniform(0.75, 0.5).cdf).pvalue > 0.01
    assert stats.kstest(amp, stats.uniform(0.02, 0.04).cdf).pvalue > 0.01
    assert stats.kstest(period, stats.uniform(12, 16).cdf).pvalue > 0.01
    modes = [p.gripper_mode for p in plans]
    counts = [modes.count(m) for m in F.GRIPPER_MODES]
    expected = [len(plans) * p for p in F.GRIPPER_MODE_PROBS]
    assert stats.chisquare(counts, expected).pvalue > 0.01
    toggles = [p for p in plans if p.gripper_mode == "toggling"]
    for p in toggles:
        assert all(6 <= k <= 16 for k in p.toggle_intervals)
        assert sum(p.toggle_intervals) >= len(actions) - p.onset
    lengths = np.concatenate([p.toggle_intervals for p in toggles])
    assert set(np.unique(lengths)) == set(range(6, 17))
    assert all(np.isclose(np.linalg.norm(p.wander_direction), 1.0) for p in plans)
    assert not any(p.hold_other_arm for p in plans)  # only drawer modes hold the other arm
    drawer = [F.sample_plan("never_open", actions, rng).hold_other_arm for _ in range(400)]
    assert 0 < sum(drawer) < len(drawer)


def test_onset_rules():
    a = demo_actions()
    assert F.active_arm(a) == "right"
    assert F.onset_frame("grasp", a, "right") == 20 - 5  # five frames before the first opening
    assert F.onset_frame("never_open", a, "right") == 15
    assert F.onset_frame("fail_close", a, "right") == 60 + 5  # five frames after the release following the close
    left = demo_actions(arm="left")
    assert F.active_arm(left) == "left" and F.onset_frame("fail_close", left, "left") == 65
    with pytest.raises(VPTwinError, match="mode"):
        F.onset_frame("juggle", a, "right")
    still = np.zeros((50, 14))
    with pytest.raises(VPTwinError, match="never closes"):
        F.onset_frame("fail_close", still, "right")


def approach_to_hover(n: int = 90) -> np.ndarray:
    """A demonstration that starts open (closes at 40) whose fingertip, read as the first three joints of the
    right arm, starts 5 cm from the grasp point, swings out (beyond 12 cm from frame 5), reaches a hover 10 cm
    above it at frame 25, descends from frame 30 and is at the grasp point from 38 on."""
    a = demo_actions(n, start_open=True)
    grasp = np.array([0.0, 0.3, 0.0])
    tip = np.tile(grasp, (n, 1))
    tip[:5, 0] += np.linspace(0.05, 0.10, 5)
    tip[5:25, 0] += 0.13 + 0.3 * np.sin(np.linspace(0, np.pi, 20))
    tip[25:30, 2] += 0.10
    tip[30:38, 2] += np.linspace(0.10, 0.0, 8)
    a[:, 7:10] = tip
    return a


def test_an_open_start_perturbs_from_the_pregrasp_arrival_not_the_first_motion():
    a = approach_to_hover()
    fk = lambda arm, q: q[:3]  # noqa: E731
    opens, closes = F.crossings(a[:, F.GRIPPER_INDEX["right"]])
    assert closes[0] == 40 and not [t for t in opens if t < 40]  # open from the start
    # Within 12 cm to stay from frame 25 (the start, 5 cm away, does not count: the arm leaves again).
    assert F.onset_frame("grasp", a, "right", fk) == 25 - 5
    assert F.onset_frame("never_open", a, "right", fk) == 20
    assert F.sample_plan("grasp", a, np.random.default_rng(0), fk).onset == 20
    with pytest.raises(VPTwinError, match="needs kinematics"):
        F.onset_frame("grasp", a, "right")
    never = a.copy()
    never[:, F.GRIPPER_INDEX["right"]] = 0.07
    with pytest.raises(VPTwinError, match="neither opens nor closes"):
        F.onset_frame("grasp", never, "right", fk)


def test_a_failure_counts_as_shown_only_when_a_frame_after_the_onset_changes():
    still = np.full((30, 16, 16, 3), 90, dtype=np.uint8)
    assert not F.shows_motion(still, 5)
    moved = still.copy()
    moved[20:, 4:12, 4:12] = 200  # an arm-sized patch (a quarter of the frame) enters at frame 20
    assert F.shows_motion(moved, 5)
    assert not F.shows_motion(moved, 25)  # it entered before the onset and then stood still
    faint = still.copy()
    faint[20:] += 3  # render noise of a few levels everywhere is not motion (MSE 9)
    assert not F.shows_motion(faint, 5)
    assert not F.shows_motion(moved, 29)  # nothing after the last frame


def test_fingertip_perturbation_and_box():
    rng = np.random.default_rng(3)
    n = 80
    tip = np.c_[np.linspace(0.0, 0.1, n), np.linspace(-0.2, 0.0, n), np.linspace(0.3, 0.05, n)]
    plan = F.sample_plan("grasp", demo_actions(n), rng)
    out = F.perturb_fingertip(tip, plan)
    t0 = plan.onset
    np.testing.assert_array_equal(out[: t0 + 1], tip[: t0 + 1])  # untouched up to and at onset (continuous start)
    wander = out - (tip[t0] + (tip - tip[t0]) * np.array(plan.signs) * plan.scale)
    # The residual is exactly the sinusoid along the plan's direction, amplitude bounded by the plan's.
    assert np.abs(wander[t0:]).max() <= plan.wander_amplitude_m + 1e-12
    tau = np.arange(n - t0)
    np.testing.assert_allclose(
        wander[t0:], plan.wander_amplitude_m * np.sin(2 * np.pi * tau / plan.wander_period_frames)[:, None]
        * np.array(plan.wander_direction), atol=1e-12,
    )
    lo, hi = F.fingertip_box(tip)  # the rig's floor is z = 0: the paper's box applies as written
    np.testing.assert_allclose(lo, [-0.22, -0.28, 0.78])
    np.testing.assert_allclose(hi, [0.22, 0.08, 1.28])
    lo2, _ = F.fingertip_box(tip, floor_z_m=-0.744)  # a frame with its origin on the tabletop
    np.testing.assert_allclose(lo2[2], 0.78 - 0.744)


def test_gripper_modes():
    g = np.r_[np.zeros(10), np.full(10, 0.07), np.zeros(20)]
    base = F.sample_plan("grasp", demo_actions(40), np.random.default_rng(0))

    def plan(mode, intervals=()):
        return F.FailurePlan(**{**base.__dict__, "onset": 5, "gripper_mode": mode, "toggle_intervals": intervals})

    np.testing.assert_allclose(F.perturb_gripper(g, plan("inversion"), 0.07, 0.0)[5:], 0.07 - g[5:])
    assert np.all(F.perturb_gripper(g, plan("held_open"), 0.07, 0.0)[5:] == 0.07)
    assert np.all(F.perturb_gripper(g, plan("held_closed"), 0.07, 0.0)[5:] == 0.0)
    tog = F.perturb_gripper(g, plan("toggling", (6, 16, 13)), 0.07, 0.0)
    np.testing.assert_array_equal(tog[:5], g[:5])
    np.testing.assert_array_equal(tog[5:11], 0.07)  # closed at onset -> opens first
    np.testing.assert_array_equal(tog[11:27], 0.0)
    np.testing.assert_array_equal(tog[27:], 0.07)


def test_apply_plan_clips_to_box_and_limits():
    """With a linear 'arm' (tip = A q) the IK is exact, so clipping shows directly in the result."""
    A = np.array([[0.3, 0, 0, 0, 0, 0], [0, 0.3, 0, 0, 0, 0], [0, 0, 0.3, 0, 0, 0]])

    def fk(arm, q):
        return A @ q + np.array([0.0, -0.1, 0.9])

    def ik(arm, t, xyz, q_init):
        q = q_init.copy()
        q[:3] = (xyz - np.array([0.0, -0.1, 0.9])) / 0.3
        return q

    actions = demo_actions()
    limits = (np.full(6, -0.3), np.full(6, 0.3))
    for seed in range(20):
        plan = F.sample_plan("grasp", actions, np.random.default_rng(seed))
        out, target = F.apply_plan(actions, plan, fk, ik, limits, (0.0, 0.07))
        t0 = plan.onset
        np.testing.assert_array_equal(out[:t0], actions[:t0])
        assert np.all(out[:, 7:13] >= -0.3 - 1e-12) and np.all(out[:, 7:13] <= 0.3 + 1e-12)
        lo, hi = F.fingertip_box(np.stack([fk("right", q) for q in actions[:, 7:13]]))
        assert np.all(target >= lo - 1e-12) and np.all(target <= hi + 1e-12)
        assert np.all((out[:, 13] >= 0.0) & (out[:, 13] <= 0.07))
        np.testing.assert_array_equal(out[:, :7], actions[:, :7])  # grasp never holds/changes the passive arm
    plans = (F.sample_plan("fail_close", actions, np.random.default_rng(s)) for s in range(50))
    drawer = next(p for p in plans if p.hold_other_arm)
    out, _ = F.apply_plan(actions, drawer, fk, ik, limits, (0.0, 0.07))
    assert np.all(out[drawer.onset :, :7] == actions[drawer.onset, :7])
