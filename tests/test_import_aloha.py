"""`vptwin import aloha-hdf5`: synthetic ALOHA/ACT episode files (raw and JPEG) come back exactly (or within
JPEG tolerance), rate and size options pick and resize frames, bad files fail with one clear line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio

from recorder.importers import import_aloha_hdf5, parse_size
from replay import open_log
from vptwin_rt.errors import VPTwinError

VPTWIN = str(Path(sys.executable).with_name("vptwin"))
CAMERAS = ("cam_low", "cam_high")  # written in task-config order; h5py lists them alphabetically


def camera_frames(t: int, h: int, w: int, seed: int) -> np.ndarray:
    """Smooth gradients + mild noise, like a camera (JPEG-friendly, not constant)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    frames = np.empty((t, h, w, 3), np.uint8)
    for i in range(t):
        base = np.stack([xx * 4 + i * 3, yy * 5 + 40, (xx + yy) * 2 + 100 - i], axis=-1)
        frames[i] = np.clip(base + rng.normal(0, 3, base.shape), 0, 255).astype(np.uint8)
    return frames


def make_aloha(
    path: Path, t: int = 21, h: int = 24, w: int = 32, *, jpeg: bool = False, sim: bool = False
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    data = {"qpos": rng.normal(size=(t, 14)), "action": rng.normal(size=(t, 14))}
    for k, cam in enumerate(CAMERAS):
        data[cam] = camera_frames(t, h, w, seed=k)
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = sim
        f.attrs["compress"] = jpeg
        obs = f.create_group("observations")
        obs.create_dataset("qpos", data=data["qpos"])
        obs.create_dataset("qvel", data=np.zeros((t, 14)))
        f.create_dataset("action", data=data["action"])
        images = obs.create_group("images")
        lengths = []
        for cam in CAMERAS:
            if not jpeg:
                images.create_dataset(cam, data=data[cam], chunks=(1, h, w, 3))
                continue
            encoded = [cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 90])[1] for frame in data[cam]]
            padded = np.zeros((t, max(len(e) for e in encoded)), np.uint8)  # ALOHA pads to the longest frame
            for i, e in enumerate(encoded):
                padded[i, : len(e)] = e
            images.create_dataset(cam, data=padded)
            lengths.append([len(e) for e in encoded])
        if jpeg:
            f.create_dataset("compress_len", data=np.array(lengths))
    return data


def test_raw_round_trip(tmp_path: Path) -> None:
    src = make_aloha(tmp_path / "episode_3.hdf5", sim=True)
    result = import_aloha_hdf5(tmp_path / "episode_3.hdf5", tmp_path / "out", "grasp_cup", progress=False)
    assert result.camera == "cam_high" and result.frames == 21 and result.fps == 50.0
    with open_log(result.out) as log:
        t, frames = log.frames()
        ta, actions = log.actions()
        tq, qpos = log.joint_states()
        meta = log.meta
    np.testing.assert_array_equal(frames, src["cam_high"])
    np.testing.assert_array_equal(actions, src["action"].astype(np.float32))
    np.testing.assert_array_equal(qpos, src["qpos"].astype(np.float32))
    expected_t = [round(i * 1e9 / 50) for i in range(21)]
    assert t.tolist() == expected_t and ta.tolist() == expected_t and tq.tolist() == expected_t
    assert (meta.family, meta.fps, meta.width, meta.height) == ("grasp_cup", 50.0, 32, 24)
    assert meta.provenance["source"] == "aloha-hdf5" and meta.provenance["file"] == "episode_3.hdf5"
    assert meta.provenance["camera"] == "cam_high" and meta.provenance["sim"] == "True"


def test_camera_choice(tmp_path: Path) -> None:
    src = make_aloha(tmp_path / "e.hdf5")
    result = import_aloha_hdf5(tmp_path / "e.hdf5", tmp_path / "out", "wipe_table", camera="cam_low", progress=False)
    with open_log(result.out) as log:
        np.testing.assert_array_equal(log.frames()[1], src["cam_low"])
    with pytest.raises(VPTwinError, match="no camera 'top'.*cam_high, cam_low"):
        import_aloha_hdf5(tmp_path / "e.hdf5", tmp_path / "out2", "wipe_table", camera="top", progress=False)


def test_jpeg_variant_within_tolerance(tmp_path: Path) -> None:
    src = make_aloha(tmp_path / "episode_0.hdf5", jpeg=True)
    result = import_aloha_hdf5(tmp_path / "episode_0.hdf5", tmp_path / "out", "grasp_cup", progress=False)
    assert result.jpeg
    with open_log(result.out) as log:
        frames = log.frames()[1]
        np.testing.assert_array_equal(log.actions()[1], src["action"].astype(np.float32))
        assert log.meta.provenance["images"].startswith("jpeg")
    assert frames.shape == src["cam_high"].shape
    for got, want in zip(frames, src["cam_high"]):
        assert peak_signal_noise_ratio(want, got, data_range=255) > 30
    # channel order kept: a red-dominant frame would show a swap as a huge error
    assert np.abs(frames.astype(int) - src["cam_high"].astype(int)).mean() < 4


