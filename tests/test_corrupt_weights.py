"""A corrupt weights file: one line naming the file and the reason, the cause kept, and never torch's advice to
retry with weights_only=False."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from evaluator.metrics import WeightsConfig
from evaluator.metrics.fid import InceptionFeatures
from evaluator.metrics.lpips import LpipsScorer
from evaluator.metrics.weights import FID_INCEPTION, LPIPS_ALEXNET
from vptwin_rt.errors import VPTwinError
from vptwin_rt.weights_io import load_error_line


def _corrupt_files(tmp_path):
    random_bytes = tmp_path / "random.pth"
    random_bytes.write_bytes(np.random.default_rng(0).bytes(4096))  # the weights-only unpickler refuses it
    good = tmp_path / "good.pth"
    torch.save({"w": torch.zeros(4)}, good)
    torn = tmp_path / "torn.pth"
    torn.write_bytes(good.read_bytes()[:200])  # the zip reader fails (with a paragraph of explanation)
    return [random_bytes, torn]


def _assert_one_clean_line(exc: pytest.ExceptionInfo, path) -> None:
    message = str(exc.value)
    assert "\n" not in message and str(path) in message, message
    assert "weights_only" not in message and "False" not in message, message
    assert exc.value.__cause__ is not None  # the cause is kept for debugging, not printed


@pytest.mark.parametrize("which", [0, 1])
def test_corrupt_fid_weights(tmp_path, which):
    path = _corrupt_files(tmp_path)[which]
    with pytest.raises(VPTwinError) as exc:
        InceptionFeatures(WeightsConfig(paths={FID_INCEPTION.key: path}))
    _assert_one_clean_line(exc, path)


@pytest.mark.parametrize("which", [0, 1])
def test_corrupt_lpips_weights(tmp_path, which):
    path = _corrupt_files(tmp_path)[which]
    with pytest.raises(VPTwinError) as exc:
        LpipsScorer(WeightsConfig(paths={LPIPS_ALEXNET.key: path}))
    _assert_one_clean_line(exc, path)


def test_corrupt_checkpoint(tmp_path):
    from vptwin_rt.predictor.checkpoint import load_weights, weights_file

    (tmp_path / weights_file(1)).write_bytes(np.random.default_rng(1).bytes(300))
    with pytest.raises(VPTwinError) as exc:
        load_weights(tmp_path, None, 1)  # fails on the file, before the model is touched
    _assert_one_clean_line(exc, tmp_path / weights_file(1))


def test_a_bug_is_not_reported_as_a_bad_file(tmp_path, monkeypatch):
    """Only load errors mean a bad file: a TypeError inside the network builder stays a TypeError."""
    import torchmetrics.image.fid as tm_fid

    def buggy(*args, **kwargs):
        raise TypeError("a bug")

    monkeypatch.setattr(tm_fid, "NoTrainInceptionV3", buggy)
    good = tmp_path / "good.pth"
    torch.save({}, good)
    with pytest.raises(TypeError, match="a bug"):
        InceptionFeatures(WeightsConfig(paths={FID_INCEPTION.key: good}))


def test_load_error_line_drops_torch_advice():
    import pickle

    advice = ("Weights only load failed. In PyTorch 2.6 ... Re-running `torch.load` with `weights_only` set to "
              "`False` will likely succeed, but it can result in arbitrary code execution.\n"
              "Please file an issue ...\n\nWeightsUnpickler error: Unsupported operand 149\n\nCheck the docs")
    assert load_error_line(pickle.UnpicklingError(advice)) == (
        "not a plain tensor file (the weights-only loader refused it: Unsupported operand 149)")
