"""The motion note and six substages derived from recorded demonstrations; a proposer that re-anchors them on the
scene (no per-family metres in planner code); REFINE moving only on feedback; VPTwin mode refusing to run without
a trained checkpoint."""

from __future__ import annotations

import ast
import copy
import json
from pathlib import Path

import numpy as np
import pytest

from replay import open_log
from vptwin_rt.cli import main
from vptwin_rt.planner import derive as D
from vptwin_rt.planner.backend import OfflineBackend, ProposeRequest, RefineRequest, Verdict
from vptwin_rt.planner.skills import SceneContext
from vptwin_rt.twin.demo_logs import record_demo
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig

ROOT = Path(__file__).resolve().parents[1]
DEMOS = [("grasp_cup", "left", "green", 1), ("grasp_cup", "center", "green", 2),
         ("open_close_drawer", "center", "default", 1)]


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    for family, placement, variant, seed in DEMOS:
        record_demo(out / f"{family}-{placement}-{seed}.mcap", family, placement, variant, seed=seed, size=32)
    return out


@pytest.fixture(scope="module")
def kin():
    return {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}


def _jaw_events(path: Path) -> tuple[int, int]:
    """First frame the logged jaw command starts closing, and the first after it that it starts opening."""
    with open_log(path) as log:
        _, actions = log.actions()
    arm = D.acting_arm(actions)
    jaw = actions[:, 7 * rig.ARMS.index(arm) + 6].astype(float)
    d = np.diff(jaw)
    close = int(np.flatnonzero(d < -1e-6)[0])
    opening = int(close + np.flatnonzero(d[close:] > 1e-6)[0])
    return close, opening


@pytest.mark.parametrize("family", ["grasp_cup", "open_close_drawer"])
def test_six_substages_in_order_with_the_logged_gripper_timing(family, demo_dir):
    # catches: substages that are not six, not in the skill's order, or cut at fixed times instead of the
    # demonstration's own jaw events; a cache that does not round-trip
    note = D.derive_note(demo_dir, family, use_cache=False)
    assert len(note.substages) == 6
    names = [s.name for s in note.substages]
    assert names[0] == "reach_standoff" and names[1] == "approach" and names[4:] == ["release", "withdraw"]
    assert names[2] == ("grip_lift" if family == "grasp_cup" else "grip_pull")
    assert [s.test.kind for s in note.substages] == ["hand_at", "hand_at", "object_moved", "object_at", "released",
                                                    "withdrawn"]
    for s in note.substages:
        assert s.primitives and s.waypoints and all(w.primitive in s.primitives for w in s.waypoints)
    assert "GRIP" in note.substages[2].primitives and note.substages[4].primitives == ("RELEASE",)
    for demo in note.demos:
        close, opening = _jaw_events(demo_dir / demo.episode)
        frames = demo.substage_frames
        assert abs(frames[2][0] - close) <= 1 and abs(frames[4][0] - opening) <= 1
        assert all(a[1] == b[0] for a, b in zip(frames, frames[1:]))  # contiguous, in order
        assert len(demo.strip) == 21 and demo.strip[0] == 0
    cached = json.loads((demo_dir / D.CACHE_DIR / f"motion-{family}.json").read_text())
    assert cached["format"] == D.FORMAT and D.derive_note(demo_dir, family) == note


def _literals(path: Path, functions: set[str] | None = None) -> set[float]:
    tree = ast.parse(path.read_text())
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name in functions] if functions \
        else [tree]
    return {float(c.value) for n in nodes for c in ast.walk(n)
            if isinstance(c, ast.Constant) and isinstance(c.value, float)}


def test_no_demonstration_metres_in_the_planner_code():
    # catches: nominal positions / offsets of the scripted demonstrations written into the planner (the old
    # notes.py held the grasp height 0.045, the lift 0.095, the standoffs 0.10 / 0.08, the push 0.012, ...)
    script = ROOT / "vptwin_rt/world/demos.py"
    metres = {v for v in _literals(script, {"script_grasp_cup", "_drawer_open_close", "script_open_close_drawer"})
              if 0.0 < v < 0.2}
    assert {0.045, 0.095, 0.10, 0.08, 0.115, 0.012} <= metres  # the scan sees the script's numbers
    # (actionik's 2 cm via spacing is the paper's executor, the same for every family; it is not scanned)
    for name in ("notes", "skills", "backend", "derive", "loop"):
        found = _literals(ROOT / f"vptwin_rt/planner/{name}.py") & metres
        assert not found, f"planner/{name}.py spells demonstration metres {sorted(found)}"


