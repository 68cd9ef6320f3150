"""Every verb that reads logs answers bad input in one line and exit 1: a bad --name, a missing file, an empty
folder, a folder of foreign MCAPs."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from schemas import topics  # noqa: E402
from tests import fuzzing  # noqa: E402
from tests.conftest import write_episode  # noqa: E402
from vptwin_rt.errors import BadNameError, VPTwinError  # noqa: E402

VERBS = {**fuzzing.CHEAP_VERBS, **fuzzing.HEAVY_VERBS}


LIMIT_S = 300  # per run; only a hang comes near it


@pytest.fixture(scope="module", autouse=True)
def _warm():
    fuzzing.warm_imports()


def _lines(err: str) -> list[str]:
    """What a user reads on stderr: progress bars (tqdm) left out."""
    return [line for line in err.splitlines() if line.strip() and "/s]" not in line]


def _one_error_line(rc: int | None, what: str, err: str, verb: str) -> None:
    assert what == "", f"{verb}: {what}\n{err}"
    assert rc == 1, f"{verb}: exit {rc}\n{err}"
    assert len(_lines(err)) == 1 and "Traceback" not in err, f"{verb}:\n{err}"


@pytest.mark.parametrize("name", ["a b", "", "../up", "a/b", "-dash", "ü"])
def test_replay_bad_name_is_one_line(tmp_path, name):
    episode = write_episode(tmp_path / "ep.mcap", n=4)
    rc, what, err = fuzzing.run_verb(["replay", str(episode), "--predictor", "copy-last", f"--name={name}",
                                      "--out", str(tmp_path / "pred")], LIMIT_S)
    _one_error_line(rc, what, err, "replay")
    assert "prediction name" in err and not (tmp_path / "pred").exists()


def test_topic_registry_raises_the_project_error():
    with pytest.raises(BadNameError):
        topics.prediction_camera("a b")
    assert issubclass(BadNameError, VPTwinError) and not issubclass(BadNameError, ValueError)
    assert topics.classify("/prediction/a b/image") is None  # a foreign topic, not a crash
    assert topics.classify("/prediction/ok-1.2/image").kind == "prediction_camera"


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_missing_file_and_empty_folder(tmp_path, verb):
    empty = tmp_path / "empty"
    empty.mkdir()
    for target in (tmp_path / "missing.mcap", empty):
        scratch = tmp_path / f"scratch-{target.name}"
        scratch.mkdir()
        rc, what, err = fuzzing.run_verb(VERBS[verb](target, scratch), LIMIT_S)
        if verb == "index" and target == empty:  # an empty catalogue is a valid refresh: its summary line
            assert what == "" and rc == 0, err
            continue
        _one_error_line(rc, what, err, f"{verb} {target.name}")


def _foreign(path: Path) -> Path:
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start("ros2", "someone-else")
        schema = writer.register_schema("std_msgs/String", "ros2msg", b"string data")
        channel = writer.register_channel("/chatter", "cdr", schema)
        for i in range(3):
            writer.add_message(channel, i, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", i)
        writer.finish()
    return path


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_folder_of_foreign_mcaps(tmp_path, verb):
    folder = tmp_path / "foreign"
    folder.mkdir()
    _foreign(folder / "a.mcap")
    _foreign(folder / "b.mcap")
    rc, what, err = fuzzing.run_verb(VERBS[verb](folder, tmp_path), LIMIT_S)
    if verb == "index":  # foreign logs are catalogued (files, channels) with a note per file
        assert what == "" and rc == 0 and len(_lines(err)) == 2, err
    else:  # log info / recover take one file and refuse a folder; the others refuse a foreign log
        _one_error_line(rc, what, err, verb)
