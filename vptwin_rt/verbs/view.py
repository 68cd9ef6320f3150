"""`vptwin view`: watch logs, or the live bus, in Rerun."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from recorder.signals import graceful_termination
from replay.log import decode, expand_logs, open_log
from schemas import topics
from vptwin_rt.bus.session import DEFAULT_ENDPOINT, KEY_ROOT, Inbox, Stamp, open_session, topic_of
from vptwin_rt.cli import verb
from vptwin_rt.errors import SchemaError, VPTwinError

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
    if args.logs and args.bus is not None:
        raise VPTwinError("view logs or the live bus, not both in one recording")
    import rerun as rr

    from vptwin_rt.view.rerun_view import APP_ID, blueprint, episode_prefix, log_episode

    rec = rr.RecordingStream(APP_ID, recording_id=args.save.stem if args.save else None)
    paths = expand_logs(args.logs)
    if args.logs and not paths:
        raise VPTwinError(f"no .mcap files in {' '.join(args.logs)}")
    logs = [open_log(p) for p in paths]
    # One log: entity paths exactly as Rerun's MCAP import names them. Several: one subtree per episode
    # (derived logs join the subtree of the episode they come from), so episodes never overlay.
    prefixes = [episode_prefix(log.meta.source_episode or log.meta.episode_id) if len(logs) > 1 else ""
                for log in logs]
    episodes: dict[str, set[str]] = {}
    for log, prefix in zip(logs, prefixes):
        episodes.setdefault(prefix, set()).update(log.topic_names)
    bp = blueprint(episodes) if logs else None
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(args.save, default_blueprint=bp)
    elif args.spawn:
        rec.spawn(default_blueprint=bp)
    else:
        rec.connect_grpc(args.connect, default_blueprint=bp)
    for log, prefix in zip(logs, prefixes):
        counts = log_episode(rec, log, prefix)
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
    from vptwin_rt.view.rerun_view import LiveView

    live = LiveView(rec)
    started = time.monotonic()
    with graceful_termination(), open_session(connect=[args.bus]) as session:
        # Newest samples win when the viewer falls behind: a live view must never slow the bus down.
        with Inbox(session, f"{KEY_ROOT}/{args.session}/**", 256, drop_oldest=True) as inbox:
            try:
                while True:
                    left = None if args.duration is None else args.duration - (time.monotonic() - started)
                    if left is not None and left <= 0:
                        break
                    sample = inbox.get(timeout=left)
                    if sample is not None:
                        _show(live, args.session, sample)
            except KeyboardInterrupt:
                pass


def _show(live, session_name: str, sample) -> None:
    name = topic_of(session_name, str(sample.key_expr))
    try:
        topic = topics.classify(name)
        if topic is None:
            return
        live.on_sample(name, Stamp.from_sample(sample).t_ns, decode(topic.schema_name, sample.payload.to_bytes(),
                                                                     name))
    except (ValueError, SchemaError) as exc:  # one bad sample must not end a live view
        print(f"skipped {name}: {exc}", file=sys.stderr)
