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
    p.add_argument("--sources", type=Path, action="append", default=[], metavar="DIR",
                   help="where to find the source episodes of prediction logs that moved (by episode id; repeatable)")


@verb("view", help="Watch logs or the live bus in Rerun (.rrd file, spawned viewer or a running one)", args=_args)
def view(args) -> int:
    if not (args.save or args.spawn or args.connect):
        raise VPTwinError("say where to show it: --save FILE.rrd, --spawn or --connect URL")
    if not args.logs and args.bus is None:
        raise VPTwinError("give logs to view, or --bus to watch the live bus")
    if args.logs and args.bus is not None:
        raise VPTwinError("view logs or the live bus, not both in one recording")
    import rerun as rr

    from vptwin_rt.view.rerun_view import APP_ID, blueprint, episode_prefix, log_episode, psnr_entity

    rec = rr.RecordingStream(APP_ID, recording_id=args.save.stem if args.save else None)
    paths = expand_logs(args.logs)
    if args.logs and not paths:
        raise VPTwinError(f"no .mcap files in {' '.join(args.logs)}")
    logs = [open_log(p) for p in paths]
    sources = _prediction_sources(logs, args.sources)
    # One log: entity paths exactly as Rerun's MCAP import names them. Several: one subtree per episode
    # (derived logs join the subtree of the episode they come from), so episodes never overlay.
    prefixes = [episode_prefix(log.meta.source_episode or log.meta.episode_id) if len(logs) > 1 else ""
                for log in logs]
    episodes: dict[str, set[str]] = {}
    for log, prefix in zip(logs, prefixes):
        names = episodes.setdefault(prefix, set())
        names.update(log.topic_names)
        if log.path in sources:  # the source's real frames and series join it, with a PSNR series per stream
            names.update((topics.CAMERA.name, topics.ACTION.name, topics.JOINT_STATE.name))
            names.update(psnr_entity(p) for p in log.prediction_names())
    bp = blueprint(episodes) if logs else None
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(args.save, default_blueprint=bp)
    elif args.spawn:
        rec.spawn(default_blueprint=bp)
    else:
        rec.connect_grpc(args.connect, default_blueprint=bp)
    given = {log.path.resolve() for log in logs}
    shown: set[tuple[str, Path]] = set()  # (prefix, source) whose channels are already in the recording
    for log, prefix in zip(logs, prefixes):
        source_path = sources.get(log.path)
        if source_path is None:
            counts = log_episode(rec, log, prefix)
        else:
            key = (prefix, source_path.resolve())
            with open_log(source_path) as source:
                counts = log_episode(rec, log, prefix, source=source,
                                     with_source_channels=key[1] not in given and key not in shown)
            shown.add(key)
        print(f"{log.path}: " + ", ".join(f"{e} {n}" for e, n in counts.items()), file=sys.stderr)
        log.close()
    if args.bus is not None:
        _view_bus(rec, args)
    rec.flush()
    rec.disconnect()
    if args.save:
        print(f"wrote {args.save}")
    return 0


def _prediction_sources(logs, source_dirs: list[Path]) -> dict[Path, Path]:
    """prediction log path -> its source episode log (the recorded path when unchanged, else one given on the
    command line or found under --sources by episode id), for every prediction log without real frames."""
    from evaluator.streams import find_source
    from schemas.artifacts import is_derived

    wanted = [log for log in logs if log.prediction_names() and topics.CAMERA.name not in log.channels]
    if not wanted:
        return {}
    for d in source_dirs:
        if not d.is_dir():
            raise VPTwinError(f"--sources {d}: not a directory")
    episodes: dict[str, Path] = {}
    for log in logs:
        if topics.CAMERA.name in log.channels and not is_derived(log.path):
            episodes.setdefault(log.meta.episode_id, log.path)
    for path in expand_logs(source_dirs):
        if is_derived(path):
            continue
        with open_log(path) as episode:
            episodes.setdefault(episode.meta.episode_id, path)
    hint = "pass --sources DIR with the folder that holds it now"
    return {log.path: find_source(log.path, log.meta.provenance, log.prediction_info(log.prediction_names()[0]),
                                  episodes, hint) for log in wanted}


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