def test_fps_picks_nearest_frames(tmp_path: Path) -> None:
    src = make_aloha(tmp_path / "e.hdf5", t=23)
    result = import_aloha_hdf5(tmp_path / "e.hdf5", tmp_path / "out", "grasp_cup", fps=15, progress=False)
    # independent reference: for each output time j/15, the source frame (at i/50) closest in time
    n_out = int((23 - 1) / 50 * 15) + 1
    nearest = [int(np.argmin(np.abs(np.arange(23) / 50 - j / 15))) for j in range(n_out)]
    with open_log(result.out) as log:
        t, frames = log.frames()
        _, actions = log.actions()
        assert log.meta.fps == 15.0
    assert len(t) == n_out == result.frames
    assert t.tolist() == [round(j * 1e9 / 15) for j in range(n_out)]
    np.testing.assert_array_equal(frames, src["cam_high"][nearest])
    np.testing.assert_array_equal(actions, src["action"][nearest].astype(np.float32))
    with pytest.raises(VPTwinError, match="above the source rate"):
        import_aloha_hdf5(tmp_path / "e.hdf5", tmp_path / "out2", "grasp_cup", fps=60, progress=False)


def test_size_resizes_with_inter_area(tmp_path: Path) -> None:
    src = make_aloha(tmp_path / "e.hdf5", t=4)
    result = import_aloha_hdf5(tmp_path / "e.hdf5", tmp_path / "out", "grasp_cup", size=(16, 12), progress=False)
    with open_log(result.out) as log:
        frames = log.frames()[1]
        assert (log.meta.width, log.meta.height) == (16, 12)
    want = np.stack([cv2.resize(f, (16, 12), interpolation=cv2.INTER_AREA) for f in src["cam_high"]])
    np.testing.assert_array_equal(frames, want)
    assert parse_size("8") == (8, 8) and parse_size("64x48") == (64, 48) and parse_size(None) is None
    with pytest.raises(VPTwinError, match="--size"):
        parse_size("64x")


def _broken(path: Path, how: str) -> None:
    make_aloha(path, t=6)
    if how == "not-hdf5":
        path.write_bytes(b"\x00garbage" * 100)
        return
    with h5py.File(path, "r+") as f:
        if how == "no-action":
            del f["action"]
        elif how == "qpos-shape":
            del f["observations/qpos"]
            f["observations"].create_dataset("qpos", data=np.zeros((6, 7)))
        elif how == "nan":
            f["action"][3, 5] = np.nan
        elif how == "short-images":
            del f["observations/images/cam_high"]
            f["observations/images"].create_dataset("cam_high", data=np.zeros((5, 24, 32, 3), np.uint8))


@pytest.mark.parametrize(
    "how, expected",
    [
        ("not-hdf5", "not a readable HDF5 file"),
        ("no-action", "missing dataset /action"),
        ("qpos-shape", r"/observations/qpos has shape \(6, 7\)"),
        ("nan", "/action has non-finite values .* at step 3"),
        ("short-images", "/observations/images/cam_high has 5 frames"),
    ],
)
def test_bad_files_fail_clearly_and_leave_nothing(tmp_path: Path, how: str, expected: str) -> None:
    path = tmp_path / f"{how}.hdf5"
    _broken(path, how)
    with pytest.raises(VPTwinError, match=expected) as err:
        import_aloha_hdf5(path, tmp_path / "out", "grasp_cup", progress=False)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    out = tmp_path / "out"
    assert not out.exists() or not any(out.iterdir())


def test_cli_import_then_index(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    make_aloha(tmp_path / "in" / "episode_0.hdf5")
    _broken(tmp_path / "in" / "episode_1.hdf5", "nan")
    out = tmp_path / "logs"
    proc = subprocess.run(
        [
            VPTWIN,
            "import",
            "aloha-hdf5",
            str(tmp_path / "in"),
            "--out",
            str(out),
            "--family",
            "grasp_cup",
            "--fps",
            "25",
            "--size",
            "16x12",
            "--split",
            "train",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, proc.stderr  # one bad file: reported, the good one still imported
    assert "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if "episode_1.hdf5" in line and "/action" in line]
    assert "1 of 2 file(s) imported" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["episode_0.mcap"]
    assert "11 frames at 25 Hz (from 21 at 50 Hz), 16x12, camera cam_high" in proc.stdout

    db = str(tmp_path / "idx.duckdb")
    assert subprocess.run([VPTWIN, "index", str(out), "--db", db], capture_output=True, timeout=120).returncode == 0
    query = subprocess.run(
        [
            VPTWIN,
            "sql",
            "SELECT family, split, fps, width, height, n_frames, provenance->>'source' FROM episodes",
            "--db",
            db,
            "--format",
            "csv",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert query.stdout.splitlines()[1] == "grasp_cup,train,25.0,16,12,11,aloha-hdf5"