def _context(demo, start: np.ndarray, q0: np.ndarray, kin) -> SceneContext:
    tcp = {arm: kin[arm].fk(q0[7 * k:7 * k + 6])[0] for k, arm in enumerate(rig.ARMS)}
    return SceneContext("grasp_cup", demo.variant, demo.placement, start[:2].copy(), q0.copy(), tcp, start.copy(),
                        start.copy(), arm=demo.arm)


def test_moving_the_object_moves_the_proposed_grasp_by_the_same_amount(demo_dir, kin):
    # catches: a proposer that writes fixed positions instead of re-anchoring the demonstration on the object
    note = D.derive_note(demo_dir, "grasp_cup")
    demo = next(d for d in note.demos if d.placement == "left")
    q0 = rig.home_q14()
    start = np.asarray(demo.object_start, float)
    backend = OfflineBackend(kin)
    shift = np.array([0.03, -0.02, 0.0])
    plans = []
    for where in (start, start + shift):
        ctx = _context(demo, where, q0, kin)
        plans.append(backend.propose(ProposeRequest(note, 1, ctx, np.zeros((8, 8, 3), np.uint8), 5, demo)))
    grasp = [next(w.pos for w in reversed(p.waypoints) if w.primitive == "MOVE") for p in plans]
    assert np.linalg.norm(grasp[1] - grasp[0] - shift) < 2e-3  # the heading frame turns a little with the cup
    with_demo = np.asarray(demo.object_start) + rig_heading(demo) @ np.asarray(demo.waypoints[1][0].rel)
    assert np.linalg.norm(grasp[0] - with_demo) < 0.02  # sampled within the demos' spread of the demo's offset


def rig_heading(demo):
    from vptwin_rt.planner.notes import heading_frame

    return heading_frame(demo.arm, demo.object_start)


def test_refine_moves_only_on_feedback(demo_dir, kin):
    # catches: a refiner that pulls toward a stored answer (same revision whatever the feedback) or that
    # changes a plan without a reason (a revision with unchanged feedback that differs)
    note = D.derive_note(demo_dir, "grasp_cup")
    demo = next(d for d in note.demos if d.placement == "left")
    ctx = _context(demo, np.asarray(demo.object_start, float), rig.home_q14(), kin)
    backend = OfflineBackend(kin)
    request = ProposeRequest(note, 1, ctx, np.zeros((8, 8, 3), np.uint8), 5, demo)
    failed = backend.propose(request)
    low = Verdict(False, True, "missed_object", "sim: fingertip 2.0 cm from its place", 0.3, [0.0, 0.0, -0.02])
    wide = Verdict(False, True, "missed_object", "sim: fingertip 1.5 cm from its place", 0.3, [0.015, 0.0, 0.0])

    def revise(v: Verdict):
        return backend.refine(RefineRequest(request, copy.deepcopy(failed), v, [(failed, v)]))

    a, b, again = revise(low), revise(wide), revise(low)
    pos = lambda plan: np.stack([w.pos for w in plan.waypoints if w.pos is not None])  # noqa: E731
    assert not np.allclose(pos(a), pos(b))
    assert np.allclose(pos(a), pos(again)) and [w.duration_s for w in a.waypoints] == [
        w.duration_s for w in again.waypoints]
    assert np.allclose(pos(a)[-1] - pos(failed)[-1], [0.0, 0.0, -0.02])  # by the measured shortfall
    video_only = revise(Verdict(True, False, "missed_object", "video: no gripper at the cup", 0.5))
    assert np.allclose(pos(video_only), pos(failed))  # no metres in the feedback: no position changes


