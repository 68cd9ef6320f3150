"""`vptwin log validate|info|recover` as a user runs them, on good and bad inputs."""

from __future__ import annotations

import json

import numpy as np
from mcap.writer import Writer

from recorder import EpisodeWriter
from schemas.records import EpisodeMeta, SeedParams
from tests.conftest import frame_time, run_cli, synthetic_frame, write_episode


def test_valid_log_passes(episode):
    result = run_cli("log", "validate", episode)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 of 1 file(s) valid" in result.stderr


def test_bad_files_get_one_line_each(tmp_path, episode):
    (tmp_path / "random.mcap").write_bytes(np.random.default_rng(0).bytes(5000))
    (tmp_path / "empty.mcap").write_bytes(b"")
    data = episode.read_bytes()
    (tmp_path / "truncated.mcap").write_bytes(data[: len(data) // 2])
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/chatter", "json", 0)
        w.add_message(ch, 1, b'{"a": 1}', 1)
        w.finish()
    files = [tmp_path / n for n in ("random.mcap", "empty.mcap", "truncated.mcap", "foreign.mcap")]
    result = run_cli("log", "validate", *files)
    assert result.returncode == 1
    assert "Traceback" not in result.stdout + result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 4
    assert "random.mcap: not an MCAP file" in lines[0]
    assert "empty.mcap: empty file" in lines[1]
    assert "truncated.mcap: truncated or unfinished MCAP" in lines[2] and "vptwin log recover" in lines[2]
    assert "foreign.mcap: no 'vptwin.episode' metadata" in lines[3]
    info = run_cli("log", "info", tmp_path / "random.mcap")
    assert info.returncode == 1 and info.stderr.count("\n") == 1 and "not an MCAP file" in info.stderr


def _raw_log(path, build):
    """Write a log bypassing the writer's own checks, to test the validator's."""
    from mcap.well_known import MessageEncoding, SchemaEncoding

    from schemas import messages as m
    from schemas import topics

    meta = EpisodeMeta("raw", "grasp_cup", outcome="success")
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="vptwin", library="test")
        ids = {}

        def channel(topic):
            if topic.name not in ids:
                sid = w.register_schema(topic.schema_name, SchemaEncoding.Protobuf,
                                        m.file_descriptor_set(topic.schema))
                ids[topic.name] = w.register_channel(topic.name, MessageEncoding.Protobuf, sid)
            return ids[topic.name]

        def put(topic, t, msg, seq):
            w.add_message(channel(topic), t, msg.SerializeToString(), t, seq)

        build(put, m, topics)
        put(topics.EPISODE_META, 0, meta.to_proto(), 0)
        w.add_metadata("vptwin.episode", meta.to_strings())
        w.finish()


def test_invariant_violations_name_topic_and_index(tmp_path):
    def build(put, m, topics):
        for i in range(4):
            t = frame_time(i) if i != 2 else frame_time(0)  # time goes back at message 2
            size = 16 if i != 3 else 8  # frame 3 has another size
            img = synthetic_frame(i, size)
            put(topics.CAMERA, t, m.RawImage(width=size, height=size, encoding="rgb8", step=size * 3,
                                             data=img.tobytes()), i)
            values = [0.0] * 14 if i != 1 else [float("nan")] + [0.0] * 13
            joints = [m.JointState(name=n, position=v) for n, v in zip(topics.JOINT_NAMES, values)]
            put(topics.ACTION, t, m.JointStates(joints=joints if i != 3 else joints[:13]), i)
        put(topics.seed_camera(0), frame_time(0) + 5, m.RawImage(width=16, height=16, encoding="rgb8", step=48,
                                                                 data=bytes(16 * 16 * 3)), 0)

    path = tmp_path / "broken.mcap"
    _raw_log(path, build)
    result = run_cli("log", "validate", path, "--json")
    assert result.returncode == 1
    problems = json.loads(result.stdout)["problems"]
    text = [f"{p['topic']}|{p['index']}|{p['message']}" for p in problems]
    assert any(s.startswith("/camera/third_view/image|2|log time") for s in text), text
    assert any(s.startswith("/camera/third_view/image|3|frame is 8x8, expected 16x16") for s in text), text
    assert any(s.startswith("/robot/action|1|expected 14 finite values, got non-finite left_joint1") for s in text)
    assert any(s.startswith("/robot/action|3|") and "13 joints, expected 14" in s for s in text), text
    assert any(s.startswith("/sim/seed/0/image|None|") and "no /sim/seed/0/rollout" in s for s in text), text
    assert any(s.startswith("/sim/seed/0/image|None|1 frames not time-aligned") for s in text), text


def test_missing_required_metadata_and_channel(tmp_path):
    path = tmp_path / "nometa.mcap"
    with EpisodeWriter(path, EpisodeMeta("x", "fold_laundry")) as w:
        w.add_frame(frame_time(0), synthetic_frame(0))
    result = run_cli("log", "validate", path)
    assert result.returncode == 1
    assert "metadata: family 'fold_laundry' is not one of" in result.stdout
    assert "/robot/action: missing channel" in result.stdout


def test_seed_misalignment_detected(tmp_path):
    path = tmp_path / "misaligned.mcap"
    with EpisodeWriter(path, EpisodeMeta("x", "grasp_cup")) as w:
        for i in range(3):
            w.add_frame(frame_time(i), synthetic_frame(i))
            w.add_action(frame_time(i), np.zeros(14))
            w.add_seed_frame(1, frame_time(i) + 1000, synthetic_frame(i), SeedParams(1) if i == 0 else None)
    result = run_cli("log", "validate", path)
    assert result.returncode == 1 and "/sim/seed/1/image: 3 frames not time-aligned" in result.stdout


def test_info_text_and_json(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", seeds=2)
    text = run_cli("log", "info", path)
    assert text.returncode == 0
    assert "family=grasp_cup" in text.stdout and "rollout seeds: 0, 1" in text.stdout
    assert "/camera/third_view/image" in text.stdout
    data = json.loads(run_cli("log", "info", path, "--json").stdout)
    counts = {c["topic"]: c["messages"] for c in data["channels"]}
    assert counts["/camera/third_view/image"] == 20 and counts["/sim/seed/1/image"] == 20
    assert data["metadata"]["outcome"] == "success"


def test_recover_refuses_garbage_and_existing_output(tmp_path, episode):
    (tmp_path / "junk.mcap").write_bytes(b"hello world")
    result = run_cli("log", "recover", tmp_path / "junk.mcap", tmp_path / "out.mcap")
    assert result.returncode == 1 and "not an MCAP file" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "out.mcap").exists()
    result = run_cli("log", "recover", episode, episode.with_name("ep2.mcap"))
    assert result.returncode == 0 and "could not recover 0 message(s)" in result.stdout
    result = run_cli("log", "recover", episode, episode.with_name("ep2.mcap"))
    assert result.returncode == 1 and "already exists" in result.stderr
