"""`vptwin plan`: staged Real-Sim-Real planning trials on the proxy-real world, one typed log per trial."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from schemas.records import PLANNING_FAMILIES
from vptwin_rt.cli import verb
from vptwin_rt.planner.chat import add_backend_args, backend_from_args


def _args(p) -> None:
    p.add_argument("--family", required=True, choices=PLANNING_FAMILIES)
    p.add_argument("--trials", type=int, required=True, help="planning trials (layouts cycle over placements)")
    p.add_argument("--out", required=True, help="output directory for the trial logs")
    p.add_argument("--predictor", default=None,
                   help="vptwin: a stage-2 `vptwin train` checkpoint dir trained for the family (required)")
    p.add_argument("--predictor-option", action="append", default=[], metavar="KEY=VALUE",
                   help="keyword for the checkpoint predictor (e.g. pixel_residual=false; JSON value), repeatable")
    p.add_argument("--reference-predictor", action="store_true",
                   help="debugging: let --predictor (or, with --bus, the predictor node) be copy-last, sim-seed0 or "
                        "module:factory (b_vp then does not judge a learned real-domain prediction)")
    p.add_argument("--demos", default=None,
                   help="vptwin: recorded training episodes of the family (`vptwin record`); the motion note and six "
                        "substages are derived from them and cached in DIR/.vptwin-cache")
    p.add_argument("--planner", default="vptwin", choices=("vptwin", "sim-only", "open-loop"),
                   help="vptwin: staged, b_sim and b_vp; sim-only: SIMPACT-style whole-skill, simulation judge only; "
                        "open-loop: the --policy executed without verification (no acceptance decision)")
    p.add_argument("--policy", metavar="DIR", help="open-loop: a `vptwin train-policy` checkpoint directory")
    p.add_argument("--execution", default="ensemble", choices=("ensemble", "chunk"),
                   help="open-loop: temporal ensembling of every step's chunk (default, as ACT) or chunk by chunk")
    p.add_argument("--critic", action="store_true",
                   help="plan through every substage and execute rejected plans too (for critic scores)")
    p.add_argument("--seed", type=int, default=0, help="trial seed (world physics and proposal noise)")
    p.add_argument("--placement", default=None, help="one marker slot; default: cycle over the family's slots")
    p.add_argument("--seeds", type=int, default=10, help="twin rollout seeds per candidate (default 10, as the paper)")
    p.add_argument("--size", type=int, default=64, help="frame and rollout size in pixels (default 64)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads of the predictor (default: torch's, every core; the open-loop policy: 1)")
    add_backend_args(p)
    p.add_argument("--overwrite", action="store_true", help="replace existing trial logs")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--bus", metavar="ENDPOINT", nargs="?", const="tcp/127.0.0.1:7447", default=None,
                   help="run the trials through the runtime nodes of `vptwin up` at ENDPOINT (robot, sim, judge and, "
                        "for vptwin, predictor nodes; the predictor and the judge's backend are then the nodes')")
    p.add_argument("--session", default="default", help="bus session name with --bus")
    p.add_argument("--node-timeout", type=float, default=120.0, help="seconds to wait for the nodes with --bus")


@verb("plan", help="Plan and execute trials with the staged Real-Sim-Real planner (or the sim-only baseline)",
      args=_args)
def plan_cmd(args) -> int:
    from vptwin_rt.errors import VPTwinError
    from vptwin_rt.planner.judge import load_judge_predictor
    from vptwin_rt.planner.trial import critic_from_logs, run_trials
    from vptwin_rt.verbs.evaluate import predictor_options

    if args.threads is not None and args.threads < 1:
        raise VPTwinError(f"--threads must be >= 1, got {args.threads}")
    if args.planner == "open-loop":
        return _open_loop(args)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    if args.policy is not None:
        raise VPTwinError("--policy is only for --planner open-loop")
    if args.bus is not None and args.predictor_option:
        raise VPTwinError("--predictor-option is for the in-process predictor; with --bus the predictor node "
                          "(`vptwin up`) loads its own")
    note = strips = None
    if args.planner == "vptwin":
        from vptwin_rt.planner.derive import check_checkpoint, derive_note, load_strips

        if args.bus is None and not args.reference_predictor:
            check_checkpoint(args.predictor, args.family)
        if args.predictor is None and args.bus is None:
            raise VPTwinError("--predictor is required with --planner vptwin")
        if args.demos is None:
            raise VPTwinError(f"--planner vptwin needs --demos DIR: recorded training episodes of {args.family} "
                              f"(vptwin record --family {args.family} --out DIR)")
        note = derive_note(Path(args.demos), args.family)
        strips = load_strips(Path(args.demos), note)
    backend = backend_from_args(args)
    if args.bus is not None:
        from recorder.signals import graceful_termination
        from vptwin_rt.runtime.trial import run_bus_trials

        predictor = None
        with graceful_termination():  # SIGTERM finishes the running trial's log, flagged, instead of killing it
            trials = run_bus_trials(args.bus, args.session, args.family, args.trials, Path(args.out), args.planner,
                                    args.critic, args.seed, args.placement, seeds=args.seeds, size=args.size,
                                    backend=backend, overwrite=args.overwrite, node_timeout_s=args.node_timeout,
                                    note=note, strips=strips,
                                    require_core=args.planner == "vptwin" and not args.reference_predictor)
    else:
        predictor = load_judge_predictor(args.predictor, predictor_options(args.predictor_option)) \
            if args.planner == "vptwin" else None
        trials = run_trials(args.family, args.trials, Path(args.out), predictor, args.planner, args.critic,
                            args.seed, args.placement, seeds=args.seeds, size=args.size, backend=backend,
                            overwrite=args.overwrite, note=note, strips=strips)
    decided = [t.path for t in trials if not t.undecided]
    scores = critic_from_logs(decided) if args.critic and decided else None
    summary = {
        "planner": args.planner, "predictor": predictor.model_id if predictor else ("bus" if args.bus else ""),
        "trials": len(trials), "undecided": sum(bool(t.undecided) for t in trials),
        "accepted": sum(t.accepted for t in trials), "executed": sum(t.executed for t in trials),
        "executed_successes": sum(t.executed_success for t in trials),
        "critic": asdict(scores) if scores else None,
        "logs": [{**asdict(t), "path": str(t.path)} for t in trials],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{args.planner} on {args.family}: accepted {summary['accepted']}/{len(trials)}, executed "
          f"{summary['executed']}, executed successes {summary['executed_successes']}"
          + (f", undecided {summary['undecided']} (the VLM gave no usable reply)" if summary["undecided"] else ""))
    for t in trials:
        if t.undecided:
            print(f"  {t.trial_id}: undecided, nothing executed [{t.undecided}]")
            continue
        state = "accepted" if t.accepted else "rejected"
        print(f"  {t.trial_id}: slot {t.slot} ({t.placement}), {state}, "
              f"{'success' if t.executed_success else t.failure_mode or 'failure'}, {t.rounds} refinement rounds"
              + (f" [{t.rejection}]" if t.rejection else ""))
    if scores is not None:
        fmt = lambda v: "na" if v is None else f"{v:.2f}"  # noqa: E731
        count = lambda v: "na" if v is None else str(v)  # noqa: E731
        print(f"critic: TP {count(scores.tp)} FP {count(scores.fp)} TN {count(scores.tn)} FN {count(scores.fn)} over "
              f"{scores.n_decided} decided trials; precision {fmt(scores.precision)}"
              f" recall {fmt(scores.recall)} F1 {fmt(scores.f1)}")
    elif args.critic:
        print("critic scores: no trial was decided")
    else:
        print("critic scores: run with --critic (rejected plans must be executed to score the critic)")
    return 0


def _open_loop(args) -> int:
    """`--planner open-loop`: the policy runs each trial without verification; only a success rate is scored."""
    from vptwin_rt.errors import VPTwinError

    if args.policy is None:
        raise VPTwinError("--planner open-loop needs --policy DIR (a `vptwin train-policy` checkpoint)")
    if args.bus is not None or args.critic or args.backend != "offline":
        raise VPTwinError("--planner open-loop takes no --bus, --critic or VLM backend: it makes no decision to judge")
    import torch

    from vptwin_rt.planner.trial import critic_from_logs
    from vptwin_rt.policy.run import run_policy_trials

    torch.set_num_threads(args.threads or 1)
    trials = run_policy_trials(args.policy, args.family, args.trials, Path(args.out), args.seed, args.placement,
                               size=args.size, execution=args.execution, overwrite=args.overwrite)
    scores = critic_from_logs([t.path for t in trials])
    summary = {"planner": args.planner, "policy": args.policy, "trials": len(trials), "accepted": None,
               "executed": len(trials), "executed_successes": sum(t.executed_success for t in trials),
               "critic": asdict(scores), "logs": [{**asdict(t), "path": str(t.path)} for t in trials]}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"open-loop on {args.family}: {summary['executed_successes']}/{len(trials)} successes "
          f"(success rate {scores.success_rate:.2f}); no acceptance decision, critic scores na")
    for t in trials:
        print(f"  {t.trial_id}: {t.placement}, {'success' if t.executed_success else t.failure_mode or 'failure'}")
    return 0