def test_vptwin_mode_refuses_without_a_trained_checkpoint(tmp_path, capsys):
    # catches: the raw twin render (sim-seed0) silently judging b_vp as the default predictor
    out = tmp_path / "trials"
    for extra in ([], ["--predictor", "sim-seed0"], ["--predictor", str(tmp_path)]):
        rc = main(["plan", "--family", "grasp_cup", "--trials", "1", "--out", str(out), *extra])
        err = capsys.readouterr().err.strip()
        assert rc == 1 and len(err.splitlines()) == 1 and "vptwin train" in err, err
    assert not out.exists() or not list(out.glob("*.mcap"))
    # catches: a --predictor-option silently ignored when the predictor node (--bus) serves the judge
    rc = main(["plan", "--family", "grasp_cup", "--trials", "1", "--out", str(out), "--bus", "tcp/127.0.0.1:7999",
               "--predictor-option", "pixel_residual=true"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and "--predictor-option" in err, err
    # catches: --threads 0 reaching torch.set_num_threads (a RuntimeError traceback)
    rc = main(["plan", "--family", "grasp_cup", "--trials", "1", "--out", str(out), "--planner", "sim-only",
               "--threads", "0"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and "--threads" in err, err


def test_a_relocate_demo_from_another_slot_sets_the_cup_down_at_this_slots_relocation_spot(tmp_path, kin):
    # catches: replaying a relocate demo's carry in the heading frame alone: a left-slot demo (cup moved toward
    # the centre, +x) replayed at the right slot carried the cup further right, away from its relocation spot,
    # and b_sim / b_vp, judging against the same transferred goal, accepted it (the critic's false acceptances)
    from vptwin_rt.planner.backend import expectation
    from vptwin_rt.world.families import RELOCATION_DISTANCE, relocation_target

    record_demo(tmp_path / "grasp_cup-left-relocate-3.mcap", "grasp_cup", "left", "green-relocate", seed=3, size=32)
    note = D.derive_note(tmp_path, "grasp_cup", use_cache=False)
    demo = note.demos[0]
    assert demo.placement == "left" and demo.variant == "green-relocate"
    start = np.r_[rig.MARKERS["right"], demo.object_start[2]]
    ctx = _context(demo, start, rig.home_q14(), kin)
    ctx.extras["goal_xy"] = relocation_target(start[:2])
    ctx.tcp[ctx.arm] = start.copy()  # holding the cup at its base: the set-down waypoint is the cup's spot
    plan = OfflineBackend(kin).propose(ProposeRequest(note, 3, ctx, np.zeros((8, 8, 3), np.uint8), 5, demo))
    set_down = next(w.pos for w in reversed(plan.waypoints) if w.primitive == "MOVE")
    assert set_down[0] < start[0] - RELOCATION_DISTANCE / 2  # toward the centre, not away from it
    assert np.linalg.norm(set_down[:2] - ctx.extras["goal_xy"]) < 0.02  # the demo's slip and the sampled spread
    goal = expectation(note, 3, demo, ctx)["goal"]
    assert np.allclose(goal[:2], ctx.extras["goal_xy"], atol=1e-9)  # the judges check the task's spot


def test_the_demos_cover_each_arm_and_task_and_a_slot_gets_its_own_arms_demo(tmp_path):
    # catches: choosing demos by distinct (slot, task) alone, which here keeps the left arm's relocate as the only
    # one, and matching by slot distance alone: the far slot (the right arm's) then replayed the left arm's
    # offsets and the approach ended 60 cm short of the cup
    from vptwin_rt.planner.loop import match_demo

    for slot, variant in (("center", "green"), ("far", "green"), ("left", "green-relocate"),
                          ("near", "green-relocate")):
        record_demo(tmp_path / f"grasp_cup-{slot}-{variant}-5.mcap", "grasp_cup", slot, variant, seed=5, size=32)
    note = D.derive_note(tmp_path, "grasp_cup", count=3, use_cache=False)
    covered = {(d.arm, D.is_relocate(d.variant)) for d in note.demos}
    assert covered == {("right", False), ("left", True), ("right", True)}, [d.episode for d in note.demos]
    far_relocate = match_demo(note, "far", "green-relocate")
    assert far_relocate.arm == "right" and far_relocate.placement == "near"
    assert match_demo(note, "left", "blue-relocate").placement == "left"  # the slot's own demo first
