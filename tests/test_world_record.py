"""`vptwin record`: logs that validate, open, hold what was recorded, and repeat byte for byte."""

import json

import numpy as np

from replay import open_log
from replay.validate import validate
from vptwin_rt.cli import main


def test_record_validate_and_same_bytes(tmp_path, capsys):
    args = ["record", "--family", "grasp_cup,open_close_drawer", "--episodes", "1", "--seed", "5", "--size", "48",
            "--json"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["attempts"] == 2 and summary["kept"] + summary["rejected"] == 2
    assert summary["kept"] >= 1
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    for path in summary["logs"]:
        assert validate(path) == []
        log = open_log(path)
        assert log.meta.provenance["source"] == "proxy-real" and log.meta.outcome == "success"
        assert log.meta.split in ("train", "val", "test")
        t, frames = log.frames()
        assert frames.shape[1:] == (48, 48, 3) and len(frames) >= 60
        ta, actions = log.actions()
        np.testing.assert_array_equal(t, ta)
        np.testing.assert_allclose(np.diff(t), 1e9 / 15, atol=1)
        other = tmp_path / "b" / path.rsplit("/", 1)[1]
        assert other.read_bytes() == open(path, "rb").read()


def test_record_rejects_bad_input(tmp_path, capsys):
    assert main(["record", "--family", "juggling", "--episodes", "1", "--out", str(tmp_path)]) == 1
    assert "juggling" in capsys.readouterr().err
    assert main(["record", "--family", "open_close_drawer", "--placement", "far", "--episodes", "1",
                 "--out", str(tmp_path)]) == 1
    assert "far" in capsys.readouterr().err


def _meta(episode_id: str):
    from schemas.records import EpisodeMeta

    return EpisodeMeta(episode_id=episode_id, family="grasp_cup", fps=15.0)


def test_record_streams_each_step_to_disk_as_it_happens(tmp_path):
    """What a SIGKILL midway would leave on disk (a snapshot of the `.partial` taken inside the run) recovers
    to an exact prefix of the demo, short of at most the open chunk; the published log holds every step, with
    the frame observed before each action (not after it)."""
    from recorder import partial_path
    from recorder.writer import CHUNK_SIZE
    from vptwin_rt.world.demos import run_demo
    from vptwin_rt.world.record import record_attempt

    path, snapshot, size, at = tmp_path / "ep.mcap", tmp_path / "killed.mcap.partial", 48, 60

    def run(on_step):
        count = 0

        def step(*args):
            nonlocal count
            on_step(*args)
            count += 1
            if count == at:
                snapshot.write_bytes(partial_path(path).read_bytes())
        return run_demo("grasp_cup", "center", seed=3, size=size, on_step=step)

    ep = record_attempt(path, _meta("ep"), run)
    assert ep.outcome.success and path.exists() and not partial_path(path).exists()
    with open_log(path) as log:
        t, frames, actions = log.frames_and_actions()
        np.testing.assert_array_equal(frames, ep.frames)
        np.testing.assert_array_equal(actions, ep.actions.astype(np.float32))
        np.testing.assert_array_equal(t, ep.times_ns)
        np.testing.assert_allclose(log.joint_states()[1], ep.joint_states, atol=1e-6)
        assert log.meta.outcome == "success"
    assert main(["log", "recover", str(snapshot), str(tmp_path / "recovered.mcap")]) == 0
    with open_log(tmp_path / "recovered.mcap") as log:
        _, frames = log.frames()
    per_chunk = CHUNK_SIZE // (size * size * 3) + 1
    assert at - 2 * per_chunk <= len(frames) <= at
    np.testing.assert_array_equal(frames, ep.frames[: len(frames)])


def test_a_failed_attempt_leaves_no_file(tmp_path):
    from recorder import partial_path
    from vptwin_rt.world.demos import run_demo
    from vptwin_rt.world.record import record_attempt

    path = tmp_path / "ep.mcap"
    ep = record_attempt(path, _meta("ep"), lambda on_step: run_demo(
        "grasp_cup", "center", seed=3, size=32, action_hook=lambda a: a[:5], on_step=on_step))
    assert not ep.outcome.success
    assert not path.exists() and not partial_path(path).exists()
