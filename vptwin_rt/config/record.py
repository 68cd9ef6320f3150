"""`vptwin record`'s config."""

from __future__ import annotations

from dataclasses import dataclass

from vptwin_rt.config import opt


@dataclass(frozen=True, kw_only=True)
class RecordConfig:
    """Scripted demonstrations of some families from the proxy-real world (`world.record` checks the values)."""

    family: str = opt("--family", help="a task family, a comma list, or 'all'")
    episodes: int = opt("--episodes", type=int, help="attempts per family (only successes are kept)")
    out: str = opt("--out", help="output directory for the .mcap logs")
    placement: str | None = opt("--placement", default=None,
                                help="one marker slot (center/left/right/far/near); default: all listed")
    seed: int = opt("--seed", default=0, type=int, help="recording seed (same seed, same bytes)", shown=True)
    size: int = opt("--size", default=128, type=int, help="frame width and height in pixels (default 128)")
    gap: float = opt("--gap", default=1.0, type=float,
                     help="sim-to-real gap scale of the proxy-real world's hidden physics (default 1: as designed; "
                          "2 doubles every hidden range around the twin's nominal value; docs/world.md)")
    json: bool = opt("--json", default=False, action="store_true", help="print the summary as JSON", how=True)
