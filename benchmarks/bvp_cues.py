"""b_vp's grasp cues on predicted frames against the real episode's state (printed only; docs/planner.md).

For each prediction log of a grasp_cup episode (replayed from the first frame), the frames where the hand is at
the cup (the 8 before the cup starts to rise) and away (the first 8), and the frames where the cup is up (4 cm
or more) and still down (the 10 before the rise), from the recorded cup pose. Per episode: the approach cue
`judge.hand_near` (share of the cup's surroundings changed since I0) at / away, the dark-pixel count b_vp used
before (pixels below the horizon that turned dark since I0) at the cup, and the lift cue `judge.vacated`
(share of the cup's base showing table) up / down, and the set-down cue (`judge.vacated` at the cup's final
resting spot) over the last 10 frames, the cup set down and the hand gone, against the frames it is up. A cue
that separates the two on predictions passes plans whose prediction shows the step; its threshold sits between
them.

    .venv/bin/vptwin record --family grasp_cup --episodes 4 --placement far --seed 7 --out CAL   # and other slots
    .venv/bin/vptwin rollouts CAL --setting vlm-authored
    .venv/bin/vptwin replay CAL/*.rollouts-vlm-authored.mcap --predictor CKPT --name vptwin --out PRED --model vptwin
    PYTHONPATH=. .venv/bin/python benchmarks/bvp_cues.py --predictions PRED --logs CAL [--name vptwin]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from replay import open_log
from vptwin_rt.planner import judge as J


def darkened_below_horizon(rgb: np.ndarray, region: np.ndarray, before: np.ndarray) -> int:
    """The approach cue before `hand_near`: pixels near the cup, below the horizon, turned dark since I0."""
    def dark(x):
        return cv2.cvtColor(x, cv2.COLOR_RGB2HSV)[..., 2] < J.DARK_V

    return int((dark(rgb) & ~dark(before) & J.near_below_horizon(region)).sum())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--predictions", type=Path, required=True, help="folder of <episode>.pred-<name>.mcap")
    parser.add_argument("--logs", type=Path, required=True, help="folder of the recorded episodes")
    parser.add_argument("--name", default="vptwin")
    args = parser.parse_args()
    print(f"{'episode':40s} | hand_near at: min / median, away: max | old dark count at: median | "
          "vacated up: min / median, down: max | at the final spot, set down: max / median, up: min")
    for pred in sorted(args.predictions.glob(f"grasp_cup-*.pred-{args.name}.mcap")):
        episode = pred.name.split(".pred-")[0]
        with open_log(args.logs / f"{episode}.mcap") as log:
            _, frames = log.frames()
            _, names, pos, _ = log.object_poses()
        with open_log(pred) as p:
            _, predicted = p.prediction_frames(args.name)
        n = min(len(frames), len(predicted))
        cup = pos[:n, names.index("cup")]
        rise = cup[:, 2] - cup[0, 2]
        lift = int(np.argmax(rise > 0.005))
        at, away = range(max(lift - 8, 0), lift), range(8)
        up, down = [i for i in range(n) if rise[i] > 0.04], range(max(lift - 10, 0), lift)
        if lift < 10 or not up:
            print(f"{episode:40s} | (no lift in the recorded episode)")
            continue
        slot = cup[0, :2]
        region = J.cup_region(J.Camera(frames.shape[2], frames.shape[1]), slot, 0.0, 0.10)
        near_at = [J.hand_near(predicted[i], region, frames[0]) for i in at]
        near_away = [J.hand_near(predicted[i], region, frames[0]) for i in away]
        old = [darkened_below_horizon(predicted[i], region, frames[0]) for i in at]
        vac_up = [J.vacated(predicted[i], slot) for i in up]
        vac_down = [J.vacated(predicted[i], slot) for i in down]
        final = cup[n - 1, :2]
        back = [J.vacated(predicted[i], final) for i in range(n - 10, n)]
        away_up = [J.vacated(predicted[i], final) for i in up]
        print(f"{episode:40s} | {min(near_at):.2f} / {np.median(near_at):.2f}, {max(near_away):.2f} | "
              f"{np.median(old):5.1f} | {min(vac_up):.2f} / {np.median(vac_up):.2f}, {max(vac_down):.2f} | "
              f"{max(back):.2f} / {np.median(back):.2f}, {min(away_up):.2f}")
    print(f"b_vp: the hand at the cup at hand_near >= {J.REACHED_MIN}, the cup up at vacated >= {J.LIFTED_MIN} "
          f"(knocked off its spot at > {J.VACATED_MIN}), set down at vacated <= {J.VACATED_MAX_PLACED}; before: "
          f"{J.DARK_NEAR_MIN}+ darkened pixels, vacated >= 0.6")


if __name__ == "__main__":
    main()
