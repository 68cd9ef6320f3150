"""`vptwin up`: start the runtime nodes around a hub on loopback (or joined to one elsewhere: `--connect`) and
report any that dies, by name."""

from __future__ import annotations

import sys

from recorder.signals import graceful_termination
from vptwin_rt.cli import verb
from vptwin_rt.config import to_argv
from vptwin_rt.config.up import UpConfig
from vptwin_rt.device import resolve_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.policy.checkpoint import read_manifest
from vptwin_rt.world.drivers import DRIVERS, open_camera


@verb("up", help="Start runtime nodes (robot, sim pool, predictor, judge, camera, policy) on the bus; report a "
                 "node that dies",
      config=UpConfig)
def up(c: UpConfig) -> int:
    from vptwin_rt.runtime.supervisor import parse_nodes, runtime  # lazy: zenoh

    specs = parse_nodes(c.nodes, c.predictor, c.workers, tuple(to_argv(c.vlm)), tuple(to_argv(c.robot)),
                        c.robot.camera, operator=DRIVERS[c.robot.robot].operator, policy=c.policy, device=c.device)
    if any(s.kind in ("predictor", "policy") for s in specs) and c.device != "cpu":
        resolve_device(c.device)  # a GPU that is not there: one line before any node starts
    if any(s.kind == "robot" for s in specs):
        c.robot.check()  # a driver that cannot start: one line before any node starts
    if any(s.kind == "camera" for s in specs):
        open_camera(c.robot.camera)[0].release()  # a camera that does not open: one line before any node starts
    if any(s.kind == "policy" for s in specs):
        read_manifest(c.policy)  # not a policy checkpoint: one line before any node starts
    listen = None if c.connect else c.listen_endpoints()
    with graceful_termination():
        try:
            with runtime(specs, listen, c.session, c.ready_timeout, connect=c.connect) as rt:
                where = f"joined the hub at {rt.endpoint}" if c.connect else f"on {rt.endpoint}"
                print(f"up: {', '.join(s.name for s in specs)} {where} (session {c.session})",
                      file=sys.stderr, flush=True)
                death = rt.next_death(c.duration)
                if death is not None:
                    name, code = death
                    raise VPTwinError(f"node {name!r} died (exit code {code}); stopping the others")
        except KeyboardInterrupt:
            pass
    return 0
