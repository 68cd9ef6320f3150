"""Weight-file resolution, the one missing-weights message, skip-unavailable planning, weights-only loading."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch

from evaluator.metrics import PooledScore, WeightsConfig, available_metrics, plan_metrics
from evaluator.metrics.weights import (
    FID_INCEPTION,
    FVD_I3D,
    LPIPS_ALEXNET,
    WEIGHT_SPECS,
    candidate_paths,
    find,
    require,
    weights_only_loads,
)
from vptwin_rt.errors import MissingWeightsError, VPTwinError


@pytest.fixture
def empty_hub(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    checkpoints = tmp_path / "torch" / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True)
    return checkpoints


def put(folder: Path, name: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_bytes(b"stand-in")
    return path


def test_search_order_is_explicit_path_then_config_dir_then_env_dir_then_hub(empty_hub, tmp_path, monkeypatch):
    spec = FID_INCEPTION
    in_hub = put(empty_hub, spec.file_name)
    assert find(spec) == in_hub
    in_env = put(tmp_path / "env", spec.file_name)
    monkeypatch.setenv("VPTWIN_WEIGHTS_DIR", str(tmp_path / "env"))
    assert find(spec) == in_env
    in_config = put(tmp_path / "config", spec.file_name)
    assert find(spec, WeightsConfig(weights_dir=tmp_path / "config")) == in_config
    explicit = put(tmp_path / "anywhere", "my_inception.pth")
    config = WeightsConfig(weights_dir=tmp_path / "config", paths={spec.key: explicit})
    assert find(spec, config) == explicit
    assert candidate_paths(spec, WeightsConfig(paths={spec.key: tmp_path / "gone.pth"})) == [tmp_path / "gone.pth"]


def test_missing_message_lists_every_missing_file_and_where_it_goes(empty_hub, tmp_path):
    put(empty_hub, LPIPS_ALEXNET.file_name)
    given = tmp_path / "nowhere" / "i3d.pt"
    with pytest.raises(MissingWeightsError) as caught:
        require(WEIGHT_SPECS.values(), WeightsConfig(paths={FVD_I3D.key: given}))
    message = str(caught.value)
    assert "\n" not in message  # the CLI prints it as one line
    assert f"FID needs {FID_INCEPTION.file_name}" in message
    assert f"put it at {empty_hub / FID_INCEPTION.file_name}" in message
    assert f"FVD needs {FVD_I3D.file_name}" in message and f"expected at {given}" in message
    assert LPIPS_ALEXNET.file_name not in message  # present, so not listed
    assert "never downloaded" in message and "VPTWIN_WEIGHTS_DIR" in message


def test_require_returns_the_paths_when_everything_is_there(empty_hub):
    paths = {spec.key: put(empty_hub, spec.file_name) for spec in WEIGHT_SPECS.values()}
    assert require(WEIGHT_SPECS.values()) == paths


def test_plan_stops_on_missing_weights_unless_skipping(empty_hub):
    with pytest.raises(MissingWeightsError) as caught:
        plan_metrics()
    assert all(spec.file_name in str(caught.value) for spec in WEIGHT_SPECS.values())

    put(empty_hub, LPIPS_ALEXNET.file_name)
    plan = plan_metrics(skip_unavailable=True)
    assert plan.run == ("mse", "psnr", "ssim", "uiqi", "lpips")
    assert [item.metric for item in plan.skipped] == ["fid", "fvd"]
    assert FID_INCEPTION.file_name in plan.skipped[0].reason
    assert plan.weight_files == {"lpips": empty_hub / LPIPS_ALEXNET.file_name}
    assert available_metrics() == {"mse": True, "psnr": True, "ssim": True, "uiqi": True,
                                   "lpips": True, "fid": False, "fvd": False}
    assert plan_metrics(["psnr", "ssim"]).run == ("psnr", "ssim")  # nothing missing among these
    with pytest.raises(VPTwinError, match="unknown metric"):
        plan_metrics(["psnr", "ssim2"])


def test_a_skipped_pooled_metric_has_no_value():
    skipped = PooledScore.skipped("fvd", "no i3d", unit="clips", feature_dim=400)
    assert skipped.value is None and skipped.status == "skipped" and skipped.notes == ("no i3d",)


class _Payload:
    """Any object that is not a tensor or plain container: unpickling it could run code."""


def test_weights_only_loads_refuses_pickled_objects_even_when_the_caller_allows_them(tmp_path):
    path = tmp_path / "checkpoint.pth"
    torch.save({"weight": torch.zeros(2), "extra": _Payload()}, path)
    assert isinstance(torch.load(path, weights_only=False)["extra"], _Payload)
    with weights_only_loads(), pytest.raises(pickle.UnpicklingError):
        torch.load(path, weights_only=False)
    assert isinstance(torch.load(path, weights_only=False)["extra"], _Payload)  # switch restored
