"""Which rollout clip fills each of the model's conditioning slots (training and the context ablations).

The rule everywhere: given an ordered list of rollout seeds, slot j gets seeds[j mod len(seeds)], so k
distinct rollouts are repeated cyclically across the slots; an empty list means all-zero context (k = 0).
Training uses the episode's conditioning set (its pool, `schemas.records`: success seeds 0..9, failure seeds
1..10); with fewer seeds on disk the available ones are cycled the same way. Which of them a replay shows is the
replay runner's choice (`choose_context`); the predictor is shown exactly those.
"""

from __future__ import annotations

import random

from schemas.records import FAILURE_CONTEXT_SEEDS, SUCCESS_CONTEXT_SEEDS
from vptwin_rt.errors import VPTwinError


def cycle_slots(seeds: list[int], slots: int) -> list[int | None]:
    """Slot j -> seeds[j % len(seeds)]; None (zeros) for every slot when no seeds are given."""
    if not seeds:
        return [None] * slots
    return [seeds[j % len(seeds)] for j in range(slots)]


def conditioning_seeds(available: list[int], is_failure: bool) -> list[int]:
    """The episode's conditioning set, in slot order, restricted to the seeds present on disk."""
    wanted = FAILURE_CONTEXT_SEEDS if is_failure else SUCCESS_CONTEXT_SEEDS
    present = [k for k in wanted if k in set(available)]
    if not present:
        kind = f"{'failure' if is_failure else 'success'} (seeds {wanted[0]}-{wanted[-1]})"
        raise VPTwinError(f"no conditioning rollouts for a {kind} episode: seeds on disk {sorted(available)}")
    return present


def choose_context(available: list[int], k: int | None = None, eval_seed: int = 0,
                   only: list[int] | None = None) -> list[int]:
    """The distinct seeds an ablation shows the model, before cycling.

    `k` draws that many distinct seeds from the available ones with `eval_seed` (None: all of them, in order;
    0: none, i.e. zero context); the draw keeps their order so slot filling stays reproducible. `only`
    restricts the pool to a fixed set (the failed rollouts of a fail-context run, or seeds 0-2 for "10 -> 3"),
    and then `k` takes the k lowest-index seeds of it (Appendix, fail-dest ablation: "the k lowest-index failed
    dests, cycled into all 10 slots"), not a draw.
    """
    pool = [s for s in available if only is None or s in set(only)]
    if only is not None and len(pool) < len(set(only)):
        missing = sorted(set(only) - set(available))
        raise VPTwinError(f"context seeds {missing} were asked for but the request has only {sorted(available)}")
    if k is None:
        return pool
    if k < 0 or k > len(pool):
        raise VPTwinError(f"context k={k} is out of range: {len(pool)} rollout(s) available")
    if only is not None:
        return sorted(pool)[:k]
    picked = set(random.Random(eval_seed).sample(pool, k))
    return [s for s in pool if s in picked]
