"""`vptwin replay`, `vptwin eval`, `vptwin report`: predictors over logs, metrics into DuckDB, paper-style reports."""

from __future__ import annotations

import json
from pathlib import Path

from schemas.records import SETTINGS
from vptwin_rt.cli import add_latent_cache_arg, verb
from vptwin_rt.errors import VPTwinError
from vptwin_rt.scaleout import add_ray_arg


def _seed_list(text: str | None) -> list[int] | str | None:
    from replay.runner import FAILED_POOL

    if not text:
        return None
    if text.strip() == FAILED_POOL:
        return FAILED_POOL
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise VPTwinError(f"--context-seeds: expected a comma list of seed numbers or 'failed', got {text!r}"
                          ) from None


def predictor_options(pairs: list[str]) -> dict:
    """`--predictor-option KEY=VALUE` pairs as keywords (a JSON value where it parses, else the string)."""
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise VPTwinError(f"--predictor-option: expected KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def _replay_args(p) -> None:
    p.add_argument("logs", nargs="+", help="episode logs, rollout banks or failure logs (.mcap), or folders")
    p.add_argument("--predictor", required=True,
                   help="copy-last | sim-seed0 | a checkpoint dir from `vptwin train` | package.module:factory")
    p.add_argument("--name", required=True, help="prediction stream name (letters, digits, _ - .)")
    p.add_argument("--out", required=True, help="folder for <episode_id>.pred-<NAME>.mcap")
    p.add_argument("--context-k", type=int, help="distinct simulation rollouts shown (default: all; 0: none)")
    p.add_argument("--context-seeds", help="restrict the rollout pool to these seeds, e.g. 0,1,2; 'failed': each "
                   "bank's failed rollouts (with --context-k K: the K lowest-index ones, the fail-context ablation)")
    p.add_argument("--context-label", default="", help="name of that pool in reports, e.g. fail")
    p.add_argument("--context-frames", type=int, default=1, help="observed frames given to the predictor (1)")
    p.add_argument("--start", choices=["first", "perturbed"], default="first",
                   help="first frame (default) or the perturbation onset of failure episodes")
    p.add_argument("--rollouts", help="folder holding <episode>.rollouts-<setting>.mcap (default: next to it)")
    p.add_argument("--setting", choices=SETTINGS, help="which rollout bank to use")
    p.add_argument("--split", help="only episodes of this split, e.g. test (default: all given)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed: context draw and predictor noise (0)")
    p.add_argument("--model", default="", help="model group (several training seeds of one model); default NAME")
    p.add_argument("--predictor-option", action="append", default=[], metavar="KEY=VALUE",
                   help="keyword for a checkpoint predictor (e.g. decoder_steps=1) or a plugin factory "
                        "(JSON value), repeatable")
    p.add_argument("--overwrite", action="store_true", help="replace prediction logs made with other settings")
    add_latent_cache_arg(p)
    add_ray_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object per episode")


@verb("replay", help="Run a predictor over episode logs; write each episode's predictions as a new log",
      args=_replay_args)
def replay(args) -> int:
    from replay.runner import ReplayConfig, replay_logs

    config = ReplayConfig(
        predictor=args.predictor, name=args.name, out_dir=Path(args.out), context_k=args.context_k,
        start=args.start, rollouts_dir=Path(args.rollouts) if args.rollouts else None, setting=args.setting,
        seed=args.seed, overwrite=args.overwrite, split=args.split, context_frames=args.context_frames,
        context_seeds=_seed_list(args.context_seeds), context_label=args.context_label, model_group=args.model,
        predictor_options=predictor_options(args.predictor_option),
        latent_cache=Path(args.latent_cache) if args.latent_cache else None,
    )
    results = replay_logs(args.logs, config, progress=not args.json, ray=args.ray)
    for r in results:
        if args.json:
            print(json.dumps(r.to_json()))
        elif r.status == "written":
            print(f"{r.out}: {r.n_frames} frames ({r.n_frames / max(r.seconds, 1e-9):.0f} frames/s)")
        else:
            print(f"{r.out or r.source}: {r.status} - {r.reason}")
    return 0


def _eval_args(p) -> None:
    p.add_argument("logs", nargs="+", help="prediction logs, planning-trial logs (and source episodes), or folders")
    p.add_argument("--db", required=True, help="DuckDB file for the metric tables (created if absent)")
    p.add_argument("--skip-unavailable", action="store_true",
                   help="run without metrics whose weights are missing (recorded as skipped, never as zeros)")
    p.add_argument("--weights-dir", help="folder holding the pretrained-weight files (also $VPTWIN_WEIGHTS_DIR)")
    p.add_argument("--no-fid-fvd", action="store_true", help="skip the pooled FID / FVD (slow on a CPU)")
    p.add_argument("--size", type=int, default=128, help="evaluate at SIZE x SIZE (default 128; 0: native size)")
    p.add_argument("--force", action="store_true", help="rescore prediction logs that did not change")
    p.add_argument("--cache", help="folder for cached real-data features (default: DB.features/)")
    add_ray_arg(p)
    p.add_argument("--json", action="store_true", help="print the run report as JSON")


@verb("eval", help="Score predictions (pixel, LPIPS, FID, FVD) and planner critics into DuckDB tables",
      args=_eval_args)
def eval_(args) -> int:
    from evaluator.eval import EvalConfig, evaluate
    from evaluator.metrics import WeightsConfig

    config = EvalConfig(
        db=Path(args.db), weights=WeightsConfig(weights_dir=Path(args.weights_dir) if args.weights_dir else None),
        skip_unavailable=args.skip_unavailable, fid_fvd=not args.no_fid_fvd, size=args.size, force=args.force,
        cache_dir=Path(args.cache) if args.cache else None, progress=not args.json, ray=args.ray,
    )
    report = evaluate(args.logs, config)
    print(json.dumps(report.to_json(), indent=2) if args.json else report.summary_line())
    return 0


def _report_args(p) -> None:
    p.add_argument("--db", required=True, help="DuckDB file written by `vptwin eval`")
    p.add_argument("--out", required=True, help="folder for report.md and the PNG plots")
    p.add_argument("--baseline", help="model shown first / as Baseline (default: the action-only model if known)")
    p.add_argument("--ours", help="model shown as Ours (default: the simulation-conditioned model if known)")
    p.add_argument("--no-plots", action="store_true", help="Markdown tables only")
    p.add_argument("--steps", help="a `vptwin bench` step list (JSON) whose wall times the report lists")


@verb("report", help="Write Markdown tables laid out like the paper's and PNG plots from the metric tables",
      args=_report_args)
def report(args) -> int:
    from evaluator.report import write_report

    written = write_report(Path(args.db), Path(args.out), baseline=args.baseline, ours=args.ours,
                           plots=not args.no_plots, steps=Path(args.steps) if args.steps else None)
    for path in written:
        print(path)
    return 0
