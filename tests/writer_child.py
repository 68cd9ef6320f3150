"""Child process for crash tests: records frames until killed. argv: OUT_PATH READY_FILE."""

import sys
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter, graceful_termination
from schemas.records import EpisodeMeta
from tests.conftest import frame_time, synthetic_frame

out, ready = Path(sys.argv[1]), Path(sys.argv[2])
with graceful_termination(), EpisodeWriter(out, EpisodeMeta("crash", "grasp_cup")) as w:
    i = 0
    while True:
        w.add_step(frame_time(i), frame=synthetic_frame(i, 64), action=np.full(14, float(i)))
        i += 1
        if i == 200:
            ready.write_text("ok")  # enough frames for several complete chunks
