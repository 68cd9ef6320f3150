"""Interrupted means incomplete: derived logs stay `.partial` on Ctrl-C, and a resumed job decides "done" from
the summary (expected counts, the recorded interrupt), never from the file being there."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from recorder import EpisodeWriter  # noqa: E402
from recorder.writer import partial_path  # noqa: E402
from replay import open_log  # noqa: E402
from replay.runner import ReplayConfig, prediction_path, replay_logs  # noqa: E402
from replay.validate import validate  # noqa: E402
from tests.conftest import write_episode  # noqa: E402
from vptwin_rt.files import atomic_path  # noqa: E402


def _interrupt_after(monkeypatch, method: str, calls: int) -> None:
    """Make EpisodeWriter.<method> raise KeyboardInterrupt (what SIGINT does) on its `calls`-th call."""
    original = getattr(EpisodeWriter, method)
    seen = {"n": 0}

    def interrupting(self, *args, **kwargs):
        seen["n"] += 1
        if seen["n"] == calls:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(EpisodeWriter, method, interrupting)


def test_interrupted_replay_resumes_to_a_complete_log(tmp_path, monkeypatch):
    episode = write_episode(tmp_path / "ep.mcap", n=12)
    config = ReplayConfig(logs=(episode,), predictor="copy-last", name="copy", out=tmp_path / "pred")
    out = prediction_path(tmp_path / "pred", "ep", "copy")
    _interrupt_after(monkeypatch, "add_prediction_frame", 5)
    with pytest.raises(KeyboardInterrupt):
        replay_logs(config, progress=False)
    assert not out.exists() and partial_path(out).exists()  # not published: a resume cannot take it as done
    monkeypatch.undo()

    [result] = replay_logs(config, progress=False)
    assert result.status == "written" and result.n_frames == 11
    assert validate(out) == [] and not partial_path(out).exists()
    [again] = replay_logs(config, progress=False)
    assert again.status == "skipped"


def test_published_but_short_prediction_log_is_done_again(tmp_path):
    """A log under the final name with the right replay key but missing frames (e.g. published on Ctrl-C by an
    older version) is redone, not skipped."""
    episode = write_episode(tmp_path / "ep.mcap", n=12)
    config = ReplayConfig(logs=(episode,), predictor="copy-last", name="copy", out=tmp_path / "pred")
    [first] = replay_logs(config, progress=False)
    with open_log(first.out) as log:
        meta, info = log.meta, log.prediction_info("copy")
        t, frames = log.prediction_frames("copy")
    first.out.unlink()
    with EpisodeWriter(first.out, meta) as w:  # same key, 3 of 11 frames
        for i in range(3):
            w.add_prediction_frame("copy", int(t[i]), frames[i], info=info if i == 0 else None)

    [result] = replay_logs(config, progress=False)
    assert result.status == "written"
    with open_log(first.out) as log:
        assert log.message_count("/prediction/copy/image") == 11


def test_interrupted_rollout_bank_resumes_to_a_complete_bank(tmp_path, monkeypatch):
    from vptwin_rt.twin.bank import bank_path, build_banks
    from vptwin_rt.twin.demo_logs import record_still

    episode = record_still(tmp_path / "ep.mcap", "grasp_cup", "center", size=32, frames=12, split="train")
    out = bank_path(episode, "measured-catalog")
    _interrupt_after(monkeypatch, "add_seed_frame", 15)  # in the middle of seed 1
    with pytest.raises(KeyboardInterrupt):
        build_banks([episode], "measured-catalog", seeds=2, workers=1, progress=False)
    assert not out.exists() and partial_path(out).exists()
    monkeypatch.undo()

    [result] = build_banks([episode], "measured-catalog", seeds=2, workers=1, progress=False)
    assert not result.skipped and validate(out) == []
    with open_log(out) as log:
        assert log.seed_ids() == [0, 1]
        assert [log.message_count(f"/sim/seed/{k}/image") for k in (0, 1)] == [12, 12]
    [again] = build_banks([episode], "measured-catalog", seeds=2, workers=1, progress=False)
    assert again.skipped
    [more] = build_banks([episode], "measured-catalog", seeds=3, workers=1, progress=False)  # not what was asked
    assert not more.skipped
    with open_log(out) as log:
        assert log.seed_ids() == [0, 1, 2]


def test_atomic_path_keeps_the_old_file_on_error(tmp_path):
    report = tmp_path / "report.md"
    report.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(report) as tmp:
            tmp.write_text("half a rep")
            raise KeyboardInterrupt
    assert report.read_text() == "old" and not tmp.exists()
    with atomic_path(report) as tmp:
        tmp.write_text("new")
    assert report.read_text() == "new" and not tmp.exists()
