"""`vptwin critic spread|run|choose|report`: the matched critic experiment (docs/critic.md)."""

from __future__ import annotations

from pathlib import Path

from vptwin_rt.cli import verb
from vptwin_rt.planner.chat import add_backend_args


def _common(p, split: bool = True) -> None:
    p.add_argument("--family", required=True, choices=("grasp_cup", "open_close_drawer"))
    p.add_argument("--gap", type=float, default=1.0,
                   help="sim-to-real gap scale of the proxy-real world (default 1: as designed; docs/world.md)")
    p.add_argument("--work", required=True, help="work folder of this family and gap (trial rows, logs, choices)")
    if split:
        p.add_argument("--split", default="val", help="protocol split: val (default) or test")


def _pool_args(p) -> None:
    p.add_argument("--demos", required=True,
                   help="recorded demonstrations of the family (`vptwin record`, at the same --gap): the motion note")
    p.add_argument("--trials", type=int, default=None, help="the protocol's first N trials (default: all 30)")
    p.add_argument("--candidates", type=int, default=4, help="candidate whole plans per trial (default 4)")
    p.add_argument("--size", type=int, default=64, help="frame and rollout size in pixels (default 64)")


def _spread_args(p) -> None:
    _common(p)
    _pool_args(p)


@verb("critic", "spread", args=_spread_args,
      help="Choose the proposal spread on val so that 30-70 %% of the candidate pool fails in the proxy-real world")
def spread_cmd(args) -> int:
    from vptwin_rt.critic.run import calibrate_spread

    trials = args.trials or 10
    chosen = calibrate_spread(args.family, args.gap, Path(args.demos), Path(args.work), args.split, trials,
                              args.candidates, args.size)
    print(f"spread {chosen:g} chosen; written to {Path(args.work) / 'choices.json'}")
    return 0


def _run_args(p) -> None:
    _common(p)
    _pool_args(p)
    p.add_argument("--predictor", default=None,
                   help="the family's stage-2 failure-aware VPTwin-Core checkpoint (what b_vp judges with)")
    p.add_argument("--reference-predictor", action="store_true",
                   help="debugging: let --predictor be copy-last, sim-seed0 or module:factory")
    p.add_argument("--seeds", type=int, default=10, help="twin rollout seeds per candidate (default 10)")
    p.add_argument("--spread", type=float, default=None,
                   help="val only: the proposal spread (default: the one `vptwin critic spread` chose)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads of the predictor")
    add_backend_args(p)


@verb("critic", "run", args=_run_args,
      help="Run the protocol's trials of a split: candidate plans, every critic's verdict, the real outcomes")
def run_cmd(args) -> int:
    import dataclasses

    from vptwin_rt.critic.run import RunConfig, run_split
    from vptwin_rt.errors import VPTwinError
    from vptwin_rt.planner.chat import backend_from_args

    if args.threads is not None:
        if args.threads < 1:
            raise VPTwinError(f"--threads must be >= 1, got {args.threads}")
        import torch

        torch.set_num_threads(args.threads)
    if args.spread is not None and args.split != "val":
        raise VPTwinError("--spread is for val runs; the test trials use the val-chosen spread")
    cfg = RunConfig(args.family, args.gap, args.split, Path(args.work), Path(args.demos), args.predictor,
                    args.trials, args.candidates, args.seeds, args.size, args.spread)
    predictor = None
    if args.reference_predictor:
        from vptwin_rt.predictor.interface import load_predictor

        if args.predictor is None:
            raise VPTwinError("--reference-predictor needs --predictor (copy-last, sim-seed0 or module:factory)")
        predictor = load_predictor(args.predictor)
        cfg = dataclasses.replace(cfg, predictor=None)
    rows = run_split(cfg, backend_from_args(args), predictor)
    judged = [r for r in rows if not r["undecided"]]
    print(f"{args.split}: {len({r['trial'] for r in rows})} trials, {len(rows)} candidates "
          f"({len(rows) - len(judged)} undecided), {sum(r['real_success'] for r in rows)} succeed in the proxy-real "
          f"world; rows in {Path(args.work) / args.split}")
    return 0


def _choose_args(p) -> None:
    _common(p)
    p.add_argument("--seeds", type=int, default=10, help="the bank's seeds (default 10)")


@verb("critic", "choose", args=_choose_args,
      help="Choose the bank vote's m and the graded critics' score thresholds on the val rows (refuses test)")
def choose_cmd(args) -> int:
    from vptwin_rt.critic.run import choose_thresholds

    chosen = choose_thresholds(Path(args.work), args.family, args.gap, args.split, args.seeds)
    print(f"bank vote: m = {chosen.pop('bank-vote'):g} of {args.seeds} seeds; score thresholds "
          + ", ".join(f"{c} >= {t:g}" for c, t in chosen.items()) + f"; written to {Path(args.work) / 'choices.json'}")
    return 0


def _report_args(p) -> None:
    p.add_argument("works", nargs="+", help="critic work folders (one family and gap each)")
    p.add_argument("--out", required=True, help="folder for report.md, candidates.csv and the plot")
    p.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples (default 2000)")


@verb("critic", "report", args=_report_args, help="Tables, per-candidate CSV and the precision/recall-vs-gap plot")
def report_cmd(args) -> int:
    from vptwin_rt.critic.report import write_report
    from vptwin_rt.errors import VPTwinError

    if args.resamples < 100:
        raise VPTwinError(f"--resamples must be at least 100, got {args.resamples}")
    for path in write_report([Path(w) for w in args.works], Path(args.out), args.resamples):
        print(f"wrote {path}")
    return 0
