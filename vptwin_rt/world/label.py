"""Outcome labels where no object poses measure an outcome (a real rig): the operator's answer at the end of a
trial or an episode, a VLM's judgement of its stills, or `vptwin label LOG` afterwards.

A trial or a recording on a driver without object poses writes its outcome as `unlabelled` (never a success
or a failure computed from poses it does not have), then asks its labeller (`--label ask|later`):

* `ask`: the operator on this terminal (`OperatorLabel`): `s` for a success, `f` (optionally a failure mode,
  `f tipped_over`) for a failure, an empty line to leave it; no terminal (the end of the input) leaves it too;
* `later`: nobody now; `vptwin label LOG --success|--failure`, or `--vlm` (the VLM backend judges the
  episode's stills: `judge_log`, `planner.vlm.VLMOutcomeJudge`), labels it afterwards.

The label (`schemas.records.OutcomeLabel`, on `/episode/label`) is written into the log while it is open;
`label_log` adds one to a finished log (`recorder.label.relabel`: a new file, moved over the old one whole) and
records the layout (slot and variant) where the operator gives it. Readers take a label in place of the
unmeasured outcome: `EpisodeLog.trial_outcomes` (eval's critic tables, `vptwin plan`'s scores) and the
metadata's `outcome`, which the label sets (`select_demos`, `vptwin rollouts`, the replay runner read it).
"""

from __future__ import annotations

import getpass
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

import numpy as np

from recorder.label import relabel
from replay import open_log
from schemas import messages as m
from schemas import topics
from schemas.records import UNLABELLED, EpisodeMeta, OutcomeLabel
from vptwin_rt.errors import VPTwinError

LABEL_KEY = "outcome_label"  # provenance: who labelled the outcome (`operator:NAME`, `vlm:BACKEND`)
NO_POSES = "no object poses on this rig: the outcome is not measured (label it)"
STILLS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)  # what a VLM judge sees of an episode (the success prompt's grouping)


class Terminal:
    """The operator's lines, read on one thread so that several prompts (the layout's go, an outcome) share
    the terminal: each takes the next line typed after it was asked."""

    def __init__(self, stdin: TextIO | None = None) -> None:
        self._stdin = stdin if stdin is not None else sys.stdin
        self._lines: queue.Queue[str | None] = queue.Queue()
        self.ended = False  # the input ended (no terminal): nobody answers
        self._reader: threading.Thread | None = None

    def _read(self) -> None:
        for line in self._stdin:
            self._lines.put(line)
        self._lines.put(None)

    def discard(self) -> None:
        """Forget lines typed before now (a go given before the arms were home does not count)."""
        while True:
            try:
                if self._lines.get_nowait() is None:
                    self.ended = True
            except queue.Empty:
                return

    def line(self, timeout_s: float | None) -> str | None:
        """The next line typed, or None after `timeout_s` or once the input has ended."""
        if self._reader is None:
            self._reader = threading.Thread(target=self._read, daemon=True, name="operator-stdin")
            self._reader.start()
        if self.ended:
            if timeout_s:
                time.sleep(timeout_s)
            return None
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if line is None:
            self.ended = True
        return line


# (trial_id, family, variant, the executed frames) -> the label, or None: left unlabelled
Labeller = Callable[[str, str, str, list[np.ndarray]], "OutcomeLabel | None"]


class OperatorLabel:
    """`--label ask`: the operator's answer on the terminal (see the module doc)."""

    def __init__(self, terminal: Terminal | None = None, name: str | None = None) -> None:
        self.terminal = terminal or Terminal()
        self.name = name or login_name()

    def __call__(self, trial_id: str, family: str, variant: str, frames: list[np.ndarray]) -> OutcomeLabel | None:
        what = f"trial {trial_id}" if trial_id else f"the {family} episode"
        self.terminal.discard()
        while True:
            print(f"robot: did {what} ({variant}) succeed? s = success, f [FAILURE_MODE] = failure, Enter = leave "
                  "it unlabelled (`vptwin label` later)", file=sys.stderr, flush=True)
            line = self.terminal.line(None)
            if line is None or not line.strip():
                print(f"robot: {what} left unlabelled", file=sys.stderr, flush=True)
                return None
            word, _, mode = line.strip().partition(" ")
            if word.lower() in ("s", "success"):
                return operator_label(True, self.name, trial_id=trial_id)
            if word.lower() in ("f", "failure"):
                return operator_label(False, self.name, failure_mode=mode.strip(), trial_id=trial_id)
            print(f"robot: {line.strip()!r} is not s, f or an empty line", file=sys.stderr, flush=True)


def login_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "operator"


def operator_label(success: bool, name: str | None = None, *, failure_mode: str = "", reason: str = "",
                   trial_id: str | None = None) -> OutcomeLabel:
    """The operator's label (`vptwin label LOG --success|--failure [--by NAME]`)."""
    return OutcomeLabel(success, "operator", name or login_name(), failure_mode=failure_mode, reason=reason,
                        trial_id=trial_id or "", wall_time_ns=time.time_ns())


