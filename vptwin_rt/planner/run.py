"""`vptwin plan`'s step: the trials a `PlanConfig` asks for (in process, through the runtime nodes or open-loop)
and their summary.

`run_plan(config)` runs them and returns the summary as JSON-ready values (what `vptwin plan --json` prints);
`summary_text(config, summary)` is the same summary as lines for a person.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from recorder.signals import graceful_termination
from vptwin_rt.device import resolve_device
from vptwin_rt.planner.derive import check_checkpoint, derive_note, load_strips
from vptwin_rt.planner.judge import load_judge_predictor
from vptwin_rt.planner.trial import TrialSummary, critic_from_logs, run_trials
from vptwin_rt.policy.run import run_policy_trials
from vptwin_rt.world.drivers import Robot
from vptwin_rt.world.label import Labeller

if TYPE_CHECKING:
    from vptwin_rt.config.plan import PlanConfig


def run_plan(c: PlanConfig, progress: bool = True) -> dict[str, Any]:
    """Every trial of `c` (each written as `<out>/<trial_id>.mcap`), then the summary: the counts, the critic
    scores of the decided trials (critic mode; every trial for open-loop) and each trial's `TrialSummary`."""
    if c.planner == "open-loop":
        return _open_loop(c, progress)
    if c.threads is not None:
        import torch

        torch.set_num_threads(c.threads)
    note = strips = None
    if c.planner == "vptwin":
        if c.bus is None and not c.reference_predictor:
            check_checkpoint(c.predictor, c.family)
        demos = c.demos_dir()
        note = derive_note(demos, c.family)
        strips = load_strips(demos, note)
    backend = c.vlm.planner_backend()
    if c.bus is not None:
        from vptwin_rt.runtime.trial import run_bus_trials  # lazy: zenoh

        predictor = None
        with graceful_termination():  # SIGTERM finishes the running trial's log, flagged, instead of killing it
            trials = run_bus_trials(c.bus, c.session, c.family, c.trials, c.out_dir, c.planner, c.critic, c.seed,
                                    c.placement, seeds=c.seeds, size=c.size, backend=backend,
                                    overwrite=c.overwrite, node_timeout_s=c.node_timeout, note=note, strips=strips,
                                    require_core=c.planner == "vptwin" and not c.reference_predictor,
                                    labeller=c.label.labeller())
    else:
        predictor = load_judge_predictor(c.predictor, c.predictor_options, c.device) if c.planner == "vptwin" \
            else None
        robot, labeller = _robot(c)
        with graceful_termination():  # SIGTERM stops a rig like Ctrl-C: held, then disabled
            trials = run_trials(c.family, c.trials, c.out_dir, predictor, c.planner, c.critic, c.seed, c.placement,
                                seeds=c.seeds, size=c.size, backend=backend, overwrite=c.overwrite,
                                progress=progress, note=note, strips=strips, robot=robot, labeller=labeller)
    decided = [t.path for t in trials if not t.undecided]
    scores = critic_from_logs(decided) if c.critic and any(not t.unlabelled for t in trials if not t.undecided) \
        else None
    return {
        "planner": c.planner, "predictor": predictor.model_id if predictor else ("bus" if c.bus else ""),
        "trials": len(trials), "undecided": sum(bool(t.undecided) for t in trials),
        "unlabelled": sum(t.unlabelled for t in trials),
        "accepted": sum(t.accepted for t in trials), "executed": sum(t.executed for t in trials),
        "executed_successes": sum(t.executed_success for t in trials),
        "critic": asdict(scores) if scores else None,
        "logs": _logs(trials),
    }


