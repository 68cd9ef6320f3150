"""`--device` and `--precision` (vptwin_rt/device.py): the CPU, named or picked by `auto` on a machine without a
GPU, trains the bytes the default trains; a GPU that is not there is one line; bf16 autocast keeps float32
checkpoints; outputs name a device only when it is not the CPU; the bench passes the device to its steps
without changing a key; gpu_check.sh fails in one line without a GPU."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors import safe_open

from schemas.records import PredictionProvenance
from tests.conftest import run_cli, write_episode
from vptwin_rt.cli import main
from vptwin_rt.config import key_of
from vptwin_rt.config.train import TrainConfig
from vptwin_rt.predictor import checkpoint as ckpt
from vptwin_rt.predictor.config import MicroConfig
from vptwin_rt.predictor.model import VPTwinCore

REPO = Path(__file__).resolve().parent.parent
NO_GPU = pytest.mark.skipif(torch.cuda.is_available(), reason="the machine has a GPU: auto and cuda are not the CPU")


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("logs")
    for i in range(2):
        write_episode(folder / f"ep{i}.mcap", n=8, seeds=2, episode_id=f"ep{i}")
    return folder


def _train(logs: Path, out: Path, *flags: str) -> None:
    common = ["--family", "grasp_cup", "--logs", str(logs), "--out", str(out), "--steps", "3", "--quiet", *flags]
    assert main(["train", "--stage", "1", "--config", "micro", *common]) == 0
    if "--precision" not in flags:
        assert main(["train", "--stage", "2", *common]) == 0


@NO_GPU
def test_cpu_and_auto_train_the_checkpoint_the_default_trains(tmp_path, logs):
    """Catches a device path that draws its noise elsewhere, moves a tensor through another dtype or writes the
    device into the manifest of a CPU run (its bytes must stay those of the runs made before the option)."""
    runs = {"default": (), "cpu": ("--device", "cpu"), "auto": ("--device", "auto")}
    for name, flags in runs.items():
        _train(logs, tmp_path / name, *flags)
    for file in ("stage1.safetensors", "stage2.safetensors", "config.json"):
        first = (tmp_path / "default" / file).read_bytes()
        assert all((tmp_path / name / file).read_bytes() == first for name in runs), file
    stages = json.loads((tmp_path / "default" / "config.json").read_text())["stages"]
    assert not any({"device", "precision"} & set(record) for record in stages.values())


@NO_GPU
def test_a_gpu_that_is_not_there_is_one_line_and_writes_nothing(tmp_path, logs):
    for device, expected in (("cuda", "--device cuda: no CUDA device on this machine"),
                             ("gpu", "--device 'gpu': expected cpu, cuda, cuda:N or auto")):
        out = tmp_path / device
        result = run_cli("train", "--stage", "1", "--family", "grasp_cup", "--logs", logs, "--out", out,
                         "--config", "micro", "--steps", "2", "--device", device)
        assert result.returncode == 1, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and expected in result.stderr, result.stderr
        assert not out.exists()


def test_bf16_autocast_trains_float32_weights_that_load_on_the_cpu(tmp_path, logs):
    """Catches autocast that never takes effect (the same weights as float32), weights saved in bf16, and a
    manifest that does not say the run was bf16."""
    _train(logs, tmp_path / "f32")
    _train(logs, tmp_path / "bf16", "--precision", "bf16")
    path = tmp_path / "bf16" / ckpt.weights_file(1)
    with safe_open(str(path), "pt") as f:
        dtypes = {f.get_tensor(k).dtype for k in f.keys()}
    assert dtypes == {torch.float32}
    assert path.read_bytes() != (tmp_path / "f32" / ckpt.weights_file(1)).read_bytes()
    assert json.loads((tmp_path / "bf16" / "config.json").read_text())["stages"]["1"]["precision"] == "bf16"
    ckpt.load_weights(tmp_path / "bf16", VPTwinCore(MicroConfig(image_size=32), with_dynamics=False), 1)


def test_precision_enters_a_training_key_only_away_from_float32():
    """The bench's training keys were made before --precision: float32 must leave them as they were, bf16 must
    make another."""
    config = TrainConfig(stage=1, family="grasp_cup", logs=("x.mcap",), out="o")
    assert "precision" not in key_of(config) and "device" not in key_of(config)
    assert key_of(replace(config, precision="bf16"))["precision"] == "bf16"
    assert key_of(replace(config, device="cuda")) == key_of(config)


def test_a_prediction_log_names_its_device_only_off_the_cpu():
    """A CPU replay's provenance keeps its keys (the log's bytes are pinned by the bench's results); a GPU or
    bf16 replay's says so and reads back."""
    base = PredictionProvenance("s.mcap", "a", "/camera", "", "", "ckpt", "m", "h", "vp")
    assert not {"predictor.device", "predictor.precision"} & set(base.to_provenance())
    moved = replace(base, device="cuda:0", precision="bf16")
    written = moved.to_provenance()
    assert written["predictor.device"] == "cuda:0" and written["predictor.precision"] == "bf16"
    assert PredictionProvenance.from_provenance(written) == moved
    assert PredictionProvenance.from_provenance(base.to_provenance()) == base


def test_the_bench_runs_its_steps_on_the_device_without_changing_a_key(tmp_path):
    """Catches a device that leaks into a step's key (every cached CPU step would run again on a GPU) and one that
    never reaches the training, replay, planning and eval commands."""
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    class AnyKey(dict):
        def __getitem__(self, key):
            return "k"

    def steps(device: str):
        bench = Bench(get_scale("micro"), tmp_path / "out", planner_trials=1, echo=lambda line: None, device=device)
        bench.keys = AnyKey()
        return {s.id: (s.params, s.argv(None) if s.items is None else s.argv([])) for s in bench.steps()}

    cpu, gpu = steps("cpu"), steps("cuda")
    assert {k: p for k, (p, _) in cpu.items()} == {k: p for k, (p, _) in gpu.items()}
    assert not any("--device" in argv for _, argv in cpu.values())
    on_gpu = {k for k, (_, argv) in gpu.items() if "--device" in argv and argv[argv.index("--device") + 1] == "cuda"}
    kinds = {k.split("/")[0] for k in on_gpu}
    assert {"train", "train-policy", "replay", "plan", "eval"} <= kinds and not kinds & {"record", "rollouts"}


@NO_GPU
def test_gpu_check_without_a_gpu_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    result = subprocess.run(["bash", str(REPO / "scripts" / "gpu_check.sh"), str(out)], capture_output=True,
                            text=True, timeout=120,
                            env={**os.environ, "PYTHON": sys.executable, "DEVICE": "cuda"})
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpu_check.sh: --device cuda: no CUDA device"), result.stderr
    assert not out.exists()
