"""The typed contract between the steps (issue 38, part 3; docs/layers.md): the records of `schemas.records` and the
table definitions of `schemas.tables`, what logs and databases written before them hold, and the one owner of each
choice (the replay runner chooses the context; a predictor is shown exactly the rollouts it is given)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import duckdb
import numpy as np
import pytest

from evaluator import schema as D
from evaluator import scoring
from evaluator.shards import TABLES as SHARD_TABLES
from evaluator.streams import Stream
from recorder import EpisodeWriter
from replay import open_log
from replay.info import log_info
from replay.runner import EpisodeSource, ReplayConfig, Replayer, resolve_episode
from schemas import messages as m
from schemas.records import (
    FAILURE_CONTEXT_SEEDS,
    ONSET_KEY,
    EpisodeMeta,
    FailureProvenance,
    PredictionOptions,
    PredictionProvenance,
    failed_seeds,
    format_seed_list,
    parse_seed_list,
)
from schemas.tables import EVAL_TABLES, INDEX_TABLES, PREDICTIONS, Column
from tests.conftest import write_episode
from vptwin_rt.errors import SchemaError, VPTwinError
from vptwin_rt.predictor.context import choose_context
from vptwin_rt.runtime import services
from vptwin_rt.twin.failures import FailurePlan

# -- metadata: the world seed and a prediction log's evaluation seed, named apart over one frozen wire field ------


def _record(**fields: str) -> dict[str, str]:
    """A metadata record as logs have always spelled it (`vptwin.episode`)."""
    base = {"episode_id": "ep", "family": "grasp_cup", "variant": "", "placement": "", "split": "", "setting": "",
            "outcome": "", "failure_mode": "", "fps": "15.0", "width": "0", "height": "0", "seed": "0",
            "source_episode": "", "provenance": "{}"}
    return base | fields


def test_the_wire_seed_reads_as_the_world_seed_or_a_prediction_logs_evaluation_seed_and_writes_back_unchanged():
    """Fails if a prediction log's `seed` (its evaluation seed, as every replay wrote it) is read as a world seed,
    if a recording's is not its world seed, or if the wire spells either otherwise (a recording's bytes are pinned:
    tests/test_recording_hashes.py)."""
    recording = _record(seed="1234", provenance='{"source": "proxy-real"}')
    meta = EpisodeMeta.from_strings(recording)
    assert (meta.world_seed, meta.eval_seed, meta.is_prediction) == (1234, 0, False)
    assert meta.to_strings() == recording and list(meta.to_strings()) == list(recording)
    prediction = _record(episode_id="ep.pred-copy", seed="3", source_episode="ep",
                         provenance='{"replay.name": "copy", "source.path": "/logs/ep.mcap"}')
    meta = EpisodeMeta.from_strings(prediction)
    assert (meta.world_seed, meta.eval_seed, meta.is_prediction) == (0, 3, True)
    assert meta.to_strings() == prediction
    assert EpisodeMeta.from_proto(meta.to_proto(5)) == meta
    # a seed the wire cannot hold is refused
    with pytest.raises(SchemaError, match="world_seed 2"):
        replace(meta, world_seed=2).to_strings()
    with pytest.raises(SchemaError, match="eval_seed 4"):
        EpisodeMeta("ep", "grasp_cup", eval_seed=4).to_strings()


def test_log_info_shows_the_metadata_as_the_log_spells_it(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    with EpisodeWriter(path, EpisodeMeta("ep", "grasp_cup", world_seed=11)):
        pass
    shown = log_info(path)["metadata"]
    assert shown["seed"] == 11 and "world_seed" not in shown and "eval_seed" not in shown


# -- a stream's options -------------------------------------------------------------------------------------------


def test_prediction_options_keep_their_keys_and_old_logs_take_the_training_seed_from_the_run_name():
    """Fails if an options key is renamed on disk (every log written before would lose it), if a log replayed
    before the training seeds were options loses the run name's seed, or if a malformed value passes silently."""
    options = PredictionOptions(observed_frames=2, start_mode="perturbed", eval_seed=1, context_seeds=(2, 5),
                                context_label="fail", model_group="vptwin", uses_seeds=True, setting="vlm-authored",
                                rollouts_sha256="r", replay_key="k", predictor_options={"decoder_steps": 1},
                                stage1_seed=4, train_seed=5)
    written = options.to_options()
    assert written == {"n_context": "2", "start": "perturbed", "eval_seed": "1", "context_seeds": "2,5",
                       "context_label": "fail", "model_group": "vptwin", "uses_seeds": "true",
                       "setting": "vlm-authored", "rollouts_sha256": "r", "replay_key": "k",
                       "predictor_options": '{"decoder_steps": 1}', "stage1_seed": "4", "stage2_seed": "5"}
    assert PredictionOptions.from_info(m.PredictionInfo(model_id="x", options=written)) == options
    old = dict(written)
    del old["stage1_seed"], old["stage2_seed"]
    read = PredictionOptions.from_info(m.PredictionInfo(model_id="vptwin-core:grasp_cup:vptwin-s2", options=old))
    assert (read.train_seed, read.stage1_seed) == (2, None)
    assert PredictionOptions.from_info(m.PredictionInfo(model_id="copy-last")) == PredictionOptions()
    with pytest.raises(SchemaError, match="context_seeds"):
        PredictionOptions.from_info(m.PredictionInfo(options={"context_seeds": "2;5"}))


