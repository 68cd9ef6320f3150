"""LeRobot datasets in and out: `vptwin import lerobot` reads v2.1 and v3.0 datasets written here the way
LeRobot lays them out (independently of our exporter, so a layout mistake on both sides cannot cancel out);
`vptwin export lerobot` writes the v3.0 / v2.1 layout, which our importer and, when available, LeRobot's own
loader read back; bad input is one line, exit 1, nothing left behind."""

from __future__ import annotations

import json
import os
import subprocess
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from recorder.importers.lerobot import import_lerobot
from recorder.writer import EpisodeWriter
from replay.exporters.lerobot import export_lerobot
from replay.log import open_log
from replay.validate import validate
from schemas import topics
from schemas.records import EpisodeMeta
from tests.conftest import frame_time, run_cli, write_episode
from vptwin_rt.errors import VPTwinError

FPS = 15
SIZE = 32
ALOHA_NAMES = [f"{side}_{j}" for side in ("left", "right")
               for j in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")]


def smooth_frame(i: int, episode: int = 0, size: int = SIZE) -> np.ndarray:
    """Smooth, per-frame distinct colours: h264 keeps them above 30 dB (noise would not be)."""
    yy, xx = np.mgrid[0:size, 0:size] / size
    r = 128 + 80 * np.sin(2 * np.pi * (xx + i / 20 + episode / 7))
    g = 128 + 80 * np.cos(2 * np.pi * (yy * 0.7 + i / 30))
    b = 100 + 60 * xx * yy + 4 * i + 20 * episode
    return np.stack([r, g, b], -1).round().astype(np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / mse)) if mse else float("inf")


def _mp4(path: Path, frames: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(FPS), options={"crf": "18", "g": "2"})
        stream.width, stream.height, stream.pix_fmt = SIZE, SIZE, "yuv420p"
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts = i
            container.mux(stream.encode(frame))
        container.mux(stream.encode())


def _vectors(n: int, episode: int, dim: int, offset: float) -> np.ndarray:
    return (np.arange(n)[:, None] * 0.01 + np.arange(dim)[None] * 0.1 + episode + offset).astype(np.float32)