def judge_log(judge, path: str | Path, trial_id: str | None = None) -> OutcomeLabel:
    """`vptwin label LOG --vlm`: the judge's verdict (`planner.vlm.VLMOutcomeJudge`) on the log's camera frames
    at `STILLS` of it, as a label."""
    with open_log(path) as log:
        meta = log.meta
        times, frames = log.frames()
    if not len(times):
        raise VPTwinError(f"{path}: no camera frames for the VLM to judge")
    idx = [int(round(f * (len(frames) - 1))) for f in STILLS]
    success, failure_mode, reason = judge.judge({f: frames[i] for f, i in zip(STILLS, idx)}, meta.family,
                                                meta.variant)
    return OutcomeLabel(success, "vlm", judge.backend_id, failure_mode="" if success else failure_mode,
                        reason=reason, trial_id=trial_id or "", wall_time_ns=time.time_ns())


def apply_label(meta: EpisodeMeta, label: OutcomeLabel) -> EpisodeMeta:
    """`meta` with the outcome `label` gives (its failure mode, who labelled it)."""
    meta.outcome, meta.failure_mode = label.outcome, label.failure_mode
    meta.provenance[LABEL_KEY] = f"{label.by}:{label.labeller}"
    return meta


def label_log(path: str | Path, label: OutcomeLabel | None = None, *, placement: str | None = None,
              variant: str | None = None, calls: list = ()) -> tuple[EpisodeMeta, list[str]]:
    """Label a finished log: its outcome (`label`, with the VLM exchanges that made it: `calls`) and / or its
    layout. Returns its new metadata and the trials the label decides. One line for a log that is no VPTwin
    episode, damaged or still being written, whose outcome was measured from object poses, with no trial waiting
    for a label, or a layout its family lacks."""
    from vptwin_rt.world.families import make_layout  # lazy: mujoco

    if label is None and placement is None and variant is None:
        raise VPTwinError("nothing to label: give --success or --failure, --vlm, or --placement / --variant")
    path = Path(path)
    with open_log(path) as log:  # one line for a missing, foreign or unreadable file
        meta = log.meta
        t_end = log.summary.statistics.message_end_time if log.summary.statistics else 0
        measured = topics.OBJECT_POSES.name in log.channels
        trials = [msg.trial_id for _, msg in log.records(topics.TRIAL_OUTCOME)]
        waiting = [msg.trial_id for _, msg in log.records(topics.TRIAL_OUTCOME) if msg.failure_mode == UNLABELLED]
    if measured:
        raise VPTwinError(f"{path}: its robot measured the object poses it records (its outcome: "
                          f"{meta.outcome or 'none'}); a label is for a log whose robot measured none (a real rig's)")
    decided: list[str] = []
    if label is not None:
        if trials:
            decided = [t for t in waiting if label.trial_id in ("", t)]
            if not decided:
                which = f"trial {label.trial_id!r}" if label.trial_id else "no trial in it"
                raise VPTwinError(f"{path}: {which} waits for a label (trials {', '.join(trials)}; waiting: "
                                  f"{', '.join(waiting) or 'none, nothing was executed unmeasured'})")
        apply_label(meta, label)
    if placement is not None or variant is not None:
        layout = make_layout(meta.family, placement or meta.placement, variant or meta.variant or None)
        meta.placement, meta.variant = layout.placement, layout.variant
    added = []
    if label is not None:
        for call in calls:
            call.timestamp.CopyFrom(m.timestamp(t_end))
            added.append((topics.VLM_CALL, call, t_end))
        added.append((topics.OUTCOME_LABEL, label.to_proto(t_end), t_end))
    relabel(path, meta, added)
    return meta, decided


def write_measured(meta: EpisodeMeta, outcome) -> None:
    """An outcome object poses measured (`world.outcomes.Outcome`, or a robot node's ack of one) into `meta`: its
    success or failure, failure mode and reason (`label_unmeasured`: where nothing measured it)."""
    meta.outcome = "success" if outcome.success else "failure"
    meta.failure_mode = outcome.failure_mode
    meta.provenance["outcome_reason"] = outcome.reason


def label_unmeasured(writer, trial_id: str, family: str, variant: str, frames: list[np.ndarray], t_ns: int,
                     labeller: Labeller | None) -> OutcomeLabel | None:
    """An executed trial or episode whose outcome nobody measured: say so in its metadata, ask `labeller`, and
    write the label it gives into the open log (`writer`) at `t_ns`."""
    writer.meta.outcome, writer.meta.failure_mode = "", ""
    writer.meta.provenance["outcome_reason"] = NO_POSES
    label = labeller(trial_id, family, variant, frames) if labeller is not None else None
    if label is not None:
        writer.add_message(topics.OUTCOME_LABEL, t_ns, label.to_proto(t_ns))
        apply_label(writer.meta, label)
    return label
