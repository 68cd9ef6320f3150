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
    return Bar(iterable, file=sys.stderr, mininterval=interval, **kwargs)