def make_dataset(root: Path, version: str, *, lengths=(10, 8, 12), dim: int = 14, names=None,
                 cameras=("observation.images.top", "observation.images.wrist")) -> dict:
    """A LeRobot dataset as LeRobot writes it: v3.0 packs the episodes into one parquet and one mp4 per camera
    (episodes one after another), v2.1 has a file of each per episode and the chunk folder before the key."""
    names = names or (list(reversed(topics.JOINT_NAMES)) if version == "v3.0" else ALOHA_NAMES)
    vector = {"dtype": "float32", "shape": [dim],
              "names": names[:dim] if version == "v3.0" else {"motors": names[:dim]}}
    features = {"observation.state": vector, "action": vector}
    for key in cameras:
        features[key] = {"dtype": "video", "shape": [SIZE, SIZE, 3], "names": ["height", "width", "channels"],
                         "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p"}}
    for key, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                       ("index", "int64"), ("task_index", "int64")):
        features[key] = {"dtype": dtype, "shape": [1], "names": None}
    truth = {"frames": [], "action": [], "state": []}
    tables, episodes, start = [], [], 0
    for e, n in enumerate(lengths):
        frames = np.stack([smooth_frame(i, e) for i in range(n)])
        action, state = _vectors(n, e, dim, 0.0), _vectors(n, e, dim, 0.5)
        truth["frames"].append(frames)
        truth["action"].append(action)
        truth["state"].append(state)
        table = pa.table({
            "observation.state": pa.array(list(state), pa.list_(pa.float32())),
            "action": pa.array(list(action), pa.list_(pa.float32())),
            "timestamp": pa.array(np.arange(n, dtype=np.float32) / FPS),
            "frame_index": pa.array(np.arange(n, dtype=np.int64)),
            "episode_index": pa.array(np.full(n, e, np.int64)),
            "index": pa.array(np.arange(start, start + n, dtype=np.int64)),
            "task_index": pa.array(np.zeros(n, np.int64)),
        })
        row = {"episode_index": e, "tasks": ["pick the cube"], "length": n}
        if version == "v3.0":
            tables.append(table)
            row.update({"data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": start,
                        "dataset_to_index": start + n})
            for key in cameras:
                row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                            f"videos/{key}/from_timestamp": start / FPS,
                            f"videos/{key}/to_timestamp": (start + n) / FPS})
        else:
            path = root / f"data/chunk-000/episode_{e:06d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            for key in cameras:  # the wrist camera sees the picture mirrored, so a wrong camera choice shows
                _mp4(root / f"videos/chunk-000/{key}/episode_{e:06d}.mp4",
                     frames[:, ::-1] if "wrist" in key else frames)
        episodes.append(row)
        start += n
    info = {"codebase_version": version, "robot_type": "aloha", "total_episodes": len(lengths),
            "total_frames": start, "total_tasks": 1, "chunks_size": 1000, "fps": FPS,
            "splits": {"train": f"0:{len(lengths)}"}, "features": features}
    (root / "meta").mkdir(parents=True, exist_ok=True)
    if version == "v3.0":
        info["data_path"] = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        info["video_path"] = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        (root / "data/chunk-000").mkdir(parents=True)
        pq.write_table(pa.concat_tables(tables), root / "data/chunk-000/file-000.parquet")
        all_frames = np.concatenate(truth["frames"])
        for key in cameras:
            _mp4(root / f"videos/{key}/chunk-000/file-000.mp4", all_frames[:, ::-1] if "wrist" in key else all_frames)
        (root / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episodes), root / "meta/episodes/chunk-000/file-000.parquet")
        pq.write_table(pa.table({"task_index": [0], "task": ["pick the cube"]}), root / "meta/tasks.parquet")
    else:
        info["data_path"] = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
        info["video_path"] = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        (root / "meta/episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in episodes))
        (root / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "pick the cube"}) + "\n")
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return truth


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_import_dataset(tmp_path: Path, version: str) -> None:
    truth = make_dataset(tmp_path / "ds", version)
    results = import_lerobot(tmp_path / "ds", tmp_path / "logs", "grasp_cup", split="train", progress=False)
    assert [r.frames for r in results] == [10, 8, 12]
    for e, result in enumerate(results):
        assert validate(result.out) == []
        with open_log(result.out) as log:
            t, frames, actions = log.frames_and_actions()
            _, states = log.joint_states()
            meta = log.meta
        # v3.0 names the joints (reversed): mapped back by name; v2.1 names ALOHA's: copied in order
        expected_action = truth["action"][e][:, ::-1] if version == "v3.0" else truth["action"][e]
        expected_state = truth["state"][e][:, ::-1] if version == "v3.0" else truth["state"][e]
        np.testing.assert_array_equal(actions, expected_action)
        np.testing.assert_array_equal(states, expected_state)
        np.testing.assert_array_equal(t, np.round(np.arange(len(t)) * 1e9 / FPS).astype(np.int64))
        # each episode gets its own frames (a wrong from_timestamp or seek would shift them), within codec loss
        score = psnr(frames, truth["frames"][e])
        print(f"{version} episode {e}: PSNR {score:.1f} dB")
        assert score > 30
        assert psnr(frames, truth["frames"][e][::-1]) < score - 3  # frame order
        assert meta.fps == FPS and meta.family == "grasp_cup" and meta.provenance["camera"] == "observation.images.top"
        assert meta.provenance["task"] == "pick the cube"


def test_camera_choice_and_unknown_camera(tmp_path: Path) -> None:
    truth = make_dataset(tmp_path / "ds", "v3.0", lengths=(6,))
    [result] = import_lerobot(tmp_path / "ds", tmp_path / "logs", "grasp_cup", camera="wrist", progress=False)
    with open_log(result.out) as log:
        assert psnr(log.frames()[1], truth["frames"][0][:, ::-1]) > 30
    with pytest.raises(VPTwinError, match="no camera 'cam_high'.*observation.images.top, observation.images.wrist"):
        import_lerobot(tmp_path / "ds", tmp_path / "logs2", "grasp_cup", camera="cam_high", progress=False)


