"""`vptwin view`: watch logs, or the live bus, in Rerun."""

from __future__ import annotations

import sys

from vptwin_rt.cli import verb
from vptwin_rt.config.view import ViewConfig

# rerun (0.6 s to import) is imported inside the verb, so every other `vptwin` command starts without it.


@verb("view", help="Watch logs or the live bus in Rerun (.rrd file, spawned viewer or a running one)",
      config=ViewConfig)
def view(c: ViewConfig) -> int:
    paths = c.paths()
    from vptwin_rt.view.rerun_view import view as show  # lazy: rerun

    show(paths, save=c.save, spawn=c.spawn, connect=c.connect, bus=c.bus, session=c.session, duration=c.duration,
         sources=c.sources, on_log=lambda path, counts: print(
             f"{path}: " + ", ".join(f"{e} {n}" for e, n in counts.items()), file=sys.stderr))
    if c.save:
        print(f"wrote {c.save}")
    return 0
