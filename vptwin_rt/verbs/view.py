"""`vptwin view`: watch logs, or the live bus, in Rerun."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from recorder.signals import graceful_termination
from replay.log import decode, expand_logs, open_log
from schemas import topics
from vptwin_rt.bus.session import DEFAULT_ENDPOINT, KEY_ROOT, open_session, topic_of
from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError

# rerun (0.6 s to import) is imported inside the verb, so every other `vptwin` command starts without it.


def _args(p) -> None:
    p.add_argument("logs", nargs="*", help="episode / rollout / prediction logs or directories")
    p.add_argument("--save", type=Path, help="write an .rrd file instead of streaming to a viewer")
    p.add_argument("--spawn", action="store_true", help="start a native Rerun viewer (needs a display)")
    p.add_argument("--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--bus", metavar="ENDPOINT", nargs="?", const=DEFAULT_ENDPOINT,
                   help=f"view the live Zenoh bus instead of logs (default endpoint {DEFAULT_ENDPOINT})")
    p.add_argument("--session", default="default", help="bus session name")
    p.add_argument("--duration", type=float, default=None, help="stop viewing the bus after this many seconds")


@verb("view", help="Watch logs or the live bus in Rerun (.rrd file, spawned viewer or a running one)", args=_args)
def view(args) -> int:
    if not (args.save or args.spawn or args.connect):
        raise VPTwinError("say where to show it: --save FILE.rrd, --spawn or --connect URL")
    if not args.logs and args.bus is None:
        raise VPTwinError("give logs to view, or --bus to watch the live bus")
    import rerun as rr

    from vptwin_rt.view.rerun_view import APP_ID, blueprint, image_entities, log_episode

    rec = rr.RecordingStream(APP_ID, recording_id=args.save.stem if args.save else None)
    paths = expand_logs(args.logs)
    if args.logs and not paths:
        raise VPTwinError(f"no .mcap files in {' '.join(args.logs)}")
    logs = [open_log(p) for p in paths]
    entities = sorted({e for log in logs for e in image_entities(log)}) or ["/real/camera"]
    bp = blueprint(entities)
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(args.save, default_blueprint=bp)
    elif args.spawn:
        rec.spawn(default_blueprint=bp)
    else:
        rec.connect_grpc(args.connect, default_blueprint=bp)
    for log in logs:
        counts = log_episode(rec, log)
        print(f"{log.path}: " + ", ".join(f"{e} {n}" for e, n in counts.items()), file=sys.stderr)
        log.close()
    if args.bus is not None:
        _view_bus(rec, args)
    rec.flush()
    rec.disconnect()
    if args.save:
        print(f"wrote {args.save}")
    return 0


def _view_bus(rec, args) -> None:
    import zenoh

    from vptwin_rt.view.rerun_view import LiveView

    live = LiveView(rec)
    started = time.monotonic()
    with graceful_termination(), open_session(connect=[args.bus]) as session:
        ring = session.declare_subscriber(f"{KEY_ROOT}/{args.session}/**", zenoh.handlers.RingChannel(256))
        try:
            while args.duration is None or time.monotonic() - started < args.duration:
                sample = ring.try_recv()
                if sample is None:
                    time.sleep(0.002)
                    continue
                name = topic_of(args.session, str(sample.key_expr))
                topic = topics.classify(name)
                if topic is None:
                    continue
                attachment = json.loads(sample.attachment.to_bytes()) if sample.attachment else {}
                live.on_sample(name, int(attachment.get("t", 0)), decode(topic.schema_name, sample.payload.to_bytes(),
                                                                         name))
        except KeyboardInterrupt:
            pass
        finally:
            ring.undeclare()
