"""The staged loop's mechanics with a scripted fake backend: refinement limit, first pass committed,
termination without execution, critic mode going on through failed substages."""

from __future__ import annotations

import numpy as np
import pytest

from tests.planner_notes import tiny_note
from vptwin_rt.planner.backend import Verdict
from vptwin_rt.planner.loop import MAX_REFINE, plan_staged
from vptwin_rt.planner.skills import SymbolicPlan, Waypoint
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.proxy_real import ProxyRealWorld


class ScriptedBackend:
    """Holds still for a round-dependent number of frames; passes where `passes[(substage, round)]` says so."""

    backend_id = "scripted-test"

    def __init__(self, passes: dict[tuple[int, int], bool], scores: dict[tuple[int, int], float] | None = None):
        self.passes, self.scores = passes, scores or {}
        self.calls: list[tuple[str, int, int]] = []

    def _plan(self, index: int, round_: int) -> SymbolicPlan:
        frames = 2 + round_  # chunk length identifies the round that was committed
        return SymbolicPlan(index, f"s{index}", round_, {"r": round_},
                            [Waypoint("hold", "HOLD", "right", 0.06, frames / 15.0)])

    def propose(self, request):
        self.calls.append(("propose", request.index, 0))
        return self._plan(request.index, 0)

    def judge(self, request):
        # the loop hands over the current substage's rollout in every seed and the predicted stills
        assert request.rollout.clips.shape[0] == 2 and request.stills is not None and len(request.stills) == 6
        key = (request.index, self._round)
        self.calls.append(("judge", *key))
        ok = self.passes.get(key, False)
        return Verdict(ok, ok, "" if ok else "not_lifted", f"scripted {key}", self.scores.get(key, 0.0))

    def refine(self, request):
        self.calls.append(("refine", request.propose.index, len(request.history)))
        return self._plan(request.propose.index, len(request.history))

    @property
    def _round(self) -> int:
        return sum(1 for c in self.calls if c[0] == "refine" and c[1] == self._stage)

    @property
    def _stage(self) -> int:
        return next(c[1] for c in reversed(self.calls) if c[0] == "propose")


@pytest.fixture(scope="module")
def scene():
    world = ProxyRealWorld(size=(48, 48))
    obs = world.reset(make_layout("grasp_cup", "center"), seed=3)
    world.close()
    return obs.frame, obs.joint_state, {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}


def _plan(scene, backend, tmp_path, critic=False):
    frame, q0, kin = scene
    return plan_staged(backend, load_predictor("sim-seed0"), "grasp_cup", "green", frame, q0, "t", 0,
                       tmp_path / "twins", critic=critic, seeds=2, size=frame.shape[:2], kin=kin,
                       note=tiny_note(names=("s0", "s1", "s2")))


def test_refinement_stops_after_three_rounds_and_nothing_executes(scene, tmp_path):
    backend = ScriptedBackend({})
    result = _plan(scene, backend, tmp_path)
    assert not result.accepted and result.actions is None
    assert [c for c in backend.calls if c[0] == "judge"] == [("judge", 0, r) for r in range(MAX_REFINE + 1)]
    assert sum(c[0] == "refine" for c in backend.calls) == MAX_REFINE
    assert result.failed_substages == ["s0"] and result.rejection.startswith("s0:")


def test_first_passing_candidate_is_committed(scene, tmp_path):
    backend = ScriptedBackend({(0, 1): True, (0, 2): True, (1, 0): True, (2, 0): True})
    result = _plan(scene, backend, tmp_path)
    assert result.accepted
    assert [(a.substage, a.round) for a in result.attempts] == [(0, 0), (0, 1), (1, 0), (2, 0)]
    assert len(result.actions) == (2 + 1) + 2 + 2  # substage 0 committed round 1 (3 frames)
    assert np.isfinite(result.actions).all() and result.actions.shape[1] == 14


def test_critic_mode_goes_on_with_the_best_ranked_candidate(scene, tmp_path):
    scores = {(1, r): s for r, s in enumerate([0.1, 0.2, 0.9, 0.3])}
    backend = ScriptedBackend({(0, 0): True, (2, 0): True}, scores)
    result = _plan(scene, backend, tmp_path, critic=True)
    assert not result.accepted and result.failed_substages == ["s1"]
    assert result.actions is not None
    assert len(result.actions) == 2 + (2 + 2) + 2  # substage 1 committed its round-2 candidate (4 frames)
    assert ("judge", 2, 0) in backend.calls  # planning continued after the failed substage


def test_simpacts_revision_moves_the_move_its_failure_names_by_the_measured_shortfall(scene, tmp_path):
    """SIMPACT as published revises the geometry from its verdict: a cup lifted too little raises the carry, one
    set down in the wrong place moves the set-down and the release there; the next move keeps its own target."""
    from vptwin_rt.planner.backend import (
        WHOLE_SKILL,
        OfflineBackend,
        ProposeRequest,
        RefineRequest,
        whole_skill_shortfall,
    )
    from vptwin_rt.planner.loop import initial_context
    from vptwin_rt.planner.twin import TwinRollouts
    from vptwin_rt.world.outcomes import PoseTrajectory

    frame, q0, kin = scene
    twin = TwinRollouts("t", "grasp_cup", "center", "green", 1, frame.shape[:2], tmp_path / "twins", q0)
    ctx = initial_context("grasp_cup", "green", "center", q0, twin, kin)
    twin.close()
    backend = OfflineBackend(kin)
    request = ProposeRequest(None, WHOLE_SKILL, ctx, frame, 0, task="lift it")
    plan = backend.propose(request)
    # the stills saw the cup rise 3 cm at most, and end 4 cm off to the side: the lift is 2 cm short
    pos = np.zeros((6, 1, 3))
    pos[:, 0, 2] = [0.0, 0.01, 0.03, 0.02, 0.0, 0.0]
    pos[-1, 0, :2] = [0.04, 0.0]
    seen = PoseTrajectory(["cup"], pos, np.tile([1.0, 0, 0, 0], (6, 1, 1)))
    short = whole_skill_shortfall("grasp_cup", ctx, "not_lifted", seen)
    assert short == pytest.approx([0.0, 0.0, 0.02])
    assert whole_skill_shortfall("grasp_cup", ctx, "misplaced", seen) == pytest.approx([-0.04, 0.0, 0.0])
    assert whole_skill_shortfall("grasp_cup", ctx, "tipped_over", seen) is None

    def revised(code, shortfall):
        verdict = Verdict(False, None, code, "sim stills: short", 0.5, shortfall)
        revision = backend.refine(RefineRequest(request, plan, verdict, [(plan, verdict)]))
        return {w.role: w.pos for w in revision.waypoints}

    before = {w.role: w.pos for w in plan.waypoints}
    lifted = revised("not_lifted", short)
    assert lifted["move_object"] == pytest.approx(before["move_object"] + np.array([0, 0, 0.02]))
    assert all(np.array_equal(lifted[r], before[r]) for r in ("to_object", "return_object", "release", "clear"))
    placed = revised("misplaced", [-0.04, 0.0, 0.0])
    for role in ("return_object", "release"):
        assert placed[role] == pytest.approx(before[role] + np.array([-0.04, 0, 0]))
    assert all(np.array_equal(placed[r], before[r]) for r in ("to_object", "move_object", "clear"))