def test_single_arm_dataset_is_refused_in_one_line_through_the_cli(tmp_path: Path) -> None:
    make_dataset(tmp_path / "ds", "v3.0", lengths=(5,), dim=6)
    out = tmp_path / "logs"
    result = run_cli("import", "lerobot", tmp_path / "ds", "--out", out, "--family", "grasp_cup")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert "'action' has shape [6], expected [14]" in result.stderr and "--action-key" in result.stderr
    assert "observation.state [6]" in result.stderr  # the keys there are, with their shapes
    assert not out.exists() or not any(out.iterdir())


def test_hub_id_is_refused(tmp_path: Path) -> None:
    result = run_cli("import", "lerobot", "lerobot/aloha_sim", "--out", tmp_path / "logs", "--family", "grasp_cup",
                     cwd=tmp_path)
    assert result.returncode == 1 and result.stderr.count("\n") == 1, result.stderr
    assert "nothing is fetched from a hub" in result.stderr and "download the dataset first" in result.stderr


def _break(root: Path, how: str) -> Path:
    if how == "no-info":
        (root / "meta/info.json").unlink()
        return root / "meta/info.json"
    if how == "parquet":
        path = root / "data/chunk-000/file-000.parquet"
        path.write_bytes(path.read_bytes()[:200])
        return path
    path = root / "videos/observation.images.top/chunk-000/file-000.mp4"
    if how == "truncated-mp4":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    elif how == "short-video":  # the video holds fewer frames than the parquet has rows
        _mp4(path, np.stack([smooth_frame(i) for i in range(20)]))
    return path


@pytest.mark.parametrize("how, expected", [
    ("no-info", "missing"),
    ("parquet", "not a readable parquet file"),
    ("truncated-mp4", "not a decodable video|frames of episode"),
    ("short-video", "2 frames of episode 2 .* has 12 rows"),
])
def test_bad_datasets_fail_in_one_line_and_leave_nothing(tmp_path: Path, how: str, expected: str) -> None:
    make_dataset(tmp_path / "ds", "v3.0", cameras=("observation.images.top",))
    bad = _break(tmp_path / "ds", how)
    out = tmp_path / "logs"
    with pytest.raises(VPTwinError, match=expected) as err:
        import_lerobot(tmp_path / "ds", out, "grasp_cup", progress=False)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
    assert not out.exists() or not any(out.iterdir())  # episodes converted before the damage are gone too


def _smooth_episode(path: Path, n: int, e: int, *, seeds: int = 0) -> Path:
    from schemas.records import SeedParams

    with EpisodeWriter(path, EpisodeMeta(path.stem, "wipe_table" if e % 2 else "grasp_cup", split="test")) as w:
        for i in range(n):
            t = frame_time(i)
            w.add_step(t, frame=smooth_frame(i, e), action=np.linspace(-1, 1, 14) * i / 7 + e,
                       joint_state=np.linspace(1, -1, 14) * i / 9 - e)
            for k in range(seeds):
                w.add_seed_frame(k, t, smooth_frame(i + 3 * k, e), SeedParams(k) if i == 0 else None)
    return path


