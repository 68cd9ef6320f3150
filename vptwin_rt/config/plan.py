"""`vptwin plan`'s config."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.records import PLANNING_FAMILIES
from vptwin_rt.config import group, opt
from vptwin_rt.config.common import BackendOptions, LabelOptions, RobotOptions, check_devices, device, predictor_options
from vptwin_rt.errors import VPTwinError

PLANNERS = ("vptwin", "sim-only", "open-loop")
EXECUTIONS = ("ensemble", "chunk")
DEFAULT_BUS = "tcp/127.0.0.1:7447"


@dataclass(frozen=True, kw_only=True)
class PlanConfig:
    """Planning trials on a robot (the proxy-real world by default; staged planner, sim-only baseline or open-loop
    policy), one log each."""

    family: str = opt("--family", choices=PLANNING_FAMILIES)
    trials: int = opt("--trials", type=int, help="planning trials (layouts cycle over placements)")
    out: str = opt("--out", help="output directory for the trial logs")
    predictor: str | None = opt("--predictor", default=None,
                                help="vptwin: a stage-2 `vptwin train` checkpoint dir trained for the family "
                                     "(required)")
    predictor_option: tuple[str, ...] = opt("--predictor-option", default=(), action="append", metavar="KEY=VALUE",
                                            help="keyword for the checkpoint predictor (e.g. pixel_residual=false; "
                                                 "JSON value), repeatable")
    reference_predictor: bool = opt("--reference-predictor", default=False, action="store_true",
                                    help="debugging: let --predictor (or, with --bus, the predictor node) be "
                                         "copy-last, sim-seed0 or module:factory (b_vp then does not judge a learned "
                                         "real-domain prediction)")
    demos: str | None = opt("--demos", default=None,
                            help="vptwin: recorded training episodes of the family (`vptwin record`); the motion "
                                 "note and six substages are derived from them and cached in DIR/.vptwin-cache")
    planner: str = opt("--planner", default="vptwin", choices=PLANNERS,
                       help="vptwin: staged, b_sim and b_vp; sim-only: SIMPACT-style whole-skill, simulation judge "
                            "only; open-loop: the --policy executed without verification (no acceptance decision)")
    policy: str | None = opt("--policy", default=None, metavar="DIR",
                             help="open-loop: a `vptwin train-policy` checkpoint directory (with --bus: the policy "
                                  "node's)")
    execution: str = opt("--execution", default="ensemble", choices=EXECUTIONS,
                         help="open-loop: temporal ensembling of every step's chunk (default, as ACT) or chunk by "
                              "chunk")
    critic: bool = opt("--critic", default=False, action="store_true",
                       help="plan through every substage and execute rejected plans too (for critic scores)")
    seed: int = opt("--seed", default=0, type=int, help="trial seed (world physics and proposal noise)",
                    shown=True)
    placement: str | None = opt("--placement", default=None,
                                help="one marker slot; default: cycle over the family's slots")
    seeds: int = opt("--seeds", default=10, type=int,
                     help="twin rollout seeds per candidate (default 10, as the paper)")
    size: int = opt("--size", default=64, type=int, help="frame and rollout size in pixels (default 64)")
    threads: int | None = opt("--threads", default=None, type=int,
                              help="torch CPU threads of the predictor (default: torch's, every core; the open-loop "
                                   "policy: 1)", how=True)
    device: str = device("the predictor (a checkpoint) or the open-loop policy runs")
    vlm: BackendOptions = group(BackendOptions)
    robot: RobotOptions = group(RobotOptions, keyed_when_set=True)
    label: LabelOptions = group(LabelOptions, keyed_when_set=True)
    overwrite: bool = opt("--overwrite", default=False, action="store_true", help="replace existing trial logs")
    json: bool = opt("--json", default=False, action="store_true", help="print the summary as JSON", how=True)
    bus: str | None = opt("--bus", default=None, metavar="ENDPOINT", nargs="?", const=DEFAULT_BUS,
                          help="run the trials through the runtime nodes of `vptwin up` at ENDPOINT (robot, sim, "
                               "judge and, for vptwin, predictor nodes; the predictor and the judge's backend are "
                               "then the nodes'; open-loop: robot and policy nodes)")
    session: str = opt("--session", default="default", help="bus session name with --bus", how=True)
    node_timeout: float = opt("--node-timeout", default=120.0, type=float,
                              help="seconds to wait for the nodes with --bus", how=True)

    def __post_init__(self) -> None:
        check_devices(self)
        if self.threads is not None and self.threads < 1:
            raise VPTwinError(f"--threads must be >= 1, got {self.threads}")
        if self.bus is not None and self.robot != RobotOptions():
            raise VPTwinError("--robot and its options are the robot node's with --bus (`vptwin up --robot ...`)")
        if self.bus is not None and self.device != "cpu":
            raise VPTwinError("--device is for the in-process predictor or policy; with --bus the predictor and "
                              "policy nodes run on the device `vptwin up --device` gave them")
        if self.planner == "open-loop":
            if self.policy is None and self.bus is None:
                raise VPTwinError("--planner open-loop needs --policy DIR (a `vptwin train-policy` checkpoint), or "
                                  "--bus with a policy node")
            if self.critic or self.vlm.backend != "offline":
                raise VPTwinError("--planner open-loop takes no --critic or VLM backend: it makes no decision to "
                                  "judge")
            if self.bus is not None and self.policy is not None:
                raise VPTwinError("--planner open-loop --bus runs the policy node's policy (`vptwin up --nodes "
                                  "robot,policy --policy DIR`): give no --policy")
            return
        if self.policy is not None:
            raise VPTwinError("--policy is only for --planner open-loop")
        if self.bus is not None and self.predictor_option:
            raise VPTwinError("--predictor-option is for the in-process predictor; with --bus the predictor node "
                              "(`vptwin up`) loads its own")
        # without --reference-predictor, `planner.derive.check_checkpoint` names what a missing --predictor needs
        if self.planner == "vptwin" and self.predictor is None and self.bus is None and self.reference_predictor:
            raise VPTwinError("--predictor is required with --planner vptwin")

    @property
    def out_dir(self) -> Path:
        return Path(self.out)

    @property
    def predictor_options(self) -> dict[str, Any]:
        """--predictor-option KEY=VALUE pairs as keywords (a JSON value where it parses, else the string)."""
        return predictor_options(self.predictor_option)

    def demos_dir(self) -> Path:
        """The --demos folder vptwin derives its motion note and substages from (one line when it is missing:
        asked after the --predictor checkpoint is checked)."""
        if self.demos is None:
            raise VPTwinError(f"--planner vptwin needs --demos DIR: recorded training episodes of {self.family} "
                              f"(vptwin record --family {self.family} --out DIR)")
        return Path(self.demos)
