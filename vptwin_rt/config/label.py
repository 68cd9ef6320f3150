"""`vptwin label`'s config."""

from __future__ import annotations

from dataclasses import dataclass

from vptwin_rt.config import group, opt
from vptwin_rt.config.common import BackendOptions
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True, kw_only=True)
class LabelConfig:
    """The outcome (and the layout) of a finished log whose robot did not measure it (`world/label.py`)."""

    log: str = opt("log", help="the episode or trial log (.mcap)")
    success: bool = opt("--success", default=False, action="store_true", help="it succeeded")
    failure: bool = opt("--failure", default=False, action="store_true", help="it failed")
    failure_mode: str = opt("--failure-mode", default="", metavar="MODE",
                            help="with --failure: how (e.g. tipped_over; default: not said)")
    vlm: bool = opt("--vlm", default=False, action="store_true",
                    help="the VLM backend judges the log's stills (the paper's success prompt, then the verdict; "
                         "needs --backend openai)")
    vlm_backend: BackendOptions = group(BackendOptions, what="--vlm's verdict")
    by: str | None = opt("--by", default=None, metavar="NAME",
                         help="who labels (recorded with the label; default: the login name; --vlm: the backend)")
    reason: str = opt("--reason", default="", help="why, in words (recorded with the label)")
    trial: str | None = opt("--trial", default=None, metavar="TRIAL_ID",
                            help="the one trial of the log the label is for (default: every trial waiting for one)")
    placement: str | None = opt("--placement", default=None,
                                help="record the layout: the marker slot the object was set out at")
    variant: str | None = opt("--variant", default=None, help="record the layout: the family's variant")
    json: bool = opt("--json", default=False, action="store_true", help="print the new metadata as JSON", how=True)

    def __post_init__(self) -> None:
        verdicts = sum((self.success, self.failure, self.vlm))
        if verdicts > 1:
            raise VPTwinError("give one of --success, --failure and --vlm")
        if not verdicts and self.placement is None and self.variant is None:
            raise VPTwinError("nothing to label: give --success, --failure or --vlm, or the layout (--placement, "
                              "--variant)")
        if self.failure_mode and not self.failure:
            raise VPTwinError("--failure-mode is for --failure")
        if self.vlm and self.vlm_backend.chat() is None:
            raise VPTwinError("--vlm needs a VLM that sees the stills: --backend openai --base-url URL (the offline "
                              "backend judges outcomes from object poses, not from pictures)")
        if self.vlm and self.by:
            raise VPTwinError("--by names an operator; a --vlm label is the backend's")
