"""Every schema round-trips through the writer and the reader; the writer rejects bad data."""

from __future__ import annotations

import numpy as np
import pytest

from recorder import EpisodeWriter
from replay import open_log
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta, SeedParams
from tests.conftest import frame_time, synthetic_frame, write_episode
from vptwin_rt.errors import SchemaError, VPTwinError


def test_every_schema_round_trips(tmp_path):
    meta = EpisodeMeta("ep7", "open_close_drawer", variant="v1", placement="centre", split="test",
                       setting="measured-catalog", world_seed=7, source_episode="src", provenance={"source": "test"})
    path = tmp_path / "all.mcap"
    plan = m.SymbolicPlan(trial_id="t1", substage=1, round=2, steps=["reach handle", "pull"], rationale="r")
    chunk = m.ActionChunk(trial_id="t1", substage=1, round=2, joint_names=list(topics.JOINT_NAMES),
                          values=np.arange(28, dtype=np.float32).tolist(), frames=2, fps=15.0)
    verdict = m.JudgeVerdict(trial_id="t1", substage=1, round=2, b_sim=True, b_vp=False, accepted=False,
                             feedback="drawer not open", backend_id="offline-rules")
    outcome = m.TrialOutcome(trial_id="t1", planner="vptwin", accepted=True, executed_success=False, rounds=3,
                             failure_mode="never-open")
    info = m.PredictionInfo(name="core", model_id="vptwin-core/open_close_drawer", checkpoint_hash="ab" * 32,
                            context_k=10, start_frame=1, source_episode="ep7", options={"steps": "3"})
    params = SeedParams(2, setting="measured-catalog", physics={"drawer_effort": 3.5, "tier": "mild"},
                        perturbation_axis="+x", perturbation_mm=4.0, twin_usd="cd" * 32)
    with EpisodeWriter(path, meta) as w:
        for i in range(5):
            t = frame_time(i)
            w.add_frame(t, synthetic_frame(i))
            w.add_action(t, np.linspace(-1, 1, 14) * i)
            w.add_joint_state(t, np.linspace(0, 1, 14) + i)
            w.add_object_poses(t, ["drawer", "cube"], [[0, 0.1, 0.8], [i, 0, 0]], [[1, 0, 0, 0], [0, 1, 0, 0]])
            w.add_seed_frame(2, t, synthetic_frame(i, seed=3), params if i == 0 else None)
            w.add_prediction_frame("core", t, synthetic_frame(i, seed=9), info if i == 0 else None)
        for topic, msg in ((topics.PLAN, plan), (topics.ACTION_CHUNK, chunk), (topics.VERDICT, verdict),
                           (topics.TRIAL_OUTCOME, outcome)):
            w.add_message(topic, frame_time(5), msg)
        w.attach("twin.usda", "text/plain", b"#usda 1.0\n")

    log = open_log(path)
    assert log.meta == meta
    t, frames = log.frames()
    assert list(t) == [frame_time(i) for i in range(5)]
    assert all(np.array_equal(frames[i], synthetic_frame(i)) for i in range(5))
    _, actions = log.actions()
    np.testing.assert_allclose(actions[3], np.linspace(-1, 1, 14) * 3, rtol=1e-6)
    _, q = log.joint_states()
    np.testing.assert_allclose(q[4], np.linspace(0, 1, 14) + 4, rtol=1e-6)
    tp, names, pos, quat = log.object_poses()
    assert names == ["drawer", "cube"] and pos.shape == (5, 2, 3) and pos[4, 1, 0] == 4
    np.testing.assert_array_equal(quat[0, 1], [0, 1, 0, 0])
    assert log.seed_ids() == [2] and log.seed_params(2) == params
    assert np.array_equal(log.seed_frames(2)[1][1], synthetic_frame(1, seed=3))
    assert log.prediction_names() == ["core"]
    got_info = log.prediction_info("core")
    assert got_info.model_id == info.model_id and dict(got_info.options) == {"steps": "3"}
    assert np.array_equal(log.prediction_frames("core")[1][4], synthetic_frame(4, seed=9))
    for topic, msg in ((topics.PLAN, plan), (topics.ACTION_CHUNK, chunk), (topics.VERDICT, verdict),
                       (topics.TRIAL_OUTCOME, outcome)):
        [(_, got)] = log.records(topic)
        got.ClearField("timestamp")
        assert got == msg
    assert log.attachments() == {"twin.usda": b"#usda 1.0\n"}
    # channels carry the registry's schema names, sequence numbers count per channel
    assert log.schema_name(topics.CAMERA.name) == "foxglove.RawImage"
    seqs = [msg.sequence for _, _, msg in log.raw_messages([topics.ACTION.name])]
    assert seqs == list(range(5))


