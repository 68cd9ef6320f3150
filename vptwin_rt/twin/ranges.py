"""The paper's randomization tables as data (Appendix "Physics randomization").

Every number of Table `tab:physics_ranges` (measured-catalog severities), Table `tab:vlm_ranges` (VLM-suggested
values with their authored offsets) and the placement / geometric perturbation rules is spelled here and only here.
Units are the paper's (g, cm, mm, N, kg/m^3); `randomize.py` converts to SI when it builds a sample.
"""

from __future__ import annotations

from dataclasses import dataclass

SEVERITIES = ("mild", "mid", "harsh")


@dataclass(frozen=True)
class Interval:
    """Uniform on [low, high]."""

    low: float
    high: float


@dataclass(frozen=True)
class TwoPoint:
    """A braced table entry: one of two values with equal probability."""

    a: float
    b: float


Range = Interval | TwoPoint

# Table tab:physics_ranges: parameter -> (mild, mid, harsh). Keys are "<object>.<quantity>_<unit>".
PHYSICS_RANGES: dict[str, tuple[Range, Range, Range]] = {
    "towel.mass_g": (Interval(30, 50), Interval(22, 65), TwoPoint(20, 80)),
    "towel.friction": (Interval(0.8, 1.2), Interval(0.55, 1.4), TwoPoint(0.40, 1.60)),
    "cup.mass_g": (Interval(25, 48), Interval(15, 55), TwoPoint(10, 60)),
    "cup.friction": (Interval(0.9, 1.5), Interval(0.6, 1.8), TwoPoint(0.40, 2.00)),
    "cloth.mass_g": (Interval(3, 6), Interval(2.5, 8), TwoPoint(2, 10)),
    "cloth.friction": (Interval(1.4, 2.0), Interval(1.0, 2.1), TwoPoint(0.60, 2.20)),
    "drawer.static_effort_n": (Interval(1.2, 3.0), Interval(0.7, 5.0), TwoPoint(0.40, 8.0)),
    "cube.mass_g": (Interval(40, 70), Interval(30, 90), TwoPoint(25, 120)),
    "cube.friction": (Interval(1.2, 1.8), Interval(0.8, 2.0), TwoPoint(0.60, 2.20)),
}

# Geometric perturbations of the measured catalog (same rule at every severity).
TOWEL_HEIGHT_DELTAS_MM = (-3, -2, -1, 1, 2, 3)
TOWEL_HEIGHT_CLIP_CM = (1.7, 2.3)
CUP_WALL_DELTAS_MM = (-1, 0, 1)
CUP_WALL_CLIP_MM = (0.3, 1.5)
CLOTH_THICKNESS_SEED_RESIDUES = (0, 3, 6)  # seed mod 9 in this set -> thickness changes
CLOTH_THICKNESS_OFFSETS_MM = (1, 2, 3)  # with a random sign
CLOTH_THICKNESS_CLIP_MM = (0.5, 3.8)

# Placement perturbation: one axis of {+x,-x,+y,-y}, integer millimetres.
PLACEMENT_AXES = ("+x", "-x", "+y", "-y")
CATALOG_PLACEMENT_MM: dict[str, tuple[int, ...]] = {"mild": (1, 2), "mid": (3, 4), "harsh": (5,)}
VLM_PLACEMENT_MM = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class VLMRange:
    """One row of tab:vlm_ranges: the suggested value c and the authored offsets; samples are U[c - minus, c + plus]."""

    suggested: float
    low: float
    high: float

    @property
    def minus(self) -> float:
        return self.suggested - self.low

    @property
    def plus(self) -> float:
        return self.high - self.suggested


# Table tab:vlm_ranges. Keys follow the PHYSICS_RANGES naming.
VLM_RANGES: dict[str, VLMRange] = {
    "towel.width_cm": VLMRange(16, 14, 18.5),
    "towel.depth_cm": VLMRange(16, 14, 19),
    "towel.height_cm": VLMRange(1.8, 1.2, 2.6),
    "towel.density_kg_m3": VLMRange(90, 10, 210),
    "towel.mass_g": VLMRange(41.47, 1.47, 101.47),
    "towel.friction": VLMRange(1.05, 0.65, 1.25),
    "cloth.width_cm": VLMRange(52.8, 46.8, 62.8),
    "cloth.depth_cm": VLMRange(50.4, 44.4, 58.4),
    "cloth.thickness_mm": VLMRange(0.80, 0.45, 1.05),
    "cloth.areal_density_kg_m2": VLMRange(0.01509, 0.01509, 0.12),
    "cloth.friction": VLMRange(1.85, 0.35, 2.05),
    "cup.height_cm": VLMRange(10, 8.8, 11.5),
    "cup.bottom_radius_cm": VLMRange(2.5, 2.2, 2.9),
    "cup.top_radius_cm": VLMRange(3.48, 3.18, 3.88),
    "cup.wall_mm": VLMRange(0.50, 0.30, 1.30),
    "cup.base_mm": VLMRange(1.0, 0.50, 2.50),
    "cup.mass_g": VLMRange(45, 30, 70),
    "cup.friction": VLMRange(1.2, 0.40, 1.40),
    "drawer.width_cm": VLMRange(20, 18, 22.5),
    "drawer.depth_cm": VLMRange(20, 17.5, 23),
    "drawer.height_cm": VLMRange(7.3, 6.1, 8.8),
    "drawer.cavity_depth_cm": VLMRange(6.0, 5.0, 7.2),
    "drawer.lid_well_mm": VLMRange(8, 6, 11),
    "drawer.outer_wall_mm": VLMRange(3, 2, 4),
    "drawer.tray_wall_mm": VLMRange(4, 3, 5),
    "drawer.side_gap_mm": VLMRange(1.0, 0.7, 1.5),
    "drawer.bottom_gap_mm": VLMRange(1.0, 0.7, 1.5),
    "drawer.front_mm": VLMRange(8, 6, 10),
    "drawer.handle_radius_cm": VLMRange(1.4, 1.1, 1.7),
    "drawer.travel_cm": VLMRange(15.5, 13, 18),
    "drawer.static_effort_n": VLMRange(2.0, 1.0, 3.5),
    "drawer.dynamic_effort_n": VLMRange(1.0, 0.55, 2.0),
    "drawer.mass_g": VLMRange(400, 200, 700),
    "drawer.friction": VLMRange(0.85, 0.45, 1.05),
    "cube.edge_cm": VLMRange(5.0, 4.4, 5.8),
    "cube.mass_g": VLMRange(75, 30, 130),
    "cube.friction": VLMRange(1.6, 0.45, 1.80),
}

# Which catalog objects a family's twin holds (Table tab:task_placements).
FAMILY_OBJECTS: dict[str, tuple[str, ...]] = {
    "wipe_table": ("towel",),
    "grasp_cup": ("cup",),
    "pickup_cup_cloth": ("cup", "cloth"),
    "remove_cloth": ("cup", "cloth"),
    "open_close_drawer": ("drawer",),
    "place_cube_drawer": ("drawer", "cube"),
}
