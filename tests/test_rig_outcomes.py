"""A real rig's outcomes and demonstrations (issue 37 parts 1, 6 and 7): a robot without object poses leaves an
outcome unlabelled rather than computing one from poses it does not have; the operator (at the end, or `vptwin
label` afterwards) or the VLM labels it, and eval, the critic scores and the demo selection read the label; a
log is relabelled whole or not at all; a teleoperated demonstration records the leader's joint states as its
actions, and a demonstration without object poses still gives a motion note."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from recorder import EpisodeWriter
from replay import open_log
from schemas import messages as m
from schemas import topics
from schemas.records import UNLABELLED, EpisodeMeta, OutcomeLabel
from tests.conftest import frame_time, run_cli, synthetic_frame
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.derive import trace_episode
from vptwin_rt.planner.trial import critic_from_logs, execute
from vptwin_rt.world import label as L
from vptwin_rt.world.families import make_layout
from vptwin_rt.world.playback import ReplayDriver


def _strip_poses(src, dst):
    """The log as a rig without object poses would have recorded it: frames, actions, joint states, metadata."""
    with open_log(src) as log:
        meta = log.meta
        t, frames, actions = log.frames_and_actions()
        _, q = log.joint_states()
    meta.outcome = meta.failure_mode = ""
    with EpisodeWriter(dst, meta) as w:
        for i in range(len(t)):
            w.add_step(int(t[i]), frame=frames[i], action=actions[i], joint_state=q[i])
    return dst


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """One scripted grasp_cup demonstration from the proxy-real world (with its object poses), and the same one
    without them."""
    from vptwin_rt.world.record import record

    out = tmp_path_factory.mktemp("demo")
    (path,) = record(["grasp_cup"], 1, out / "real", placement="center", size=32, progress=False).kept
    path = Path(path)
    return path, _strip_poses(path, out / "rig" / "grasp_cup-center-green-rig-0000.mcap")


def _trial_log(path, trials=("t1",), executed=True):
    """A planning trial log as a rig without object poses writes it: frames, the executed actions, and an
    outcome nobody measured."""
    meta = EpisodeMeta("trial", "grasp_cup", variant="green", placement="left", fps=15.0,
                       provenance={"planner": "vptwin"})
    with EpisodeWriter(path, meta) as w:
        for i in range(4):
            w.add_step(frame_time(i), frame=synthetic_frame(i), action=np.full(14, 0.01 * i),
                       joint_state=np.full(14, 0.01 * i))
        for trial in trials:
            w.add_message(topics.TRIAL_OUTCOME, frame_time(0), m.TrialOutcome(
                timestamp=m.timestamp(frame_time(0)), trial_id=trial, planner="vptwin", accepted=True,
                executed_success=False, failure_mode=UNLABELLED if executed else "not_executed"))
    return path


def _records(path):
    """Every message of a log as (topic, log time, sequence, bytes), the metadata and attachments by name."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(c.topic, msg.log_time, msg.sequence, msg.data) for _, c, msg in reader.iter_messages()]
        f.seek(0)
        metadata = {r.name: dict(r.metadata) for r in make_reader(f).iter_metadata()}
        f.seek(0)
        attachments = {a.name: a.data for a in make_reader(f).iter_attachments()}
    return messages, metadata, attachments


# -- an outcome nobody measured ------------------------------------------------------------------------------------
def test_a_driver_without_object_poses_gives_no_outcome_where_one_with_them_does(demo):
    """Fails if a trial on a rig gets a success or a failure computed from poses it does not have."""
    real, rig = demo
    layout = make_layout("grasp_cup", "center", "green")
    with open_log(real) as log:
        _, actions = log.actions()
    for path, measured in ((real, True), (rig, False)):
        driver = ReplayDriver(path)
        outcome = execute(driver, driver.reset(layout), actions.astype(float), None, "grasp_cup", "green")
        assert (outcome is not None) is measured
        if measured:
            assert outcome.success  # the recorded episode's own poses, replayed


def test_an_unlabelled_trial_is_left_out_of_the_scores_until_labelled(tmp_path):
    """Fails if eval or `vptwin plan`'s critic scores count an unlabelled trial as a failure, or ignore its label
    once it has one."""
    log = _trial_log(tmp_path / "trial.mcap")
    with open_log(log) as opened:
        ((_, outcome),) = opened.trial_outcomes()
    assert outcome.failure_mode == UNLABELLED
    with pytest.raises(VPTwinError, match="at least one planning trial"):
        critic_from_logs([log])  # nothing to score: not a failure
    db = tmp_path / "m.duckdb"
    out = run_cli("eval", log, "--db", db, "--json")
    assert out.returncode == 0, out.stderr
    assert "trial(s) t1 not scored: the robot measured no outcome and nobody labelled it" in out.stderr

    out = run_cli("label", log, "--success", "--by", "alice")
    assert out.returncode == 0 and out.stdout.strip() == f"{log}: success, by operator alice; trials t1", out
    with open_log(log) as opened:
        ((_, outcome),) = opened.trial_outcomes()
        assert (outcome.executed_success, outcome.failure_mode) == (True, "")
        assert opened.meta.outcome == "success" and opened.meta.provenance[L.LABEL_KEY] == "operator:alice"
        (label,) = opened.labels()
    assert (label.success, label.by, label.labeller) == (True, "operator", "alice")
    assert critic_from_logs([log]).tp == 1
    out = run_cli("eval", log, "--db", db)
    assert out.returncode == 0 and "not scored" not in out.stderr, out.stderr
    import duckdb

    with duckdb.connect(str(db), read_only=True) as con:
        assert con.execute("SELECT executed_success, failure_mode FROM critic_trials").fetchall() == [(True, "")]

    # the operator changes their mind: the latest label is the outcome
    assert run_cli("label", log, "--failure", "--failure-mode", "tipped_over", "--by", "bob").returncode == 0
    with open_log(log) as opened:
        ((_, outcome),) = opened.trial_outcomes()
        assert (outcome.executed_success, outcome.failure_mode) == (False, "tipped_over")
        assert [lb.labeller for lb in opened.labels()] == ["alice", "bob"]


