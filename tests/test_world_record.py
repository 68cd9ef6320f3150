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
