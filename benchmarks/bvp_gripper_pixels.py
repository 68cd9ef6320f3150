"""The approach's b_vp gripper count on real and predicted frames (printed only; docs/planner.md).

For each prediction log of a grasp_cup episode, the frames where the real gripper is at the cup (40+ plain dark
pixels near it) and those where it is away (5 or fewer): the count of `judge.gripper_near` as b_vp used it before
(unsaturated dark pixels) and as it uses it now (pixels darkened since the episode's first frame), on the
prediction and on the real frame, and the HSV value / saturation of the real gripper's pixels in the prediction.
A test that separates "at" from "away" on predictions passes plans whose prediction shows the grasp.

    .venv/bin/vptwin replay LOGS --split val --predictor CKPT --name vptwin --out PRED --setting measured-catalog
    PYTHONPATH=. .venv/bin/python benchmarks/bvp_gripper_pixels.py --predictions PRED --logs LOGS [--name vptwin]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from replay import open_log
from vptwin_rt.planner import judge as J


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--predictions", type=Path, required=True, help="folder of <episode>.pred-<name>.mcap")
    parser.add_argument("--logs", type=Path, required=True, help="folder of the recorded episodes")
    parser.add_argument("--name", default="vptwin")
    args = parser.parse_args()
    print(f"{'episode':40s} {'at':>3s} {'away':>4s} | at the cup, prediction: plain / darkened (min) | "
          "away, max: plain pred / darkened pred / darkened real | gripper in pred: V, S medians")
    for pred in sorted(args.predictions.glob(f"grasp_cup-*.pred-{args.name}.mcap")):
        episode = pred.name.split(".pred-")[0]
        with open_log(args.logs / f"{episode}.mcap") as log:
            _, frames = log.frames()
            _, names, pos, _ = log.object_poses()
        with open_log(pred) as p:
            _, predicted = p.prediction_frames(args.name)
        n = min(len(frames), len(predicted))
        region = J.cup_region(J.Camera(frames.shape[2], frames.shape[1]), pos[0, names.index("cup"), :2], 0.0, 0.10)
        plain_real = np.array([J.gripper_near(frames[i], region) for i in range(n)])
        at, away = np.flatnonzero(plain_real >= 40), np.flatnonzero(plain_real <= 5)
        if not len(at) or not len(away):
            print(f"{episode:40s} {len(at):3d} {len(away):4d} | (no frames of both kinds)")
            continue

        plain = [J.gripper_near(f, region) for f in predicted[:n]]  # b_vp's count before
        darkened = [J.gripper_near(f, region, before=frames[0]) for f in predicted[:n]]  # and now
        darkened_real = [J.gripper_near(f, region, before=frames[0]) for f in frames[:n]]
        at_plain, at_dark = [plain[i] for i in at], [darkened[i] for i in at]
        hsv = np.concatenate([cv2.cvtColor(predicted[i], cv2.COLOR_RGB2HSV)[J.dark_mask(frames[i])
                                                                           & (region > 0)] for i in at])
        print(f"{episode:40s} {len(at):3d} {len(away):4d} | {np.median(at_plain):5.1f} ({min(at_plain):3d}) / "
              f"{np.median(at_dark):5.1f} ({min(at_dark):3d}) | {max(plain[i] for i in away):3d} / "
              f"{max(darkened[i] for i in away):3d} / {max(darkened_real[i] for i in away):3d} | "
              + (f"V {np.median(hsv[:, 2]):.0f}, S {np.median(hsv[:, 1]):.0f}" if len(hsv) else "—"))
    print(f"b_vp passes the approach at {J.DARK_NEAR_MIN}+ pixels")


if __name__ == "__main__":
    main()
