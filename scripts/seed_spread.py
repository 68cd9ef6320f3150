"""More training seeds for a family the small bench trains with one: the shard's own train and replay commands,
run again with another seed on the shard's recordings and rollout banks, then scored.

    .venv/bin/python scripts/seed_spread.py RUN SHARD SEED [SEED ...]
    e.g. /work/exp/shards/remove_cloth results/bench-small/remove_cloth 1 2

RUN is the family's bench folder (its real/ is read, nothing in it is written), SHARD its committed shard (the
commands come from its shard.json, seed 0's scores from its tables). Each seed S trains its own stage 1 and both
measured-catalog stage-2 models (as the bench's ablation families do), replays the test episodes through them
and scores them, in RUN/../seed-spread-FAMILY/. Finished steps are skipped on a re-run (an interrupted one
starts over). Prints, per model, PSNR / SSIM for every seed (seed 0 from the shard) and their mean and std.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import statistics
import subprocess
import sys
from pathlib import Path

MODELS = ("vptwin", "iws")


def seeded(command: str, family: str, seed: int) -> list[str]:
    """The bench's seed-0 command for seed `seed`: its outputs, stage 1 and latent cache renamed."""
    swaps = {"--seed 0": f"--seed {seed}", f"models/{family}/core ": f"models/{family}/core-s{seed} ",
             "--latent-cache latents": f"--latent-cache latents-s{seed}", "-s0 ": f"-s{seed} "}
    command = command + " "
    for old, new in swaps.items():
        command = command.replace(old, new)
    for model in MODELS:
        command = command.replace(f"--name {model} ", f"--name {model}-s{seed} ")
    return shlex.split(command)


def seed0_commands(steps: dict[str, str], family: str) -> dict[str, list[str]]:
    """{step name: the shard's seed-0 commands run side by side for it}, in order; KeyError names a missing step."""
    return {"stage1": [steps[f"train/{family}/stage1"]],
            "stage2": [steps[f"train/{family}/measured-catalog/{m}-s0"] for m in MODELS],
            **{f"replay-{m}": [steps[f"replay/measured-catalog/{family}/{m}"]] for m in MODELS}}


def run(commands: list[list[str]], marker: Path, vptwin: str) -> None:
    """Run `commands` side by side (the bench's two stage-2 models share the two cores the same way), unless
    `marker` says they finished; a checkpoint on disk does not, as training writes one every 500 steps."""
    if marker.exists():
        return
    for argv in commands:
        print("$", " ".join(argv[:4]), " ".join(argv[argv.index("--out"):argv.index("--out") + 2]), flush=True)
    procs = [subprocess.Popen([vptwin, *argv[1:]]) for argv in commands]
    if any([p.wait() for p in procs]):  # wait for every one, not only up to the first failure
        raise SystemExit(f"seed_spread: a step failed ({marker.name})")
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.touch()


def main() -> int:
    if len(sys.argv) < 4:
        print("usage: " + next(line.strip() for line in __doc__.splitlines() if "seed_spread.py RUN" in line),
              file=sys.stderr)
        return 2
    run_dir, shard = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
    try:
        seeds = [int(s) for s in sys.argv[3:]]
        meta = json.loads((shard / "shard.json").read_text())
    except (ValueError, OSError, json.JSONDecodeError) as err:
        print(f"seed_spread: {err}", file=sys.stderr)
        return 2
    families = meta.get("families") or []
    if len(families) != 1 or not (run_dir / "real").is_dir():
        print(f"seed_spread: want one family's shard and its bench folder with real/ ({shard}, {run_dir})",
              file=sys.stderr)
        return 2
    family = families[0]
    try:
        plan = seed0_commands({s["id"]: s["command"] for s in meta["steps"]}, family)
    except KeyError as missing:
        print(f"seed_spread: {shard / 'shard.json'} has no step {missing}", file=sys.stderr)
        return 2
    work = run_dir.parent / f"seed-spread-{family}"
    work.mkdir(exist_ok=True)
    if not (work / "real").exists():
        (work / "real").symlink_to(run_dir / "real")
    os.chdir(work)
    vptwin = str(Path(sys.executable).with_name("vptwin"))
    for seed in seeds:
        for name, commands in plan.items():
            run([seeded(c, family, seed) for c in commands], work / "done" / f"{name}-s{seed}", vptwin)
    subprocess.run([vptwin, "eval", "predictions", "--db", "metrics.duckdb", "--skip-unavailable", "--size", "64"],
                   check=True, stdout=subprocess.DEVNULL)
    return report(work / "metrics.duckdb", shard / "tables/episode_metrics.csv", family, seeds)


def report(db: Path, seed0_csv: Path, family: str, seeds: list[int]) -> int:
    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    with open(seed0_csv, newline="") as f:
        seed0 = [r for r in csv.DictReader(f) if r["setting"] == "measured-catalog" and r["horizon"] == "full"
                 and r["start_mode"] == "first" and r["name"] in MODELS]
    print(f"{family}, measured-catalog, full-episode PSNR / SSIM over the test episodes (seed 0: the shard)")
    per_episode, seed_means = {}, {}
    for model in MODELS:
        rows = [(0, {r["episode_id"]: (float(r["psnr"]), float(r["ssim"])) for r in seed0 if r["name"] == model})]
        for seed in seeds:
            got = con.execute("select episode_id, psnr, ssim from episode_metrics where name = ? and horizon = 'full' "
                              "and start_mode = 'first'", [f"{model}-s{seed}"]).fetchall()
            rows.append((seed, {e: (p, q) for e, p, q in got}))
        means = [(s, statistics.mean(p for p, _ in v.values()), statistics.mean(q for _, q in v.values()), len(v))
                 for s, v in rows if v]
        cells = "  ".join(f"s{s}: {p:.2f} / {q:.3f} (n={n})" for s, p, q, n in means)
        psnr = [p for _, p, _, _ in means]
        spread = f"{statistics.mean(psnr):.2f} ± {statistics.stdev(psnr):.2f}" if len(psnr) > 1 else "—"
        print(f"  {model:7s} {cells}   PSNR mean ± std {spread}")
        seed_means[model] = {s: p for s, p, _, _ in means}
        for s, v in rows:
            for episode, (p, _) in v.items():
                per_episode.setdefault(episode, {})[f"{model}-s{s}"] = p
    leads = [seed_means["vptwin"][s] - seed_means["iws"][s] for s in seed_means["vptwin"] if s in seed_means["iws"]]
    print("  lead of vptwin over iws per seed: " + " / ".join(f"{x:+.2f}" for x in leads)
          + f"; mean {statistics.mean(leads):+.2f} dB")
    print("PSNR per test episode:")
    names = [f"{m}-s{s}" for m in MODELS for s in [0, *seeds]]
    print("  " + "episode".ljust(36) + "".join(n.rjust(11) for n in names))
    for episode, cells in sorted(per_episode.items()):
        print("  " + episode.ljust(36) + "".join(f"{cells.get(n, float('nan')):11.2f}" for n in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