def test_export_v30_layout_column_by_column(tmp_path: Path) -> None:
    logs = [write_episode(tmp_path / "ep_a.mcap", n=10, seeds=2), write_episode(tmp_path / "ep_b.mcap", n=7, seeds=2,
                                                                              family="wipe_table")]
    out = tmp_path / "ds"
    result = run_cli("export", "lerobot", *logs, "--out", out)
    assert result.returncode == 0, result.stderr
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15
    assert info["total_episodes"] == 2 and info["total_frames"] == 17 and info["total_tasks"] == 2
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    cameras = ["observation.images.third_view", "observation.images.sim_seed0", "observation.images.sim_seed1"]
    for key in cameras:
        assert info["features"][key]["dtype"] == "video" and info["features"][key]["shape"] == [32, 32, 3]
        assert (out / f"videos/{key}/chunk-000/file-000.mp4").is_file()
    assert info["features"]["action"] == {"dtype": "float32", "shape": [14], "names": list(topics.JOINT_NAMES)}

    table = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert table.column_names == ["observation.state", "action", "timestamp", "frame_index", "episode_index",
                                  "index", "task_index"]
    assert table.schema.field("action").type == pa.list_(pa.float32(), 14)
    assert table.schema.field("observation.state").type == pa.list_(pa.float32(), 14)
    assert table.schema.field("timestamp").type == pa.float32()
    for name in ("frame_index", "episode_index", "index", "task_index"):
        assert table.schema.field(name).type == pa.int64()
    col = {name: table.column(name).to_numpy() for name in ("frame_index", "episode_index", "index", "task_index")}
    np.testing.assert_array_equal(col["index"], np.arange(17))
    np.testing.assert_array_equal(col["episode_index"], [0] * 10 + [1] * 7)
    np.testing.assert_array_equal(col["frame_index"], [*range(10), *range(7)])
    np.testing.assert_array_equal(col["task_index"], [0] * 10 + [1] * 7)
    np.testing.assert_allclose(table.column("timestamp").to_numpy(), np.r_[np.arange(10), np.arange(7)] / 15,
                               atol=1e-6)
    with open_log(logs[1]) as log:
        np.testing.assert_array_equal(np.stack(table.column("action").to_pylist()[10:]), log.actions()[1])

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["episode_index"], e["length"], e["dataset_from_index"], e["dataset_to_index"]) for e in episodes] \
        == [(0, 10, 0, 10), (1, 7, 10, 17)]
    assert episodes[1]["videos/observation.images.third_view/from_timestamp"] == pytest.approx(10 / 15)
    assert episodes[1]["videos/observation.images.third_view/to_timestamp"] == pytest.approx(17 / 15)
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["grasp_cup", "wipe_table"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert len(stats["action"]["mean"]) == 14 and np.shape(stats["observation.images.third_view"]["mean"]) == (3, 1, 1)
    assert stats["index"]["max"] == [16] and stats["action"]["count"] == [17]

    # our importer reads it back: the right camera of the right episode
    [_, second] = import_lerobot(out, tmp_path / "back", "grasp_cup", camera="third_view", progress=False)
    with open_log(second.out) as back, open_log(logs[1]) as src:
        np.testing.assert_array_equal(back.actions()[1], src.actions()[1])
        np.testing.assert_array_equal(back.joint_states()[1], src.joint_states()[1])


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_round_trip_export_import(tmp_path: Path, version: str) -> None:
    logs = [_smooth_episode(tmp_path / f"ep{e}.mcap", n, e, seeds=1) for e, n in enumerate((9, 12))]
    out = tmp_path / "ds"
    export_lerobot(logs, out, version=version, progress=False)
    if version == "v2.1":
        assert (out / "videos/chunk-000/observation.images.third_view/episode_000001.mp4").is_file()
        assert len((out / "meta/episodes_stats.jsonl").read_text().splitlines()) == 2
    back = import_lerobot(out, tmp_path / "back", "grasp_cup", progress=False)
    seeds = import_lerobot(out, tmp_path / "seeds", "grasp_cup", camera="sim_seed0", progress=False)
    for src_path, imported, seed in zip(logs, back, seeds):
        with open_log(src_path) as src, open_log(imported.out) as log, open_log(seed.out) as seed_log:
            np.testing.assert_array_equal(log.actions()[1], src.actions()[1])
            np.testing.assert_array_equal(log.joint_states()[1], src.joint_states()[1])
            score = psnr(log.frames()[1], src.frames()[1])
            seed_score = psnr(seed_log.frames()[1], src.seed_frames(0)[1])
            print(f"{version} {src_path.name}: real PSNR {score:.1f} dB, seed 0 PSNR {seed_score:.1f} dB")
            assert score > 30 and seed_score > 30


def test_predictions_join_their_episode_as_a_camera(tmp_path: Path) -> None:
    from replay.runner import ReplayConfig, replay_logs

    ep = _smooth_episode(tmp_path / "ep.mcap", 8, 0)
    [pred] = replay_logs(ReplayConfig(logs=(ep,), predictor="copy-last", name="copy", out=tmp_path / "pred"),
                         progress=False)
    export_lerobot([ep, pred.out], tmp_path / "ds", progress=False)
    [result] = import_lerobot(tmp_path / "ds", tmp_path / "back", "grasp_cup", camera="pred_copy", progress=False)
    with open_log(result.out) as log, open_log(pred.out) as p:
        frames = log.frames()[1]
        predicted = p.prediction_frames("copy")[1]
    n_missing = len(frames) - len(predicted)
    assert n_missing >= 1 and frames[:n_missing].max() < 20  # before the first prediction: black
    assert psnr(frames[n_missing:], predicted) > 30
    # a prediction without its episode is refused
    with pytest.raises(VPTwinError, match="source episode 'ep' is not among the logs"):
        export_lerobot([pred.out], tmp_path / "ds2", progress=False)


def test_rollout_bank_seeds_join_their_episode_as_cameras(tmp_path: Path) -> None:
    from schemas.artifacts import bank_path
    from schemas.records import SeedParams

    ep = _smooth_episode(tmp_path / "ep.mcap", 6, 0)
    bank = bank_path(ep, "measured-catalog")
    meta = EpisodeMeta("ep.rollouts", "grasp_cup", setting="measured-catalog", source_episode="ep")
    with EpisodeWriter(bank, meta, derived=True) as w:
        for i in range(6):
            for k in range(2):
                w.add_seed_frame(k, frame_time(i), smooth_frame(i + 5 * k, 1), SeedParams(k) if i == 0 else None)
    export_lerobot([tmp_path], tmp_path / "ds", progress=False)  # a folder: the episode and its bank
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    cameras = [k for k, v in info["features"].items() if v["dtype"] == "video"]
    assert cameras == ["observation.images.third_view", "observation.images.sim_measured-catalog_seed0",
                       "observation.images.sim_measured-catalog_seed1"]
    [seed1] = import_lerobot(tmp_path / "ds", tmp_path / "back", "grasp_cup", camera="sim_measured-catalog_seed1",
                             progress=False)
    with open_log(seed1.out) as log, open_log(bank) as b:
        assert psnr(log.frames()[1], b.seed_frames(1)[1]) > 30


def test_export_refuses_foreign_folders_and_replaces_only_with_overwrite(tmp_path: Path) -> None:
    ep = write_episode(tmp_path / "ep.mcap", n=4)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    result = run_cli("export", "lerobot", ep, "--out", foreign)
    assert result.returncode == 1 and "not a previous `vptwin export lerobot`" in result.stderr
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]

    out = tmp_path / "ds"
    export_lerobot([ep], out, progress=False)
    with pytest.raises(VPTwinError, match="pass --overwrite"):
        export_lerobot([ep], out, progress=False)
    export_lerobot([ep], out, version="v2.1", overwrite=True, progress=False)
    assert json.loads((out / "meta/info.json").read_text())["codebase_version"] == "v2.1"
    assert not (out / "data/chunk-000/file-000.parquet").exists()  # nothing of the previous export remains
    assert not list(tmp_path.glob("*.partial"))


