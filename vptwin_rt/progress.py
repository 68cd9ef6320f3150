"""Progress bars of the long verbs, in one place: tqdm on stderr, redrawn ten times a second on a terminal and
written as a line every 30 s into a file (a bench step's log under `.bench/logs/`, a `nohup` log)."""

from __future__ import annotations

import sys

FILE_INTERVAL_S = 30.0  # seconds between lines when stderr is not a terminal


def progress_bar(iterable=None, **kwargs):
    from tqdm import tqdm

    class Bar(tqdm):
        def set_postfix(self, ordered_dict=None, refresh=False, **fields):
            # tqdm redraws on every postfix by default, which would write a line per call into a file; the
            # postfix shows at the next redraw instead
            super().set_postfix(ordered_dict, refresh, **fields)

    interval = 0.1 if sys.stderr.isatty() else FILE_INTERVAL_S
    # maxinterval too: tqdm's monitor thread redraws a bar that has not drawn for maxinterval (10 s by default),
    # which put a second line into a file some 20 s after each one
    return Bar(iterable, file=sys.stderr, mininterval=interval, maxinterval=max(interval, 10.0), **kwargs)