def test_relabelling_keeps_every_record_and_refuses_what_it_must_not_touch(tmp_path, demo):
    """Fails if a relabelled log loses or changes a message, a sequence number, an attachment or a metadata
    record, or if a refused label (a log with measured poses, a damaged or foreign file, a trial that waits for
    no label) changes a byte."""
    log = _trial_log(tmp_path / "trial.mcap", trials=("t1", "t2"))
    with EpisodeWriter(tmp_path / "att.mcap", EpisodeMeta("att", "grasp_cup", placement="left")) as w:
        w.add_step(frame_time(0), frame=synthetic_frame(0), action=np.zeros(14))
        w.attach("twin.usda", "text/plain", b"#usda 1.0\n")
    before_messages, before_meta, _ = _records(log)
    L.label_log(log, L.operator_label(False, "carol", trial_id="t2"))
    after_messages, after_meta, _ = _records(log)
    kept = lambda records: sorted(r for r in records if r[0] not in (topics.EPISODE_META.name,  # noqa: E731
                                                                       topics.OUTCOME_LABEL.name))
    assert kept(after_messages) == kept(before_messages)
    assert [r[0] for r in after_messages].count(topics.OUTCOME_LABEL.name) == 1
    assert set(after_meta) == set(before_meta)
    assert after_meta["vptwin.episode.start"] == before_meta["vptwin.episode.start"]
    assert json.loads(after_meta["vptwin.episode"]["provenance"])[L.LABEL_KEY] == "operator:carol"
    with open_log(log) as opened:
        outcomes = {msg.trial_id: msg.failure_mode for _, msg in opened.trial_outcomes()}
    assert outcomes == {"t1": UNLABELLED, "t2": ""}  # a label for one trial leaves the other waiting
    L.label_log(tmp_path / "att.mcap", placement="far")
    assert _records(tmp_path / "att.mcap")[2] == {"twin.usda": b"#usda 1.0\n"}

    real = demo[0]
    not_executed = _trial_log(tmp_path / "held.mcap", executed=False)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(log.read_bytes()[:-300])
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        from mcap.writer import Writer

        writer = Writer(f)
        writer.start()
        writer.finish()
    for path, line in ((real, "its robot measured the object poses it records"),
                       (not_executed, "no trial in it waits for a label"),
                       (damaged, "damaged"),
                       (foreign, "foreign.mcap"),
                       (tmp_path / "missing.mcap", "no such file")):
        original = path.read_bytes() if path.exists() else None
        out = run_cli("label", path, "--success")
        assert out.returncode == 1 and line in out.stderr and len(out.stderr.strip().splitlines()) == 1, (
            path, out.stderr)
        assert (path.read_bytes() if path.exists() else None) == original
        assert not (tmp_path / f"{path.name}.partial").exists()


def test_a_relabel_that_fails_midway_leaves_the_log_as_it_was(tmp_path, monkeypatch):
    """Fails if a crash while the copy is written leaves a half-written log, or the .partial behind."""
    import recorder.label as RL

    log = _trial_log(tmp_path / "trial.mcap")
    original = log.read_bytes()

    def crash(*args):
        raise OSError("disk full")

    monkeypatch.setattr(RL.os, "fsync", crash)
    with pytest.raises(OSError, match="disk full"):
        L.label_log(log, L.operator_label(True, "dan"))
    assert log.read_bytes() == original and not (tmp_path / "trial.mcap.partial").exists()


def test_the_operator_answers_on_the_terminal_or_leaves_it(capsys):
    """Fails if a typo is taken as an answer, a failure loses its mode, or no terminal blocks the run."""
    ask = L.OperatorLabel(L.Terminal(io.StringIO("maybe\nf tipped_over\n")), "erin")
    label = ask("t7", "grasp_cup", "green", [])
    assert (label.success, label.failure_mode, label.labeller, label.trial_id) == (False, "tipped_over", "erin", "t7")
    assert "'maybe' is not s, f or an empty line" in capsys.readouterr().err
    assert L.OperatorLabel(L.Terminal(io.StringIO("s\n")), "erin")("", "grasp_cup", "green", []).success
    assert L.OperatorLabel(L.Terminal(io.StringIO("\n")), "erin")("t", "grasp_cup", "green", []) is None
    assert L.OperatorLabel(L.Terminal(io.StringIO("")), "erin")("t", "grasp_cup", "green", []) is None  # no terminal
    assert "trial t left unlabelled" in capsys.readouterr().err