@pytest.mark.skipif(not os.environ.get("VPTWIN_LEROBOT_PYTHON"),
                    reason="set VPTWIN_LEROBOT_PYTHON to a python with the lerobot package")
def test_lerobot_loader_opens_the_export(tmp_path: Path) -> None:
    logs = [write_episode(tmp_path / f"ep{e}.mcap", n=6 + e) for e in range(2)]
    export_lerobot(logs, tmp_path / "ds", progress=False)
    probe = ("import sys\ntry:\n    from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
             "except ImportError:  # the standalone lerobot-dataset package\n"
             "    from ledataset.datasets.lerobot_dataset import LeRobotDataset\n"
             "ds = LeRobotDataset('local/vptwin', root=sys.argv[1])\n"
             # the parquet row through LeRobot's own table (ds[7] would also decode the mp4s, which needs
             # torchcodec and a system FFmpeg, or torchvision < 0.22: neither is on every machine)
             "item = ds.hf_dataset[7]\nprint(len(ds), ds.num_episodes, tuple(item['action'].shape), "
             "int(item['episode_index']), sorted(ds.meta.video_keys) == sorted(ds.meta.camera_keys))")
    out = subprocess.run([os.environ["VPTWIN_LEROBOT_PYTHON"], "-c", probe, str(tmp_path / "ds")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "13 2 (14,) 1 True"  # row 7 is the second episode's first
