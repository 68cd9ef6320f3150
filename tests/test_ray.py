"""`--ray`: the per-episode jobs of `rollouts`, `replay` and `eval` as tasks on a local 2-CPU Ray give the same
outputs as the local path — the same rollout bank and prediction-log bytes, the same metric rows."""

from __future__ import annotations

import os
import shutil

import duckdb
import pytest

from tests.conftest import write_episode
from vptwin_rt.cli import main
from vptwin_rt.twin import bank
from vptwin_rt.twin.demo_logs import record_demo

ray = pytest.importorskip("ray")  # installed by scripts/setup.sh (the `ray` extra), so CI runs this


@pytest.fixture(scope="module")
def local_ray():
    os.environ.setdefault("RAY_worker_niceness", "0")  # as `--ray` does
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _rows(db) -> dict:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return {t: con.execute(f"SELECT * EXCLUDE (pred_path) FROM {t} ORDER BY ALL").fetchall()
                for t in ("frame_metrics", "episode_metrics")}
    finally:
        con.close()


@pytest.mark.slow
def test_rollouts_replay_and_eval_on_ray_match_the_local_path(tmp_path, local_ray):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    local.mkdir()
    logs = [record_demo(local / f"grasp-{p}.mcap", "grasp_cup", p, seed=3, size=32) for p in ("near", "left")]
    shutil.copytree(local, on_ray)
    common = ["--setting", "measured-catalog", "--seeds", "2"]
    assert main(["rollouts", str(local), *common, "--workers", "1"]) == 0
    assert main(["rollouts", str(on_ray), *common, "--ray"]) == 0
    for log in logs:
        mine = bank.bank_path(log, "measured-catalog")
        theirs = bank.bank_path(on_ray / log.name, "measured-catalog")
        assert mine.read_bytes() == theirs.read_bytes()

    for folder, extra in ((local, []), (on_ray, ["--ray"])):
        assert main(["replay", str(folder), "--predictor", "sim-seed0", "--name", "s0", "--out",
                     str(folder / "pred"), *extra]) == 0
        assert main(["eval", str(folder / "pred"), "--db", str(folder / "m.duckdb"), "--skip-unavailable",
                     "--no-fid-fvd", *extra]) == 0
    for log in logs:
        name = log.stem + ".pred-s0.mcap"
        # provenance holds absolute source paths, which differ between the two folders: compare the frames
        from replay import open_log

        with open_log(local / "pred" / name) as a, open_log(on_ray / "pred" / name) as b:
            assert (a.prediction_frames("s0")[1] == b.prediction_frames("s0")[1]).all()
    assert _rows(local / "m.duckdb") == _rows(on_ray / "m.duckdb")


def test_a_task_error_stays_one_line(tmp_path, local_ray, capsys):
    """A job that fails inside a Ray task answers like the local path: one line, exit 1, no traceback."""
    write_episode(tmp_path / "ep.mcap", n=4, seeds=0)
    assert main(["replay", str(tmp_path / "ep.mcap"), "--predictor", "sim-seed0", "--name", "s0", "--out",
                 str(tmp_path / "pred"), "--ray", "--json"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "no rollout bank" in err