def _open_loop(c: PlanConfig, progress: bool) -> dict[str, Any]:
    """`--planner open-loop`: the policy runs each trial without verification (in process, or in the policy node
    with --bus); only a success rate is scored."""
    if c.bus is not None:
        from vptwin_rt.runtime.policy_trial import run_bus_policy_trials  # lazy: zenoh

        with graceful_termination():  # SIGTERM finishes the running trial's log, flagged, instead of killing it
            trials = run_bus_policy_trials(c.bus, c.session, c.family, c.trials, c.out_dir, c.seed, c.placement,
                                           size=c.size, execution=c.execution, overwrite=c.overwrite,
                                           node_timeout_s=c.node_timeout, labeller=c.label.labeller())
    else:
        import torch

        torch.set_num_threads(c.threads or 1)
        robot, labeller = _robot(c)
        with graceful_termination():  # SIGTERM stops a rig like Ctrl-C: held, then disabled
            trials = run_policy_trials(c.policy, c.family, c.trials, c.out_dir, c.seed, c.placement, size=c.size,
                                       execution=c.execution, overwrite=c.overwrite, progress=progress,
                                       robot=robot, labeller=labeller,
                                       device=resolve_device(c.device))
    scores = critic_from_logs([t.path for t in trials]) if any(not t.unlabelled for t in trials) else None
    return {"planner": c.planner, "policy": c.policy or "bus", "trials": len(trials), "accepted": None,
            "executed": len(trials), "executed_successes": sum(t.executed_success for t in trials),
            "unlabelled": sum(t.unlabelled for t in trials),
            "critic": asdict(scores) if scores else None, "logs": _logs(trials)}


def _robot(c: PlanConfig) -> tuple[Robot, Labeller | None]:
    """The robot the trials run on in this process (connected now: a rig that does not answer stops the run
    before its first trial) and who labels what it does not measure, sharing its operator's terminal."""
    c.robot.check()
    robot = Robot(c.robot)
    return robot, c.label.labeller(robot.terminal)


def _logs(trials: list[TrialSummary]) -> list[dict[str, Any]]:
    return [{**asdict(t), "path": str(t.path)} for t in trials]


def summary_text(c: PlanConfig, summary: dict[str, Any]) -> str:
    """`run_plan`'s summary as lines: the counts, one line per trial, the critic scores (or why there are none)."""
    logs, n = summary["logs"], summary["trials"]
    unlabelled = (f"; {summary['unlabelled']} unlabelled (no object poses on this robot: `vptwin label LOG "
                  "--success|--failure`)") if summary["unlabelled"] else ""
    if c.planner == "open-loop":
        rate = f"success rate {summary['critic']['success_rate']:.2f}" if summary["critic"] else "no labelled trial"
        lines = [f"open-loop on {c.family}: {summary['executed_successes']}/{n} successes ({rate}); no acceptance "
                 f"decision, critic scores na{unlabelled}"]
        lines += [f"  {t['trial_id']}: {t['placement']}, {_result(t)}" for t in logs]
        return "\n".join(lines)
    lines = [f"{c.planner} on {c.family}: accepted {summary['accepted']}/{n}, executed {summary['executed']}, "
             f"executed successes {summary['executed_successes']}"
             + (f", undecided {summary['undecided']} (the VLM gave no usable reply)" if summary["undecided"] else "")
             + unlabelled]
    for t in logs:
        if t["undecided"]:
            lines.append(f"  {t['trial_id']}: undecided, nothing executed [{t['undecided']}]")
            continue
        state = "accepted" if t["accepted"] else "rejected"
        lines.append(f"  {t['trial_id']}: slot {t['slot']} ({t['placement']}), {state}, {_result(t)}, "
                     f"{t['rounds']} refinement rounds" + (f" [{t['rejection']}]" if t["rejection"] else ""))
    scores = summary["critic"]
    if scores is not None:
        fmt = lambda v: "na" if v is None else f"{v:.2f}"  # noqa: E731
        count = lambda v: "na" if v is None else str(v)  # noqa: E731
        lines.append(f"critic: TP {count(scores['tp'])} FP {count(scores['fp'])} TN {count(scores['tn'])} FN "
                     f"{count(scores['fn'])} over {scores['n_decided']} decided trials; precision "
                     f"{fmt(scores['precision'])} recall {fmt(scores['recall'])} F1 {fmt(scores['f1'])}")
    elif c.critic:
        lines.append("critic scores: no trial was decided" + (" and labelled" if summary["unlabelled"] else ""))
    else:
        lines.append("critic scores: run with --critic (rejected plans must be executed to score the critic)")
    return "\n".join(lines)


def _result(t: dict[str, Any]) -> str:
    return "success" if t["executed_success"] else t["failure_mode"] or "failure"