def test_files_open_with_standard_protobuf_decoder(episode):
    """A generic MCAP protobuf decoder (as Foxglove/Rerun use) reads our channels from the embedded schemas."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(episode, "rb") as f:
        decoded = {ch.topic: msg for _, ch, _, msg in
                   make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()}
    assert decoded[topics.CAMERA.name].encoding == "rgb8"
    assert len(decoded[topics.ACTION.name].joints) == 14
    assert decoded[topics.EPISODE_META.name].family == "grasp_cup"


def test_seek_by_time_and_windows(episode):
    log = open_log(episode)
    t, frames = log.frames()
    got_t, img = log.frame_at(t[7] - 1)
    assert got_t == t[7] and np.array_equal(img, frames[7])
    in_range = [tt for _, tt, _ in log.messages([topics.CAMERA.name], start_ns=t[3], end_ns=t[6])]
    assert in_range == list(t[3:6])
    windows = list(log.windows(10, stride=5))
    assert [w.start for w in windows] == [0, 5, 10]
    w = windows[1]
    assert w.frames.shape == (10, 32, 32, 3) and w.actions.shape == (10, 14)
    assert w.seed_frames.shape == (3, 10, 32, 32, 3) and w.seed_ids == [0, 1, 2]
    assert np.array_equal(w.seed_frames[1, 0], synthetic_frame(5, seed=2))


def test_writer_rejects_bad_data(tmp_path):
    w = EpisodeWriter(tmp_path / "bad.mcap", EpisodeMeta("e", "grasp_cup"))
    with pytest.raises(SchemaError, match="14 joint values"):
        w.add_action(0, np.zeros(13))
    with pytest.raises(SchemaError, match="non-finite values for left_joint2"):
        w.add_action(0, np.array([0, np.nan] + [0] * 12))
    with pytest.raises(SchemaError, match="HxWx3 uint8"):
        w.add_frame(0, np.zeros((8, 8, 3), np.float32))
    w.add_frame(10, np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(SchemaError, match="differs from the log"):
        w.add_frame(20, np.zeros((9, 8, 3), np.uint8))
    with pytest.raises(SchemaError, match="goes back"):
        w.add_frame(5, np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(SchemaError, match="SeedParams"):
        w.add_seed_frame(1, 20, np.zeros((8, 8, 3), np.uint8))
    w.close()
    with pytest.raises(VPTwinError, match="already exists"):
        EpisodeWriter(tmp_path / "bad.mcap", EpisodeMeta("e", "grasp_cup"))


def test_temporary_name_until_closed(tmp_path):
    path = tmp_path / "ep.mcap"
    w = EpisodeWriter(path, EpisodeMeta("e", "grasp_cup"))
    w.add_frame(0, np.zeros((8, 8, 3), np.uint8))
    assert not path.exists() and (tmp_path / "ep.mcap.partial").exists()
    w.close()
    assert path.exists() and not (tmp_path / "ep.mcap.partial").exists()


def test_exception_keeps_partial_and_publishes_nothing(tmp_path):
    path = tmp_path / "ep.mcap"
    with pytest.raises(RuntimeError), EpisodeWriter(path, EpisodeMeta("e", "grasp_cup")) as w:
        w.add_frame(0, np.zeros((8, 8, 3), np.uint8))
        raise RuntimeError("controller crashed")
    assert not path.exists() and (tmp_path / "ep.mcap.partial").exists()


def test_chunks_sized_for_random_access(tmp_path):
    path = write_episode(tmp_path / "big.mcap", n=120, size=128)
    log = open_log(path)
    sizes = [c.uncompressed_size for c in log.summary.chunk_indexes]
    assert len(sizes) > 10
    assert max(sizes[:-1]) <= 256 * 1024 and np.median(sizes) >= 64 * 1024
    assert {c.compression for c in log.summary.chunk_indexes} == {"zstd"}


def test_fast_joint_encoding_is_byte_identical_to_protobuf():
    from recorder.writer import encode_joint_states

    rng = np.random.default_rng(3)
    for t in (0, 1, 1_000_000_007, 2**62):
        values = rng.normal(size=14) * 10.0 ** rng.integers(-8, 8)
        values[3] = 0.0
        reference = m.JointStates(timestamp=m.timestamp(t), joints=[
            m.JointState(name=n, position=float(v)) for n, v in zip(topics.JOINT_NAMES, values)])
        assert encode_joint_states(t, values, "test") == reference.SerializeToString()
