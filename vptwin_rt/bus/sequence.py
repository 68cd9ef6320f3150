"""Gap and restart detection from the stamps every bus sample carries (publisher id, start epoch, seq)."""

from __future__ import annotations

from dataclasses import dataclass

from vptwin_rt.bus.session import Stamp


@dataclass(frozen=True)
class Gap:
    topic: str
    publisher: str
    epoch_ns: int
    first_missing: int
    last_missing: int  # inclusive; first - 1 when nothing is known to be missing (a clean restart)
    restarted: bool
    previous_epoch_ns: int
    last_seen: int  # the last sequence number seen before the gap (of the previous incarnation on a restart)
    t_ns: int  # log time of the sample that revealed it

    @property
    def missing(self) -> int:
        return self.last_missing - self.first_missing + 1

    def describe(self) -> str:
        what = (f"publisher {self.publisher!r} restarted (epoch {self.previous_epoch_ns} -> {self.epoch_ns}, "
                f"last seen seq {self.last_seen})" if self.restarted else f"publisher {self.publisher!r}")
        lost = f"seq {self.first_missing}..{self.last_missing} missing ({self.missing})" if self.missing else \
            "nothing missing since the restart"
        return f"{self.topic}: {what}: {lost}"


class SequenceTracker:
    """Per (topic, publisher): the epoch and the last sequence number seen.

    The first sample of a publisher on a topic sets the baseline (a recorder that joins late cannot know what
    came before). A jump within one epoch is a gap; a new epoch is a restart, whose own missing prefix
    (seq 0 .. first seen - 1) is the gap. A sample at or below the last seen seq of its epoch is a duplicate.
    """

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], tuple[int, int]] = {}

    def observe(self, topic: str, stamp: Stamp) -> tuple[Gap | None, bool]:
        """(the gap this sample reveals or None, whether the sample is new rather than a duplicate)."""
        if stamp.seq < 0:  # a publisher that does not number its samples: nothing to check
            return None, True
        key = (topic, stamp.publisher)
        previous = self._last.get(key)
        if previous is None:
            self._last[key] = (stamp.epoch_ns, stamp.seq)
            return None, True
        epoch, last = previous
        if stamp.epoch_ns == epoch:
            if stamp.seq <= last:
                return None, False
            self._last[key] = (epoch, stamp.seq)
            if stamp.seq == last + 1:
                return None, True
            return Gap(topic, stamp.publisher, epoch, last + 1, stamp.seq - 1, False, 0, last, stamp.t_ns), True
        if stamp.epoch_ns < epoch:  # a late sample of an incarnation already superseded
            return None, False
        self._last[key] = (stamp.epoch_ns, stamp.seq)
        return Gap(topic, stamp.publisher, stamp.epoch_ns, 0, stamp.seq - 1, True, epoch, last, stamp.t_ns), True
