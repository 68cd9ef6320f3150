"""Make SIGINT/SIGTERM unwind as KeyboardInterrupt at a safe point, so open writers finish their files.

Python's default SIGTERM kills the process without unwinding (as bad as SIGKILL), and a KeyboardInterrupt
raised inside the MCAP writer's own flush leaves it unable to finish. Inside `graceful_termination()` both
signals raise KeyboardInterrupt, except while a writer is inside `critical()`: then the interrupt is raised
as soon as that write is complete.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_state = {"depth": 0, "pending": None}


def _handler(signum, frame):
    if _state["depth"]:
        _state["pending"] = signum
    else:
        raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def critical() -> Iterator[None]:
    """A region a signal must not cut in half (one message write, the file finish)."""
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        if not _state["depth"] and _state["pending"] is not None:
            signum, _state["pending"] = _state["pending"], None
            raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def graceful_termination() -> Iterator[None]:
    """Within this block SIGINT and SIGTERM raise KeyboardInterrupt between writes. Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
