"""Options several verbs share: the VLM backend's, the bench's jobs and threads, the torch device and precision,
the latent cache, Ray, the robot and who labels its outcomes."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from replay.log import expand_logs
from vptwin_rt.config import group, opt
from vptwin_rt.device import PRECISIONS, check_device, check_precision
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.chat import API_KEY_ENV, BACKENDS, ChatConfig
from vptwin_rt.scaleout import LOCAL_RAY
from vptwin_rt.world import drivers, label, safety


@dataclass(frozen=True, kw_only=True)
class BackendOptions:
    """`--backend offline|openai --base-url URL --model NAME --vlm-timeout S --vlm-retries N`: who does a verb's
    VLM work (`group(BackendOptions, what=...)` names that work in the help)."""

    HELP_FORMAT = {"what": "the planner's propose / judge / refine and the scene parse"}

    backend: str = opt("--backend", default="offline", choices=BACKENDS,
                       help="who does {what}: offline rules (default) or an OpenAI-compatible VLM server")
    base_url: str | None = opt("--base-url", default=None,
                               help="with --backend openai: the server's API root, e.g. http://127.0.0.1:8000/v1 "
                                    "(POST {{base-url}}/chat/completions); the API key, if the server needs one, "
                                    f"is read from ${API_KEY_ENV}")
    model: str | None = opt("--model", default=None, help="with --backend openai: the model name to request")
    vlm_timeout: float = opt("--vlm-timeout", default=120.0, type=float,
                             help="seconds per VLM request (default 120)")
    vlm_retries: int = opt("--vlm-retries", default=2, type=int,
                           help="extra attempts per VLM call after a bad reply, timeout or server error (default 2)")

    def __post_init__(self) -> None:
        self.chat()  # a bad flag is one line when the config is made, not a failure later

    def chat(self) -> ChatConfig | None:
        """The chat config these options ask for; None for the offline backend."""
        if self.backend == "offline":
            if self.base_url or self.model:
                raise VPTwinError("--base-url and --model need --backend openai")
            return None
        if not self.base_url:
            raise VPTwinError("--backend openai needs --base-url (e.g. http://127.0.0.1:8000/v1)")
        return ChatConfig(self.base_url, self.model or "", timeout_s=self.vlm_timeout,
                          retries=self.vlm_retries).check()

    def planner_backend(self, kin=None):
        """The planner backend these options ask for: the offline rules or the OpenAI-compatible VLM."""
        from vptwin_rt.planner.backend import OfflineBackend  # lazy: cv2, mujoco, pinocchio
        from vptwin_rt.world import ik as ikm  # lazy: mujoco, pinocchio
        from vptwin_rt.world import rig  # lazy: mujoco

        chat = self.chat()
        kin = kin or {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}
        if chat is None:
            return OfflineBackend(kin)
        from vptwin_rt.planner.vlm import OpenAIBackend  # lazy: cv2, mujoco, pinocchio

        return OpenAIBackend(chat, kin)


# Two single-thread models at a time train 1.5-1.8x the stage-2 steps per second of one on two threads here, and
# the demo took 32.0 instead of 41.3 minutes (docs/bench.md).
DEFAULT_JOBS = min(2, os.cpu_count() or 1)


def device(what: str = "the networks run"):
    """`--device cpu|cuda[:N]|auto` of every verb that runs a network (`vptwin_rt.device` resolves it), declared
    here once. How a step runs, not what it computes (`how=True`, like --threads, which also moves the numbers in
    their last bits): out of the bench's keys, so the keys and caches made on the CPU stay valid and a GPU run
    finds the CPU run's steps done; the default CPU computes bit for bit what it did before the option
    (`check_devices` checks the value's spelling)."""
    return opt("--device", default="cpu", how=True, metavar="DEVICE",
               help=f"where {what}: cpu (default, so results do not change with the machine), cuda, cuda:N, or "
                    "auto (cuda when torch sees a GPU, else cpu)")


def precision():
    """`--precision float32|bf16` of `vptwin train` (bf16 autocast; the weights stay float32)."""
    # bf16 changes the weights (a what, not a how), but its default is what training computed before the option
    # existed, so at float32 it stays out of the bench's keys and the keys made before it stay valid
    return opt("--precision", default="float32", choices=PRECISIONS, keyed_when_set=True,
               help="float32 (default) or bf16 autocast of the forward passes (the weights, the optimizer and the "
                    "checkpoint stay float32; docs/predictor.md says what runs in which precision)")


def check_devices(config) -> None:
    """The --device (and --precision) of `config`, checked when it is made: a bad name is one line before
    anything runs (whether the device exists is asked when the step resolves it)."""
    check_device(config.device)
    if hasattr(config, "precision"):
        check_precision(config.precision)


@dataclass(frozen=True, kw_only=True)
class JobsOptions:
    """`--jobs N --threads T --device D` of `vptwin bench` and `vptwin demo`: how the steps run."""

    jobs: int = opt("--jobs", default=DEFAULT_JOBS, type=int, metavar="N",
                    help="run the training steps N at a time, each in its own process (its output in "
                         f"OUT/.bench/logs/), with the cores shared among them (default {DEFAULT_JOBS}: two, or "
                         "one on a one-core machine)")
    threads: int | None = opt("--threads", default=None, type=int,
                              help="torch CPU threads of each training step (default: the cores divided by --jobs)")
    device: str = device("the training, replay, planning and evaluation steps run their networks")

    def __post_init__(self) -> None:
        check_devices(self)
        if self.threads is not None and self.threads < 1:
            raise VPTwinError(f"--threads must be at least 1, got {self.threads}")
        if self.jobs < 1:
            raise VPTwinError(f"--jobs must be at least 1, got {self.jobs}")


def latent_cache():
    """`--latent-cache DIR` of train and replay (vptwin_rt/predictor/latents.py): changes no result."""
    return opt("--latent-cache", default=None, metavar="DIR", how=True,
               help="keep clips encoded by the stage-1 encoder in DIR and reuse them (models sharing one stage 1 "
                    "encode each clip once; ~16 KiB per frame at 128 px; changes no result)")


def ray():
    """`--ray [ADDRESS]` of the verbs whose per-episode work can run as Ray tasks (same bytes)."""
    return opt("--ray", default=None, nargs="?", const=LOCAL_RAY, metavar="ADDRESS", how=True,
               help="run the per-episode jobs as Ray tasks: a local Ray started on demand, or the cluster at "
                    "ADDRESS (e.g. ray://head:10001); needs `pip install -e .[ray]`")


def predictor_options(pairs: tuple[str, ...]) -> dict:
    """`--predictor-option KEY=VALUE` pairs as keywords (a JSON value where it parses, else the string)."""
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise VPTwinError(f"--predictor-option: expected KEY=VALUE, got {pair!r}")
        if key == "device":
            raise VPTwinError("--predictor-option device: give the device with --device")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def named_files(names: tuple[str, ...], pattern: str = "*.mcap") -> list[Path]:
    """The files named (folders searched for `pattern`); one line when names were given but none is found."""
    files = expand_logs(names, pattern=pattern)
    if names and not files:
        raise VPTwinError(f"no {pattern.lstrip('*')} files in {' '.join(names)}")
    return files


# -- the robot: `vptwin up`, `record` and `plan` run any driver by name (docs/rig.md) ------------------------
@dataclass(frozen=True, kw_only=True)
class SafetyOptions:
    """The safety layer every robot driver runs behind (`vptwin_rt/world/safety.py`, docs/rig.md); joint limits
    and the workspace box come from the rig's model."""

    max_joint_speed: float = opt("--max-joint-speed", type=float, default=safety.MAX_JOINT_SPEED, metavar="RAD_S",
                                 help="robot: fastest an arm joint's command may move, rad/s (default pi per 1/15 s "
                                      "tick, wide enough for the scripted demos' wrist flips; a real Piper wants "
                                      "about 3); a faster command is clipped")
    max_joint_jump: float = opt("--max-joint-jump", type=float, default=safety.MAX_JOINT_JUMP, metavar="RAD",
                                help="robot: farthest an arm joint's command may be from its measured position, rad "
                                     "(default pi); a farther one is clipped")
    watchdog: float = opt("--watchdog", type=float, default=safety.WATCHDOG_S, metavar="S",
                          help="robot: hold the measured position when commands stop for this many seconds "
                               "mid-chunk (0: no watchdog)")

    def __post_init__(self) -> None:
        if not (self.max_joint_speed > 0 and self.max_joint_jump > 0 and self.watchdog >= 0):
            raise VPTwinError("--max-joint-speed and --max-joint-jump must be positive, --watchdog at least 0")

    def limits(self) -> safety.SafetyLimits:
        return safety.rig_limits(self.max_joint_speed, self.max_joint_jump, self.watchdog or None)


@dataclass(frozen=True, kw_only=True)
class RobotOptions:
    """Which driver runs the robot (`vptwin_rt/world/drivers.py`), what it needs, the rig's camera and the safety
    layer (record and plan group it `keyed_when_set`: a run on the default proxy-real world keeps its key)."""

    HELP_FORMAT = {"camera": "a real robot's camera (in process: record, plan)"}

    robot: str = opt("--robot", default="proxy-real", choices=drivers.ROBOTS,
                     help="robot: the driver: proxy-real (the embedded simulated rig, default), piper (the two "
                          "AgileX Piper arms over CAN; frames from --camera), replay (a recorded episode played "
                          "back, for dry runs)")
    can_left: str = opt("--can-left", default="can0", metavar="IFACE", help="robot piper: the left arm's CAN interface")
    can_right: str = opt("--can-right", default="can1", metavar="IFACE",
                         help="robot piper: the right arm's CAN interface")
    piper_speed: int = opt("--piper-speed", type=int, default=100, metavar="PCT",
                           help="robot piper: the arms' own speed percentage for each command (1-100; the safety "
                                "layer's --max-joint-speed paces the commands themselves)")
    piper_old_zero: bool = opt("--piper-old-zero", action="store_true", default=False,
                                help="robot piper: the arms' firmware counts joints 2 and 3 from the rig model's "
                                     "zero (before S-V1.6-3; `python -m vptwin_rt.world.piper check` tells)")
    replay_log: str | None = opt("--replay-log", default=None, metavar="LOG",
                                 help="robot replay: the episode log to play back")
    camera: str = opt("--camera", default="0", metavar="SOURCE",
                      help="{camera}: a device index, a video file, a stream URL or realsense[:SERIAL] (a RealSense "
                           "camera: the realsense extra; default 0)")
    safety: SafetyOptions = group(SafetyOptions)

    def __post_init__(self) -> None:
        if self.robot == "replay" and not self.replay_log:
            raise VPTwinError("--robot replay needs --replay-log LOG (the episode to play back)")
        if not 1 <= self.piper_speed <= 100:
            raise VPTwinError(f"--piper-speed is a percentage from 1 to 100, not {self.piper_speed}")
        if self.robot == "piper" and self.can_left == self.can_right:
            raise VPTwinError(f"--can-left and --can-right name two interfaces, not {self.can_left!r} twice")

    def check(self) -> None:
        """The driver can start here (one line if not: a missing log, CAN interface or SDK)."""
        drivers.check(self)


@dataclass(frozen=True, kw_only=True)
class LabelOptions:
    """Who says, at the end of a trial or an episode, an outcome the robot does not measure (no object poses: a
    real rig's; `world/label.py`)."""

    label: str = opt("--label", default="ask", choices=("ask", "later"),
                     help="an outcome the robot does not measure (no object poses): ask the operator at the end of "
                          "each trial or episode (default; with no terminal it stays unlabelled), or leave it for "
                          "`vptwin label LOG`")
    operator: str | None = opt("--operator", default=None, metavar="NAME",
                               help="who answers --label ask (recorded with the label; default: the login name)")

    def labeller(self, terminal=None):
        """The labeller these options ask for (None: later); `terminal`: shared with the layout's go."""
        return label.OperatorLabel(terminal, self.operator) if self.label == "ask" else None