def test_prediction_provenance_round_trips_and_carries_the_onset():
    made_from = PredictionProvenance(source_path="/e.mcap", source_sha256="s", source_topic="/camera", rollouts_path="",
                                     rollouts_sha256="", predictor_spec="copy-last", model_id="copy-last",
                                     checkpoint_hash="", replay_name="copy", failure_onset=5)
    written = made_from.to_provenance()
    assert written["source.path"] == "/e.mcap" and written[ONSET_KEY] == "5" and written["replay.name"] == "copy"
    assert PredictionProvenance.from_provenance(written) == made_from


# -- seed lists, pools and the failure log's provenance -----------------------------------------------------------


def test_one_seed_list_format_for_the_options_the_config_and_the_banks():
    assert parse_seed_list("0, 2,5,") == [0, 2, 5] and parse_seed_list("") == []
    assert format_seed_list([0, 2, 5]) == "0,2,5" and parse_seed_list(format_seed_list(range(4))) == [0, 1, 2, 3]
    assert ReplayConfig(logs=("x",), predictor="copy-last", name="n", out="o", context_seeds="0,2").seed_pool == [0, 2]
    with pytest.raises(VPTwinError, match="--context-seeds: expected a comma list"):
        ReplayConfig(logs=("x",), predictor="copy-last", name="n", out="o", context_seeds="0-2")
    bank = EpisodeMeta("b", "grasp_cup", provenance={"bank.failed_seeds": format_seed_list([1, 3])})
    assert failed_seeds(bank) == [1, 3] and failed_seeds(EpisodeMeta("b", "grasp_cup")) is None


def test_the_failure_plan_records_the_onset_the_replay_reads():
    """Fails if FailurePlan's `onset` field is renamed (`vptwin replay --start perturbed` reads ONSET_KEY)."""
    plan = FailurePlan(mode="grasp", onset=12, arm="right", signs=(1, 1, -1), scale=1.0, wander_amplitude_m=0.03,
                       wander_period_frames=20.0, wander_direction=(1.0, 0.0, 0.0), gripper_mode="inversion",
                       toggle_intervals=(), hold_other_arm=False)
    written = FailureProvenance(plan=plan.record(), outcome_mode="dropped", outcome_reason="r", attempt=0,
                                usd_seed0="u").to_provenance()
    assert written[ONSET_KEY] == "12"
    assert parse_seed_list(written["conditioning_seeds"]) == list(FAILURE_CONTEXT_SEEDS)
    with pytest.raises(SchemaError, match=ONSET_KEY):
        FailureProvenance(plan={"failure.mode": "grasp"}, outcome_mode="", outcome_reason="", attempt=0, usd_seed0="")


