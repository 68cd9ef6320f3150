"""ACTION-IK reaches its waypoints (FK at each waypoint's last frame), with Cartesian vias of at most 2 cm;
and ROLLOUT from a snapshot equals replaying the committed prefix from the start."""

from __future__ import annotations

import numpy as np
import pytest

from vptwin_rt.planner.actionik import MAX_VIA_M, action_ik, cartesian_vias
from vptwin_rt.planner.loop import initial_context
from vptwin_rt.planner.notes import heading_frame
from vptwin_rt.planner.skills import Waypoint
from vptwin_rt.planner.twin import TwinRollouts
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig


@pytest.fixture(scope="module")
def kin():
    return {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}


def test_cartesian_vias_spacing_against_closed_form():
    start, end = np.zeros(3), np.array([0.05, -0.02, 0.03])
    vias = cartesian_vias(start, end)
    assert len(vias) == int(np.ceil(np.linalg.norm(end) / MAX_VIA_M))
    steps = np.linalg.norm(np.diff(np.vstack([start, vias]), axis=0), axis=1)
    assert steps.max() <= MAX_VIA_M + 1e-12 and np.allclose(vias[-1], end)


@pytest.mark.parametrize("family,slot", [("grasp_cup", "left"), ("grasp_cup", "far"), ("open_close_drawer", "center")])
def test_chunk_reaches_every_waypoint(family, slot, kin, tmp_path):
    q0 = rig.home_q14()
    twin = TwinRollouts("ik", family, slot, "", 1, (32, 32), tmp_path, q0)
    ctx = initial_context(family, "", slot, q0, twin, kin)
    twin.close()
    # a standoff then the contact point, at a reachable wrist pitch (what a derived reach substage writes)
    contact = np.asarray(ctx.extras["contact"], float)
    head = heading_frame(ctx.arm, ctx.object_start)[:2, 0]
    q6 = q0[7 * rig.ARMS.index(ctx.arm):7 * rig.ARMS.index(ctx.arm) + 6]
    rot = ikm.pitched_rotation(head, ikm.reachable_pitch(kin[ctx.arm], contact, head, q6, (40, 30, 20, 50))[0])
    standoff = contact - rot[:, 2] * 0.09 + [0, 0, 0.02]
    wps = [Waypoint("pre", "MOVE", ctx.arm, 0.08, 1.3, standoff, rot),
           Waypoint("contact", "MOVE", ctx.arm, 0.08, 0.9, contact, rot)]
    chunk = action_ik(wps, q0, kin)
    assert chunk.actions.shape == (sum(int(round(w.duration_s * 15)) for w in wps), 14)
    k = rig.ARMS.index(ctx.arm)
    for wp, end, vias in zip(wps, chunk.phase_ends, chunk.vias):
        pos, rot = kin[ctx.arm].fk(chunk.actions[end, 7 * k:7 * k + 6])
        assert np.linalg.norm(pos - wp.pos) < 2e-3, wp.role
        assert np.linalg.norm(rot - wp.rot) < 0.05, wp.role
        assert abs(chunk.actions[end, 7 * k + 6] - wp.jaw) < 1e-7  # exact to float32, an ActionChunk's precision
        assert np.linalg.norm(np.diff(vias, axis=0), axis=1).max(initial=0) <= MAX_VIA_M + 1e-9
    other = 7 * (1 - k)
    assert np.allclose(chunk.actions[:, other:other + 7], q0[other:other + 7])  # the other arm holds


def test_snapshot_rollout_equals_replay_from_start(tmp_path):
    q0 = rig.home_q14()
    rng = np.random.default_rng(0)
    prefix = q0 + np.r_[np.zeros(7), rng.normal(0, 0.05, (6,)), 0.0] * np.linspace(0, 1, 8)[:, None]
    candidate = np.tile(prefix[-1], (5, 1))
    twin = TwinRollouts("snap", "grasp_cup", "right", "", 2, (32, 32), tmp_path, q0)
    twin.commit(twin.rollout(prefix))
    resumed = twin.rollout(candidate)
    twin.close()
    fresh = TwinRollouts("snap", "grasp_cup", "right", "", 2, (32, 32), tmp_path, q0)
    whole = fresh.rollout(np.vstack([prefix, candidate]))
    fresh.close()
    assert np.allclose(resumed.pos, whole.pos[len(prefix):], atol=1e-12)
    assert np.array_equal(resumed.clips, whole.clips[:, len(prefix):])
