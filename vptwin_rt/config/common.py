"""Options several verbs share: the VLM backend's, the bench's jobs and threads, the torch device and precision,
the latent cache, Ray."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from replay.log import expand_logs
from vptwin_rt.config import opt
from vptwin_rt.device import PRECISIONS, check_device, check_precision
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.chat import API_KEY_ENV, BACKENDS, ChatConfig
from vptwin_rt.scaleout import LOCAL_RAY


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