# -- the database columns: one definition for the DDL, the migrations, the inserts and the shards -----------------


def _described(con, table: str) -> list[tuple[str, str]]:
    return [(r[0], r[1]) for r in con.execute(f"DESCRIBE {table}").fetchall()]


def test_the_ddl_the_inserts_and_the_shards_come_from_one_column_list(tmp_path: Path) -> None:
    """Fails if a table's columns are spelled anywhere but `schemas.tables`: the created table, the evaluator's
    insert lists and the shards' CSV columns must all be the definition's, and a column added to a definition
    appears in the created table and in every row the table takes."""
    con = duckdb.connect(str(tmp_path / "x.duckdb"))
    for table in EVAL_TABLES + INDEX_TABLES:
        con.execute(table.ddl())
        assert _described(con, table.name) == [(c.name, c.type) for c in table.columns]
        keys = con.execute("SELECT constraint_column_names FROM duckdb_constraints() WHERE table_name = ? AND "
                           "constraint_type = 'PRIMARY KEY'", [table.name]).fetchall()
        assert [tuple(k) for (k,) in keys] == [table.key]
    assert D.TABLES == tuple(t.name for t in EVAL_TABLES)
    assert all(columns == next(t.names for t in EVAL_TABLES if t.name == name)
               for name, (columns, _) in SHARD_TABLES.items())
    assert (D.PREDICTION_COLUMNS, D.POOLED_COLUMNS) == (PREDICTIONS.names, EVAL_TABLES[3].names)
    grown = replace(PREDICTIONS, name="predictions_grown", columns=(*PREDICTIONS.columns, Column("probe", "INTEGER")))
    con.execute(grown.ddl())
    assert _described(con, grown.name)[-1] == ("probe", "INTEGER")
    row = dict.fromkeys(PREDICTIONS.names) | {"pred_path": "p", "name": "n"}
    with pytest.raises(ValueError, match="probe"):
        grown.row(row)
    D.insert_rows(con, grown, [row | {"probe": 7}])
    assert con.execute("SELECT pred_path, probe FROM predictions_grown").fetchall() == [("p", 7)]


def test_a_database_written_before_a_column_existed_gets_it_with_null_in_its_rows(tmp_path: Path) -> None:
    """The ALTERs come from the same definition: an older database (its tables as created before the training
    seeds, the pooled rows' inputs hash and the decided-trial count were columns) keeps its rows and gains them."""
    con = duckdb.connect(str(tmp_path / "old.duckdb"))
    for table in EVAL_TABLES:
        kept = [c for c in table.columns if not c.added]
        con.execute(replace(table, columns=tuple(kept)).ddl())
    con.execute("INSERT INTO predictions (pred_path, name, model_id) VALUES ('p', 'n', 'vptwin-core:g:vptwin-s1')")
    D.ensure_tables(con)
    for table in EVAL_TABLES:
        assert _described(con, table.name) == [(c.name, c.type) for c in table.columns]
    assert con.execute("SELECT pred_path, train_seed, stage1_seed FROM predictions").fetchall() == [("p", None, None)]


