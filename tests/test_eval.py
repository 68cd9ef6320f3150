"""`vptwin eval`: metric tables equal direct computations, re-runs are idempotent, skips are recorded as skips."""

from __future__ import annotations

from pathlib import Path

import duckdb
import numpy as np
import pytest

import evaluator.eval as E
from evaluator.critic import critic_scores
from evaluator.metrics import WeightsConfig, episode_scores, frame_scores
from evaluator.metrics.availability import MetricPlan
from evaluator.metrics.frechet import frechet_distance_of_samples
from evaluator.streams import resize_frames
from recorder import EpisodeWriter
from replay import open_log
from replay.runner import ReplayConfig, replay_logs
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta
from tests.conftest import run_cli, write_episode
from vptwin_rt.errors import MissingWeightsError, VPTwinError

METRIC_TABLES = ("predictions", "frame_metrics", "episode_metrics", "pooled_metrics", "critic_trials", "critic_scores")


@pytest.fixture
def no_weights(tmp_path: Path, monkeypatch) -> WeightsConfig:
    """A machine without any pretrained weights (empty hub cache, empty weights dir)."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    (tmp_path / "weights").mkdir()
    return WeightsConfig(weights_dir=tmp_path / "weights")


def _predictions(tmp_path: Path, n_episodes: int = 2, n: int = 12) -> list[Path]:
    eps = [write_episode(tmp_path / f"ep{i}.mcap", n=n, seeds=2, episode_id=f"ep{i}") for i in range(n_episodes)]
    out = []
    for spec in ("copy-last", "sim-seed0"):
        results = replay_logs(ReplayConfig(logs=tuple(eps), predictor=spec, name=spec, out=tmp_path / "pred"),
                              progress=False)
        out += [r.out for r in results]
    return out


def _dump(db: Path) -> dict[str, list[tuple]]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return {t: con.execute(f"SELECT * FROM {t} ORDER BY ALL").fetchall() for t in METRIC_TABLES}
    finally:
        con.close()


def _config(tmp_path: Path, weights: WeightsConfig, **kw) -> E.EvalConfig:
    return E.EvalConfig(db=tmp_path / "m.duckdb", weights=weights, skip_unavailable=True, size=0, progress=False,
                        **kw)


def test_db_values_equal_direct_computation(tmp_path: Path, no_weights) -> None:
    preds = _predictions(tmp_path)
    E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights))
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    for path in preds:
        with open_log(path) as log:
            name = log.prediction_names()[0]
            t, pred = log.prediction_frames(name)
            source = log.meta.provenance["source.path"]
        with open_log(source) as src:
            real_t, real = src.frames()
        target = real[np.searchsorted(real_t, t)]
        direct = frame_scores(pred, target)
        rows = con.execute("SELECT frame_index, t_ns, mse, psnr, ssim, uiqi, lpips FROM frame_metrics "
                           "WHERE pred_path = ? ORDER BY frame_index", [str(path.resolve())]).fetchall()
        assert [r[0] for r in rows] == list(range(1, 12))  # frame 0 was the conditioning frame: never scored
        assert [r[1] for r in rows] == list(t)
        for column, values in zip(range(2, 6), (direct.mse, direct.psnr, direct.ssim, direct.uiqi)):
            np.testing.assert_allclose([r[column] for r in rows], values, rtol=1e-12)
        assert all(r[6] is None for r in rows)
        summary = episode_scores(direct, 0)
        full = con.execute("SELECT n_frames, mse, psnr, ssim, uiqi FROM episode_metrics WHERE pred_path = ? "
                           "AND horizon = 'full'", [str(path.resolve())]).fetchone()
        np.testing.assert_allclose(full, (summary.n_frames, summary.mse, summary.psnr, summary.ssim, summary.uiqi))
    con.close()


def test_rerun_is_idempotent_and_changed_logs_replace_rows(tmp_path: Path, no_weights) -> None:
    _predictions(tmp_path)
    first = E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights))
    tables = _dump(tmp_path / "m.duckdb")
    assert len(first.scored) == 4 and len(tables["frame_metrics"]) == 4 * 11
    second = E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights))
    assert second.scored == [] and len(second.unchanged) == 4
    assert _dump(tmp_path / "m.duckdb") == tables
    E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights, force=True))
    assert _dump(tmp_path / "m.duckdb") == tables
    # re-replay one stream with 2 context frames: its rows are replaced, nobody else's change
    config = ReplayConfig(logs=(tmp_path / "ep0.mcap",), predictor="sim-seed0", name="sim-seed0",
                          out=tmp_path / "pred", context_frames=2, overwrite=True)
    replay_logs(config, progress=False)
    third = E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights))
    assert len(third.scored) == 1
    after = _dump(tmp_path / "m.duckdb")
    assert len(after["frame_metrics"]) == 4 * 11 - 1
    assert len(after["predictions"]) == 4
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    assert con.execute("SELECT count(*) FROM eval_runs").fetchone()[0] == 4
    assert con.execute("SELECT DISTINCT device FROM eval_runs").fetchall() == [("cpu",)]  # where the networks ran
    con.close()


def test_skipped_metrics_and_missing_weights_message(tmp_path: Path, no_weights) -> None:
    _predictions(tmp_path, n_episodes=1)
    with pytest.raises(MissingWeightsError) as caught:
        E.evaluate([tmp_path / "pred"], E.EvalConfig(db=tmp_path / "m.duckdb", weights=no_weights, size=0,
                                                     progress=False))
    message = str(caught.value)
    assert "\n" not in message
    for file_name in ("alexnet-owt-7be5be79.pth", "weights-inception-2015-12-05-6726825d.pth", "i3d_torchscript.pt"):
        assert file_name in message
    assert not (tmp_path / "m.duckdb").exists()  # nothing half-written

    report = E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights))
    assert set(report.skipped_metrics) == {"lpips", "fid", "fvd"}
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    pooled = con.execute("SELECT metric, status, value, notes FROM pooled_metrics ORDER BY ALL").fetchall()
    assert {(r[0], r[1], r[2]) for r in pooled} == {("fid", "skipped", None), ("fvd", "skipped", None)}
    assert all("missing pretrained weights" in r[3][0] for r in pooled)
    assert con.execute("SELECT DISTINCT lpips_status FROM predictions").fetchall() == [("skipped",)]
    assert con.execute("SELECT count(*) FROM episode_metrics WHERE lpips IS NOT NULL").fetchone()[0] == 0
    con.close()

    cli = run_cli("eval", tmp_path / "pred", "--db", tmp_path / "other.duckdb", "--weights-dir", tmp_path / "weights",
                  "--size", "0")
    assert cli.returncode == 1 and "Traceback" not in cli.stderr
    assert len(cli.stderr.strip().splitlines()) == 1 and "i3d_torchscript.pt" in cli.stderr


class _MeanColour:
    """A stand-in feature extractor (per-frame mean colour and its square): exercises the pooling plumbing."""

    feature_dim = 6
    protocol = "mean colour"
    identity = "test|mean colour"

    def __init__(self, *_args, **_kw) -> None:
        pass

    def features(self, frames: np.ndarray, cache=None) -> np.ndarray:
        x = frames.reshape(len(frames), -1, 3).astype(np.float64).mean(axis=1) / 255
        return np.concatenate([x, x**2], axis=1)


def test_pooled_groups_match_direct_frechet(tmp_path: Path, no_weights, monkeypatch) -> None:
    _predictions(tmp_path, n_episodes=2, n=20)
    monkeypatch.setattr(E, "plan_metrics", lambda requested, config, skip_unavailable: MetricPlan(
        run=("mse", "psnr", "ssim", "uiqi", "fid"), skipped=(), weight_files={}))
    monkeypatch.setattr(E, "InceptionFeatures", _MeanColour)
    report = E.evaluate([tmp_path / "pred"], _config(tmp_path, no_weights))
    assert report.warnings == []  # 38 frames > 6 feature dims
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    value, n_real, n_fake, n_eps = con.execute("SELECT value, n_real, n_fake, n_episodes FROM pooled_metrics "
                                               "WHERE name = 'sim-seed0' AND metric = 'fid'").fetchone()
    fake, real = [], []
    for i in range(2):
        with open_log(tmp_path / "pred" / f"ep{i}.pred-sim-seed0.mcap") as log:
            fake.append(log.prediction_frames("sim-seed0")[1])
        with open_log(tmp_path / f"ep{i}.mcap") as src:
            real.append(src.frames()[1][1:])
    ext = _MeanColour()
    direct = frechet_distance_of_samples([ext.features(f) for f in real], [ext.features(f) for f in fake], ddof=1)
    assert (n_real, n_fake, n_eps) == (38, 38, 2)
    assert value == pytest.approx(direct, rel=1e-9)
    fvd = con.execute("SELECT status, value FROM pooled_metrics WHERE name = 'sim-seed0' AND metric = 'fvd'"
                      ).fetchone()
    assert fvd == ("skipped", None)
    con.close()


def _trial_log(path: Path, planner: str, family: str, outcomes: list[tuple[bool, bool]]) -> Path:
    meta = EpisodeMeta(path.stem, family, setting="vlm-authored")
    with EpisodeWriter(path, meta) as w:
        for i, (accepted, success) in enumerate(outcomes):
            w.add_message(topics.TRIAL_OUTCOME, 1_000 + i, m.TrialOutcome(
                trial_id=f"{planner}-{i}", planner=planner, accepted=accepted, executed_success=success, rounds=1))
    return path


def test_critic_scores_from_trial_logs(tmp_path: Path, no_weights) -> None:
    # the paper's Grasp Cup rows: VPTwin 3 accepted, all succeed, 4 rejected that fail; SIMPACT 2 TP, 4 FP, 1 TN
    ours = [(True, True)] * 3 + [(False, False)] * 4
    simpact = [(True, True)] * 2 + [(True, False)] * 4 + [(False, False)]
    _trial_log(tmp_path / "vptwin.mcap", "vptwin", "grasp_cup", ours)
    _trial_log(tmp_path / "simpact.mcap", "simpact", "grasp_cup", simpact)
    E.evaluate([tmp_path / "vptwin.mcap", tmp_path / "simpact.mcap"], _config(tmp_path, no_weights))
    E.evaluate([tmp_path / "vptwin.mcap"], _config(tmp_path, no_weights))  # re-run: no duplicate trials
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    query = 'SELECT planner, n_trials, tp, fp, tn, fn, "precision", recall, f1, acceptance_rate FROM critic_scores'
    rows = {r[0]: r[1:] for r in con.execute(query).fetchall()}
    con.close()
    assert rows["vptwin"] == (7, 3, 0, 4, 0, 1.0, 1.0, 1.0, pytest.approx(3 / 7))
    assert rows["simpact"][:5] == (7, 2, 4, 1, 0)
    assert rows["simpact"][5:8] == (pytest.approx(1 / 3), 1.0, pytest.approx(0.5))
    reference = critic_scores(simpact)
    assert rows["simpact"][8] == pytest.approx(reference.acceptance_rate)


def test_damaged_trial_logs_are_refused_by_eval_and_the_planner_alike(tmp_path: Path, no_weights) -> None:
    """One reader of TrialOutcome records: a duplicated trial_id (two verdicts for one trial), an empty
    trial_id fail the same way in `eval` and in `plan --critic`; a log without any outcome is not a trial."""
    from vptwin_rt.planner.trial import critic_from_logs

    def write(path: Path, ids: list[str]) -> Path:
        with EpisodeWriter(path, EpisodeMeta(path.stem, "grasp_cup", setting="vlm-authored")) as w:
            for i, trial_id in enumerate(ids):
                w.add_message(topics.TRIAL_OUTCOME, 1_000 + i, m.TrialOutcome(trial_id=trial_id, planner="vptwin",
                                                                              accepted=True, rounds=1))
        return path

    cases = {"twice": (["a", "a"], "more than one", "more than one"), "blank": ([""], "no trial_id", "no trial_id"),
             "none": ([], "no prediction or planning-trial logs", "no /planner/trial_outcome record")}
    for name, (ids, eval_says, plan_says) in cases.items():
        path = write(tmp_path / f"{name}.mcap", ids)
        with pytest.raises(VPTwinError, match=eval_says):
            E.evaluate([path], _config(tmp_path, no_weights))
        with pytest.raises(VPTwinError, match=plan_says):
            critic_from_logs([path])
    ok = write(tmp_path / "ok.mcap", ["a", "b"])
    assert critic_from_logs([ok]).n_trials == 2


def test_default_size_resizes_both_sides(tmp_path: Path, no_weights) -> None:
    [ep] = [write_episode(tmp_path / "ep.mcap", n=4, seeds=1)]
    [result] = replay_logs(ReplayConfig(logs=(ep,), predictor="copy-last", name="c", out=tmp_path / "p"),
                           progress=False)
    E.evaluate([result.out], E.EvalConfig(db=tmp_path / "m.duckdb", weights=no_weights, skip_unavailable=True,
                                          progress=False))
    with open_log(ep) as src:
        real = src.frames()[1]
    direct = frame_scores(resize_frames(np.stack([real[0]] * 3), 128), resize_frames(real[1:], 128))
    con = duckdb.connect(str(tmp_path / "m.duckdb"), read_only=True)
    psnr = [r[0] for r in con.execute("SELECT psnr FROM frame_metrics ORDER BY frame_index").fetchall()]
    assert con.execute("SELECT eval_size FROM predictions").fetchone() == (128,)
    con.close()
    np.testing.assert_allclose(psnr, direct.psnr, rtol=1e-12)
