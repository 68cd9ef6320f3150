"""The six task families: their variants, placements (marker slots), object layouts and episode splits.

Placements and objects follow the paper's Table `tab:task_placements`; split proportions follow Table
`tab:episode_splits` (measured-catalog columns), with episodes shuffled within each (variant, placement) group
using seed 42, as the paper does.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from schemas import records
from vptwin_rt.errors import VPTwinError
from vptwin_rt.world import objects as ob
from vptwin_rt.world.rig import MARKERS

FIVE = ("center", "left", "right", "far", "near")
THREE = ("left", "center", "right")


@dataclass(frozen=True)
class Family:
    name: str
    placements: tuple[str, ...]
    variants: tuple[str, ...]
    split_counts: tuple[int, int, int]  # train / val / test in the paper's measured-catalog set
    description: str


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            "wipe_table",
            FIVE,
            ("blue",),
            (86, 10, 10),
            "Press the folded blue towel against the table, wipe short strokes, leave it in place.",
        ),
        Family(
            "grasp_cup",
            FIVE,
            ("green", "blue", "green-relocate", "blue-relocate"),
            (103, 13, 13),
            "Grasp the standing cup, lift it >= 5 cm, set it down upright near its start (or at the relocation spot).",
        ),
        Family(
            "pickup_cup_cloth",
            THREE,
            ("white",),
            (85, 10, 10),
            "Lift the cloth-covered cup away with the cloth, leaving nothing on the table.",
        ),
        Family(
            "remove_cloth",
            THREE,
            ("white",),
            (35, 5, 5),
            "Pull the cloth off the covered cup, leaving the cup standing.",
        ),
        Family(
            "open_close_drawer",
            ("center",),
            ("default",),
            (84, 10, 10),
            "Pull the closed drawer open >= 8 cm, then push it closed.",
        ),
        Family(
            "place_cube_drawer",
            ("left", "right"),
            ("red", "blue"),
            (47, 6, 6),
            "Open the drawer, put the cube from the left/right marker inside, close the drawer.",
        ),
    )
}
if tuple(FAMILIES) != records.FAMILIES:  # the one list is schemas/records.py; this table must follow it
    raise ImportError(f"world families {tuple(FAMILIES)} differ from schemas.records.FAMILIES {records.FAMILIES}")
SPLIT_SEED = 42
RELOCATION_DISTANCE = 0.08


def get_family(name: str) -> Family:
    if name not in FAMILIES:
        raise VPTwinError(f"unknown task family {name!r}; expected one of: {', '.join(FAMILIES)}")
    return FAMILIES[name]


def parse_families(spec: str) -> list[str]:
    """'all', one family, or a comma list -> family names (validated)."""
    if spec.strip() == "all":
        return list(FAMILIES)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for n in names:
        get_family(n)
    if not names:
        raise VPTwinError("no task family given")
    return names


def relocation_target(start_xy: np.ndarray) -> np.ndarray:
    """Where the relocate variants set the cup down: 8 cm toward the table centre (or +x from the centre)."""
    start_xy = np.asarray(start_xy, float)[:2]
    r = np.linalg.norm(start_xy)
    direction = -start_xy / r if r > 0.05 else np.array([1.0, 0.0])
    return start_xy + RELOCATION_DISTANCE * direction


@dataclass
class Layout:
    """What goes where for one episode: the nominal catalog objects at their marker slots."""

    family: str
    placement: str
    variant: str
    objects: list[ob.SceneObject] = field(default_factory=list)

    def object(self, name: str) -> ob.SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)


def make_layout(family: str, placement: str, variant: str | None = None) -> Layout:
    """The catalog layout of a family at a placement (and variant; default: the family's first)."""
    fam = get_family(family)
    variant = variant or fam.variants[0]
    if placement not in fam.placements:
        raise VPTwinError(
            f"{family}: placement {placement!r} is not listed; expected one of {', '.join(fam.placements)}"
        )
    if variant not in fam.variants:
        raise VPTwinError(f"{family}: variant {variant!r} is not listed; expected one of {', '.join(fam.variants)}")
    xy = MARKERS[placement]
    if family == "wipe_table":
        objs: list[ob.SceneObject] = [ob.TowelPack(pos=xy)]
    elif family == "grasp_cup":
        objs = [ob.Cup(pos=xy, rgba=ob.COLORS[variant.split("-")[0]])]
    elif family in ("pickup_cup_cloth", "remove_cloth"):
        objs = [ob.Cup(pos=xy, rgba=ob.COLORS["green"]), ob.ClothSheet(pos=xy)]
    elif family == "open_close_drawer":
        objs = [ob.Drawer(pos=MARKERS["center"])]
    else:  # place_cube_drawer
        objs = [ob.Drawer(pos=MARKERS["center"]), ob.Cube(pos=xy, rgba=ob.COLORS[variant])]
    return Layout(family, placement, variant, objs)


def episode_schedule(
    family: str, episodes: int, placement: str | None = None, variant: str | None = None
) -> list[tuple[str, str]]:
    """(placement, variant) for each of `episodes` attempts, cycling through every combination in order."""
    fam = get_family(family)
    placements = [placement] if placement else list(fam.placements)
    variants = [variant] if variant else list(fam.variants)
    for p in placements:
        if p not in fam.placements:
            raise VPTwinError(f"{family}: placement {p!r} is not listed; expected one of {', '.join(fam.placements)}")
    combos = [(p, v) for v in variants for p in placements]
    return [combos[i % len(combos)] for i in range(episodes)]


def assign_splits(family: str, keys: list[tuple[str, str]]) -> list[str]:
    """Split ('train' / 'val' / 'test') for each (placement, variant) episode key, drawn per variant.

    Within each variant, episodes are shuffled with seed 42 and the first round(n * val share) go to val,
    the next round(n * test share) to test, the rest to train (shares from the family's paper counts, Table
    tab:episode_splits), so every variant is represented in every split once it has enough episodes.
    """
    train, val, test = get_family(family).split_counts
    total = train + val + test
    groups: dict[str, list[int]] = defaultdict(list)
    for i, (_, variant) in enumerate(keys):
        groups[variant].append(i)
    splits = ["train"] * len(keys)
    for variant in sorted(groups):
        idx = groups[variant]
        rng = np.random.default_rng([SPLIT_SEED, sum(map(ord, variant))])
        order = [idx[j] for j in rng.permutation(len(idx))]
        n_val = int(round(len(idx) * val / total))
        n_test = int(round(len(idx) * test / total))
        for j in order[:n_val]:
            splits[j] = "val"
        for j in order[n_val : n_val + n_test]:
            splits[j] = "test"
    return splits