def test_the_scorers_rows_are_the_tables_columns():
    """Fails if a scorer's row names a column its table does not have, or lacks one (`Table.row` checks)."""
    rng = np.random.default_rng(0)
    real = rng.integers(0, 256, (4, 16, 16, 3), dtype=np.uint8)
    row = dict.fromkeys(PREDICTIONS.names) | {"pred_path": "p", "name": "n", "n_source_frames": 5, "n_context": 1,
                                             "context_k": 0, "eval_seed": 0}
    stream = Stream(Path("p"), "n", row, times=np.arange(1, 5), t_ns=np.arange(1, 5) * 10, pred=real[::-1].copy(),
                    real=real)
    frames, episodes = scoring.score_stream(stream, None, "no weights")
    tables = {t.name: t for t in EVAL_TABLES}
    assert len({tables["frame_metrics"].row(r) for r in frames}) == 4
    assert [tables["episode_metrics"].row(r)[2] for r in episodes] == ["full", "prefix30"]
    pooled = scoring.pooled_rows(D.group_key(row), [stream], {}, {"fid": "off", "fvd": "off"}, None, [])
    assert [tables["pooled_metrics"].row(r | {"inputs_sha256": ""})[8] for r in pooled] == ["fid", "fvd"]
    tables["predictions"].row(row)


# -- the context: the replay runner chooses it, for every predictor, and the runtime records what was shown --------


def _micro_checkpoint(directory: Path) -> Path:
    import torch

    from vptwin_rt.predictor import checkpoint as ckpt
    from vptwin_rt.predictor.model import VPTwinCore
    from vptwin_rt.predictor.synthetic import micro_config

    torch.manual_seed(0)
    model = VPTwinCore(micro_config(horizon=8, context_slots=4))
    directory.mkdir()
    ckpt.write_manifest(directory, ckpt.new_manifest(model.config, "grasp_cup"))
    ckpt.save_weights(directory, model, 1)
    ckpt.save_weights(directory, model, 2)
    return directory


def _replay_seen(config: ReplayConfig, source: EpisodeSource):
    """(the request the predictor was handed, the written log's info) of one replay."""
    replayer = Replayer(config)
    seen = []
    predict = replayer.predictor.predict
    replayer.predictor.predict = lambda request: (seen.append(request), predict(request))[1]
    result = replayer.run(source)
    with open_log(result.out) as log:
        return replayer.predictor, seen[0], log.prediction_info(config.name)


def test_the_runner_chooses_the_context_and_a_checkpoint_is_shown_exactly_those_rollouts(tmp_path: Path) -> None:
    """Fails if the runner hands a checkpoint predictor the whole pool (to choose from again), or if the info
    records other rollouts than the request carried; k = 0 is an empty stack."""
    ckpt = _micro_checkpoint(tmp_path / "ckpt")
    source = resolve_episode(write_episode(tmp_path / "ep.mcap", n=8, seeds=6), None, None)
    for k, seed, pool in ((3, 1, None), (2, 0, "0,2,5"), (0, 0, None)):
        config = ReplayConfig(logs=(str(source.given),), predictor=str(ckpt), name=f"k{k}", out=str(tmp_path / "p"),
                              context_k=k, seed=seed, context_seeds=pool)
        _, request, info = _replay_seen(config, source)
        chosen = choose_context(list(range(6)), k, seed, config.seed_pool)
        assert request.seed_ids == chosen and request.seed_frames.shape == (len(chosen), 8, 32, 32, 3)
        assert info.context_k == len(chosen)
        assert PredictionOptions.from_info(info).context_seeds == tuple(chosen)


def test_the_runtimes_info_counts_the_rollouts_shown_and_names_the_observed_frames_apart():
    """Fails if the predictor service writes the observed frames into context_k (distinct rollouts shown)."""
    from vptwin_rt.predictor.interface import PredictionRequest, load_predictor

    rng = np.random.default_rng(0)
    clips = rng.integers(0, 256, (2, 5, 16, 16, 3), dtype=np.uint8)
    request = PredictionRequest(clips[0, :2].copy(), np.zeros((5, 14), np.float32), clips, [0, 1], 15.0)
    for spec, shown in (("sim-seed0", (0, 1)), ("copy-last", ())):
        info, _ = services.read_prediction(services.serve_predict(load_predictor(spec), services.predict_request(
            "p", request), spec), "p")
        options = PredictionOptions.from_info(info)
        assert (info.context_k, options.context_seeds, options.observed_frames) == (len(shown), shown, 2)
