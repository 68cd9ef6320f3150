"""What a rollout bank tells the predictor, along the episode (issue 39, part 5: the margin family by family).

For each bank (an episode's real frames with its rollout seeds at the same timestamps), per fifth of the
episode: the PSNR of seed 0 (the nominal twin) and of the mean and best randomized seed against the real frames,
the PSNR of each seed against the others (how much the seeds differ: zero information if they all agree, and
none either if they are all far from the real frames), and the share of the real frames' change since the first
frame that the seeds' mean change explains (1: the bank shows the motion, 0: it shows none of it). A second table
per family compares the simulated objects with the real ones (what the twin gets wrong, apart from its look): the
mean distance in cm of each object's reported points (centroid, and the deformables' sampled vertices) between
seed 0 and the real episode, between a randomized seed and the real episode, between randomized seeds, and how far
the real points moved since the first frame (the size of the motion the bank is there to show). Printed per
family; only val banks are read unless --split says otherwise (choices are made on val).

    .venv/bin/python scripts/bank_signal.py DIR_OR_BANKS... [--split val] [--setting measured-catalog]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from replay import expand_logs, open_log
from schemas.artifacts import bank_source, classify_path
from vptwin_rt.errors import VPTwinError

FIFTHS = 5


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR of the whole stack (from its mean squared error, data range 1)."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)) / 255.0**2
    return 100.0 if mse == 0 else min(100.0, -10 * np.log10(mse))


def bank_rows(path: Path) -> tuple[str, list[dict]]:
    """(family, one row per fifth) of one bank."""
    with open_log(path) as log:
        family = log.meta.family
        t_real, real = log.frames()
        seeds = {}
        for k in log.seed_ids():
            t_seed, frames = log.seed_frames(k)
            if not np.array_equal(t_seed, t_real):
                raise VPTwinError(f"{path}: seed {k}'s frames are not at the real frames' timestamps")
            seeds[k] = frames
    if 0 not in seeds or len(seeds) < 3:
        raise VPTwinError(f"{path}: needs seed 0 and at least two randomized seeds (has {sorted(seeds)})")
    randomized = [k for k in sorted(seeds) if k != 0]
    rows = []
    bounds = np.linspace(0, len(real), FIFTHS + 1).round().astype(int)
    first = real[0].astype(np.float64)
    for i in range(FIFTHS):
        part = slice(bounds[i], bounds[i + 1])
        r = real[part]
        per_seed = [psnr(seeds[k][part], r) for k in randomized]
        pairs = [psnr(seeds[a][part], seeds[b][part]) for j, a in enumerate(randomized) for b in randomized[j + 1:]]
        real_change = r.astype(np.float64) - first
        seed_change = np.mean([seeds[k][part].astype(np.float64) - seeds[k][0].astype(np.float64)
                               for k in randomized], axis=0)
        denom = float(np.sum(real_change**2))
        explained = 1.0 - float(np.sum((real_change - seed_change) ** 2)) / denom if denom > 0 else float("nan")
        rows.append({"fifth": i + 1, "seed0": psnr(seeds[0][part], r), "seed_mean": float(np.mean(per_seed)),
                     "seed_best": float(np.max(per_seed)), "between_seeds": float(np.mean(pairs)),
                     "explained": explained})
    return family, rows


def geometry_rows(path: Path) -> list[dict]:
    """One row per fifth and object group (`cloth`, `cloth/verts`...): mean point distances in cm (see the top)."""
    source = bank_source(path)
    with open_log(source) as log:
        t_real, names, real, _ = log.object_poses()
    with open_log(path) as log:
        seeds = {}
        for k in log.seed_ids():
            t_seed, seed_names, pos, _ = log.object_poses(k)
            if seed_names != names or not np.array_equal(t_seed, t_real):
                raise VPTwinError(f"{path}: seed {k}'s object poses do not match {source.name}'s objects and times")
            seeds[k] = pos
    groups: dict[str, list[int]] = defaultdict(list)
    for j, name in enumerate(names):
        groups[name.split("/")[0] + ("/verts" if "/" in name else "")].append(j)
    randomized = [k for k in sorted(seeds) if k != 0]
    bounds = np.linspace(0, len(t_real), FIFTHS + 1).round().astype(int)

    def dist(a: np.ndarray, b: np.ndarray, idx: list[int]) -> float:
        return 100.0 * float(np.linalg.norm(a[:, idx] - b[:, idx], axis=-1).mean())

    rows = []
    for i in range(FIFTHS):
        part = slice(bounds[i], bounds[i + 1])
        r = real[part]
        for group, idx in groups.items():
            rows.append({"fifth": i + 1, "object": group,
                         "seed0_real": dist(seeds[0][part], r, idx),
                         "randomized_real": float(np.mean([dist(seeds[k][part], r, idx) for k in randomized])),
                         "between_seeds": float(np.mean([dist(seeds[a][part], seeds[b][part], idx)
                                                         for j, a in enumerate(randomized)
                                                         for b in randomized[j + 1:]])),
                         "real_moved": dist(r, np.broadcast_to(real[:1], r.shape), idx)})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", help="rollout banks, or folders searched for them")
    parser.add_argument("--split", default="val", help="only banks of this split (default val; 'any' for all)")
    parser.add_argument("--setting", default="measured-catalog", help="only banks of this setting (default "
                        "measured-catalog; 'any' for all)")
    args = parser.parse_args(argv)
    try:
        banks = [p for p in expand_logs(args.paths) if classify_path(p) == "rollouts"]
        per_family: dict[str, list[list[dict]]] = defaultdict(list)
        geometry: dict[str, list[list[dict]]] = defaultdict(list)
        for path in banks:
            with open_log(path) as log:
                if args.split != "any" and log.meta.split != args.split:
                    continue
                if args.setting != "any" and log.meta.setting != args.setting:
                    continue
            family, rows = bank_rows(path)
            per_family[family].append(rows)
            geometry[family].append(geometry_rows(path))
        if not per_family:
            raise VPTwinError(f"no {args.split} rollout banks under {', '.join(args.paths)}")
    except VPTwinError as exc:
        print(f"bank_signal: {exc}", file=sys.stderr)
        return 1
    columns = ("seed0", "seed_mean", "seed_best", "between_seeds", "explained")
    for family, banks_rows in sorted(per_family.items()):
        print(f"\n{family}: {len(banks_rows)} {args.split} banks; PSNR in dB against the real frames (seed0, "
              "seed_mean, seed_best), between randomized seeds, and the share of the real change since the first "
              "frame the seeds' mean change explains")
        print("fifth  " + "  ".join(f"{c:>13}" for c in columns))
        for i in range(FIFTHS):
            values = [np.nanmean([rows[i][c] for rows in banks_rows]) for c in columns]
            print(f"{i + 1:>5}  " + "  ".join(f"{v:13.2f}" for v in values))
        geo = ("seed0_real", "randomized_real", "between_seeds", "real_moved")
        print(f"\n{family}: object points, mean distance in cm (seed 0 / a randomized seed against the real "
              "objects, between randomized seeds, and the real objects' motion since the first frame)")
        print("fifth  object         " + "  ".join(f"{c:>15}" for c in geo))
        objects = list(dict.fromkeys(row["object"] for row in geometry[family][0]))
        for i in range(FIFTHS):
            for group in objects:
                cells = [[row[c] for rows in geometry[family] for row in rows
                          if row["fifth"] == i + 1 and row["object"] == group] for c in geo]
                print(f"{i + 1:>5}  {group:<13}  " + "  ".join(f"{np.mean(v):15.1f}" for v in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
