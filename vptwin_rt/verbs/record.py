"""`vptwin record`: scripted demonstrations from the proxy-real world into typed MCAP logs."""

from __future__ import annotations

import json

from vptwin_rt.cli import verb


def _args(p) -> None:
    p.add_argument("--family", required=True, help="a task family, a comma list, or 'all'")
    p.add_argument("--episodes", type=int, required=True, help="attempts per family (only successes are kept)")
    p.add_argument("--out", required=True, help="output directory for the .mcap logs")
    p.add_argument(
        "--placement", default=None, help="one marker slot (center/left/right/far/near); default: all listed"
    )
    p.add_argument("--seed", type=int, default=0, help="recording seed (same seed, same bytes)")
    p.add_argument("--size", type=int, default=128, help="frame width and height in pixels (default 128)")
    p.add_argument("--gap", type=float, default=1.0,
                   help="sim-to-real gap scale of the proxy-real world's hidden physics (default 1: as designed; "
                        "2 doubles every hidden range around the twin's nominal value; docs/world.md)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


@verb("record", help="Record scripted demonstrations from the proxy-real world (kept = verified successes)", args=_args)
def record_cmd(args) -> int:
    from vptwin_rt.world.families import parse_families
    from vptwin_rt.world.record import record

    summary = record(
        parse_families(args.family),
        args.episodes,
        args.out,
        placement=args.placement,
        seed=args.seed,
        size=args.size,
        progress=True,
        gap=args.gap,
    )
    if args.json:
        print(json.dumps(summary.as_dict(), indent=2))
    else:
        print(f"kept {len(summary.kept)} of {summary.attempts} episodes in {args.out}")
        for reason, n in sorted(summary.rejected.items()):
            print(f"  rejected {n}: {reason}")
    return 0
