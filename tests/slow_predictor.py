"""A predictor plugin (`tests.slow_predictor:make`) that signals it started, then takes long: a request is
surely in flight when the test kills its node."""

import os
import time
from pathlib import Path

import numpy as np


class SlowPredictor:
    model_id, checkpoint_hash, uses_seeds = "slow", "", False

    def predict(self, request):
        Path(os.environ["VPTWIN_TEST_MARKER"]).write_text("started")
        time.sleep(120)  # never reached in the test: the node is killed first
        return np.repeat(request.context_frames[-1:], request.n_frames - request.n_context, axis=0)


def make(**_options):
    return SlowPredictor()
