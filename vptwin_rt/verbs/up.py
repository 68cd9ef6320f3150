"""`vptwin up`: start the runtime nodes on loopback and report any that dies, by name."""

from __future__ import annotations

import sys

from recorder.signals import graceful_termination
from vptwin_rt.bus.session import DEFAULT_ENDPOINT, check_endpoint
from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.chat import add_backend_args, backend_argv, config_from_args


def _args(p) -> None:
    p.add_argument("--nodes", default="robot,sim,predictor,judge",
                   help="comma list of node kinds (robot, sim, predictor, judge), optionally name=kind (default: all "
                        "four)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"where the hub listens (default {DEFAULT_ENDPOINT}, loopback only; e.g. "
                        "unixsock-stream/PATH, or tcp/0.0.0.0:7447 to accept other machines)")
    p.add_argument("--session", default="default", help="bus session name (key prefix vptwin/<session>/)")
    p.add_argument("--predictor", default="copy-last",
                   help="predictor spec of predictor nodes: copy-last, sim-seed0, a checkpoint dir, module:factory")
    p.add_argument("--workers", type=int, default=1, help="worker processes of each sim node")
    add_backend_args(p, what="judge nodes' verdicts")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: never)")
    p.add_argument("--ready-timeout", type=float, default=300.0, help="seconds to wait for every node")


@verb("up", help="Start runtime nodes (robot, sim pool, predictor, judge) on the bus; report a node that dies",
      args=_args)
def up(args) -> int:
    from vptwin_rt.runtime.supervisor import parse_nodes, runtime

    config_from_args(args)  # a bad backend flag is one line here, not a dead node later
    specs = parse_nodes(args.nodes, args.predictor, args.workers, tuple(backend_argv(args)))
    listen = [check_endpoint(e) for e in (args.listen or [DEFAULT_ENDPOINT])]
    with graceful_termination():
        try:
            with runtime(specs, listen, args.session, args.ready_timeout) as rt:
                print(f"up: {', '.join(s.name for s in specs)} on {rt.endpoint} (session {args.session})",
                      file=sys.stderr, flush=True)
                death = rt.next_death(args.duration)
                if death is not None:
                    name, code = death
                    raise VPTwinError(f"node {name!r} died (exit code {code}); stopping the others")
        except KeyboardInterrupt:
            pass
    return 0
