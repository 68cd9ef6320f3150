"""`vptwin log info`: a human summary of a log from its summary section (no payload decoding)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from replay.log import EpisodeLog
from replay.validate import describe_gap
from schemas import topics


def log_info(path: str | Path) -> dict[str, Any]:
    with EpisodeLog(path, require_meta=False) as log:
        stats = log.summary.statistics
        start, end = (stats.message_start_time, stats.message_end_time) if stats else (0, 0)
        channels = []
        for name in log.topic_names:
            ch = log.channels[name]
            entry = topics.classify(name)
            channels.append({
                "topic": name,
                "schema": log.schema_name(name),
                "messages": log.message_count(name),
                "registered": entry is not None,
                "description": entry.description if entry else "not a VPTwin topic",
                "metadata": dict(ch.metadata),
            })
        gaps = []
        if topics.BUS_GAP.name in log.channels:
            gaps = [describe_gap(gap) for _, gap in log.records(topics.BUS_GAP)]
        return {
            "path": str(log.path),
            "size_bytes": log.path.stat().st_size,
            "library": log.library,
            "messages": stats.message_count if stats else 0,
            "chunks": len(log.summary.chunk_indexes),
            "start_ns": start,
            "end_ns": end,
            "duration_s": (end - start) / 1e9 if stats and stats.message_count else 0.0,
            "metadata": log.meta.to_wire() if log.meta_record is not None else None,  # as the log spells it
            "seeds": log.seed_ids(),
            "predictions": log.prediction_names(),
            "attachments": [a.name for a in log.summary.attachment_indexes],
            "channels": channels,
            "gaps": gaps,
        }


def format_info(info: dict[str, Any]) -> str:
    lines = [
        f"{info['path']}  ({info['size_bytes'] / 1e6:.2f} MB, {info['chunks']} chunks, written by {info['library']})",
        f"  {info['messages']} messages over {info['duration_s']:.2f} s",
    ]
    meta = info["metadata"]
    if meta is None:
        lines.append("  no VPTwin episode metadata (foreign MCAP?)")
    else:
        keys = ("episode_id", "family", "variant", "placement", "split", "setting", "outcome", "failure_mode",
                "fps", "width", "height", "seed", "source_episode")
        lines.append("  " + "  ".join(f"{k}={meta[k]}" for k in keys if meta[k] not in ("", None)))
        if meta["provenance"]:
            lines.append("  provenance: " + ", ".join(f"{k}={v}" for k, v in sorted(meta["provenance"].items())))
    if info["seeds"]:
        lines.append(f"  rollout seeds: {', '.join(map(str, info['seeds']))}")
    if info["predictions"]:
        lines.append(f"  predictions: {', '.join(info['predictions'])}")
    if info["attachments"]:
        lines.append(f"  attachments: {', '.join(info['attachments'])}")
    if info["gaps"]:
        lines.append(f"  bus gaps ({len(info['gaps'])}): recorded from the bus with messages missing")
        lines.extend(f"    {g}" for g in info["gaps"])
    width = max((len(c["topic"]) for c in info["channels"]), default=10)
    lines.append(f"  {'topic':<{width}}  {'messages':>8}  schema")
    for c in info["channels"]:
        lines.append(f"  {c['topic']:<{width}}  {c['messages']:>8}  {c['schema']}")
    return "\n".join(lines)
