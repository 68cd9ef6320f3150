"""Make SIGTERM unwind like Ctrl-C, so open writers finish their files (Python's default SIGTERM does not)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


def _raise_interrupt(signum, frame):  # noqa: ARG001 - signal handler signature
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def graceful_termination() -> Iterator[None]:
    """Within this block SIGTERM raises KeyboardInterrupt (as SIGINT already does). Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