def test_the_vlm_labels_a_log_through_the_success_prompt(tmp_path, monkeypatch):
    """Fails if the VLM's verdict does not become the label (by vlm, the backend's id), if the paper's success
    prompt is not asked first, or if its exchanges are not kept in the log."""
    from tests.test_vlm_backend import Script, user_text

    log = _trial_log(tmp_path / "trial.mcap")
    success = {"episodes": [{"image": 1, "interaction": "the arm lifts a cup"}],
               "kinds": [{"id": "kind_1", "images": [1], "interaction": "lift", "success": "the cup is lifted"}]}
    verdict = {"success": False, "failure_mode": "not_lifted", "reason": "the cup never leaves the table"}
    script = Script([(200, f"```json\n{json.dumps(doc)}\n```", 0) for doc in (success, verdict)])
    try:
        out = run_cli("label", log, "--vlm", "--backend", "openai", "--base-url", script.url, "--model", "judge-1")
    finally:
        script.close()
    assert out.returncode == 0, out.stderr
    assert "These photographs are real third-view stills" in user_text(script.requests[0])
    assert "When this kind of episode counts as successful: the cup is lifted" in user_text(script.requests[1])
    with open_log(log) as opened:
        (label,) = opened.labels()
        calls = [c.call for _, c in opened.records(topics.VLM_CALL)]
        ((_, outcome),) = opened.trial_outcomes()
    assert (label.by, label.labeller, label.success, label.failure_mode) == ("vlm", "openai/judge-1", False,
                                                                            "not_lifted")
    assert calls == ["success", "outcome"] and outcome.failure_mode == "not_lifted"


def test_labels_and_layouts_refuse_bad_input_in_one_line(tmp_path):
    log = _trial_log(tmp_path / "trial.mcap")
    for args, line in ((["--success", "--failure"], "give one of --success, --failure and --vlm"),
                       ([], "nothing to label"),
                       (["--vlm"], "--vlm needs a VLM that sees the stills"),
                       (["--success", "--failure-mode", "x"], "--failure-mode is for --failure"),
                       (["--success", "--trial", "t9"], "trial 't9' waits for a label"),
                       (["--variant", "purple"], "variant 'purple' is not listed")):
        out = run_cli("label", log, *args)
        assert out.returncode == 1 and line in out.stderr and len(out.stderr.strip().splitlines()) == 1, (args, out)


# -- demonstrations without object poses ---------------------------------------------------------------------------
def test_a_motion_note_from_a_demonstration_without_object_poses_matches_the_measured_one(demo):
    """The object at its recorded slot and in the jaw between the grip and the release, by the arm's kinematics,
    against the same demonstration's measured poses. Fails on the wrong slot, a track that does not follow the
    hand, or one that moves before the contact or after the release."""
    real, rig = demo
    measured, names = trace_episode(real)
    derived, names_rig = trace_episode(rig)
    assert names_rig == names and derived.substage_frames == measured.substage_frames
    # the proxy-real world perturbs where the cup stands by a few millimetres: the slot is the nominal one
    assert np.linalg.norm(np.subtract(derived.object_start, measured.object_start)) < 0.01
    for stage_m, stage_d in zip(measured.waypoints, derived.waypoints):
        for wm, wd in zip(stage_m, stage_d):
            assert np.linalg.norm(np.subtract(wm.rel, wd.rel)) < 0.01, (wm, wd)
            assert np.linalg.norm(np.subtract(wm.object_disp, wd.object_disp)) < 0.01, (wm, wd)
    lifted = max(w.object_disp[2] for w in derived.waypoints[2])
    assert lifted > 0.05  # carried up with the hand, as grasp_cup's success needs


def test_a_demonstration_waits_for_its_label_before_it_is_a_demo(tmp_path, demo):
    """Fails if an unlabelled rig demonstration is taken as a success, or if its label does not make it one."""
    from vptwin_rt.planner.derive import select_demos

    demos = tmp_path / "demos"
    demos.mkdir()
    path = shutil.copy(demo[1], demos / demo[1].name)
    with pytest.raises(VPTwinError, match=r"1 of its episodes have no outcome yet .*vptwin label LOG --success"):
        select_demos(demos, "grasp_cup")
    L.label_log(path, L.operator_label(True, "fay"))
    assert select_demos(demos, "grasp_cup") == [path]


def test_label_record_round_trips_and_refuses_a_wrong_labeller():
    label = OutcomeLabel(False, "vlm", "openai/x", failure_mode="not_lifted", reason="r", trial_id="t", wall_time_ns=5)
    assert OutcomeLabel.from_proto(m.OutcomeLabel.FromString(label.to_proto(3).SerializeToString())) == label
    with pytest.raises(VPTwinError, match="made by operator or vlm"):
        OutcomeLabel(True, "robot")
