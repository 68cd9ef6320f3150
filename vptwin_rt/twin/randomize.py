"""Per-seed randomization of a twin: placement perturbation and physics/geometry parameters.

Seed 0 is the nominal twin (no perturbation, nominal parameters). Seeds 1..9 (and 10 for failure conditioning)
follow Appendix "Physics randomization":

* placement: one axis of {+x,-x,+y,-y}, integer millimetres — measured-catalog seeds 1-3 {1,2}, 4-6 {3,4},
  7-9 {5}; VLM-authored {1..5};
* measured-catalog physics: Table tab:physics_ranges by severity (mild 1-3, mid 4-6, harsh 7-9), intervals uniform,
  braced entries two-point; towel height, cup wall and cloth thickness perturbed by the appendix's rules;
* VLM-authored physics: every authored parameter uniform in [c - minus, c + plus] (Table tab:vlm_ranges).

Parameters are returned in the tables' units under the tables' keys so a seed's record reads like the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas import records
from vptwin_rt.errors import VPTwinError
from vptwin_rt.twin import ranges as R

SETTINGS = records.SETTINGS  # the one list (schemas/records.py)


@dataclass(frozen=True)
class Placement:
    """A placement perturbation: `mm` integer millimetres along `axis` (one of +x,-x,+y,-y); z untouched."""

    axis: str = "+x"
    mm: int = 0

    def offset_m(self) -> tuple[float, float]:
        sign = 1.0 if self.axis[0] == "+" else -1.0
        d = sign * self.mm / 1000.0
        return (d, 0.0) if self.axis[1] == "x" else (0.0, d)


@dataclass(frozen=True)
class SeedSample:
    """What seed `seed` changes relative to the nominal twin."""

    seed: int
    setting: str
    severity: str | None
    placement: Placement
    params: dict[str, float] = field(default_factory=dict)

    def record(self) -> dict[str, str]:
        """Flat string record for the seed channel's params message."""
        out = {
            "seed": str(self.seed),
            "setting": self.setting,
            "severity": self.severity or "nominal",
            "placement.axis": self.placement.axis,
            "placement.mm": str(self.placement.mm),
        }
        out.update({k: f"{v:.6g}" for k, v in sorted(self.params.items())})
        return out


def severity_of(seed: int) -> str | None:
    """Measured-catalog severity of a seed: None for the nominal seed 0; seeds beyond 9 cycle mild/mid/harsh."""
    if seed < 0:
        raise VPTwinError(f"seed must be >= 0, got {seed}")
    if seed == 0:
        return None
    return R.SEVERITIES[((seed - 1) % 9) // 3]


def sample_placement(setting: str, seed: int, rng: np.random.Generator) -> Placement:
    if seed == 0:
        return Placement("+x", 0)
    axis = R.PLACEMENT_AXES[int(rng.integers(len(R.PLACEMENT_AXES)))]
    choices = R.VLM_PLACEMENT_MM if setting == "vlm-authored" else R.CATALOG_PLACEMENT_MM[severity_of(seed)]
    return Placement(axis, int(choices[int(rng.integers(len(choices)))]))


def draw(r: R.Range, rng: np.random.Generator) -> float:
    if isinstance(r, R.TwoPoint):
        return r.a if rng.random() < 0.5 else r.b
    return float(rng.uniform(r.low, r.high))


def _catalog_params(
    seed: int, objects: tuple[str, ...], nominal: dict[str, float], rng: np.random.Generator
) -> dict[str, float]:
    level = R.SEVERITIES.index(severity_of(seed))
    params = {
        key: draw(levels[level], rng)
        for key, levels in R.PHYSICS_RANGES.items()
        if key.split(".")[0] in objects
    }
    if "towel" in objects:
        delta_cm = R.TOWEL_HEIGHT_DELTAS_MM[int(rng.integers(len(R.TOWEL_HEIGHT_DELTAS_MM)))] / 10.0
        params["towel.height_cm"] = float(np.clip(nominal["towel.height_cm"] + delta_cm, *R.TOWEL_HEIGHT_CLIP_CM))
    if "cup" in objects:
        delta = R.CUP_WALL_DELTAS_MM[int(rng.integers(len(R.CUP_WALL_DELTAS_MM)))]
        params["cup.wall_mm"] = float(np.clip(nominal["cup.wall_mm"] + delta, *R.CUP_WALL_CLIP_MM))
    if "cloth" in objects and seed % 9 in R.CLOTH_THICKNESS_SEED_RESIDUES:
        offset = R.CLOTH_THICKNESS_OFFSETS_MM[int(rng.integers(len(R.CLOTH_THICKNESS_OFFSETS_MM)))]
        sign = 1 if rng.random() < 0.5 else -1
        params["cloth.thickness_mm"] = float(
            np.clip(nominal["cloth.thickness_mm"] + sign * offset, *R.CLOTH_THICKNESS_CLIP_MM)
        )
    return params


def vlm_intervals(objects: tuple[str, ...], suggested: dict[str, float]) -> dict[str, tuple[float, float]]:
    """The authored sampling interval of each parameter: [c - minus, c + plus] around the parsed suggestion c."""
    out = {}
    for key, row in R.VLM_RANGES.items():
        if key.split(".")[0] in objects:
            c = suggested.get(key, row.suggested)
            out[key] = (c - row.minus, c + row.plus)
    return out


def _vlm_params(
    objects: tuple[str, ...], suggested: dict[str, float], rng: np.random.Generator
) -> dict[str, float]:
    params = {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in vlm_intervals(objects, suggested).items()}
    # "Each parameter is sampled uniformly from its authored interval": the towel's mass row is its own draw, and
    # it governs (as UsdPhysics MassAPI mass takes precedence over density); the density draw is recorded only.
    # The table has a cloth areal density but no cloth mass row: cloth mass = areal density x sampled area.
    if "cloth" in objects:
        area = params["cloth.width_cm"] * params["cloth.depth_cm"] * 1e-4
        params["cloth.mass_g"] = params["cloth.areal_density_kg_m2"] * area * 1000.0
    return params


def sample_seed(
    setting: str,
    seed: int,
    family: str,
    nominal: dict[str, float],
    rng: np.random.Generator,
) -> SeedSample:
    """Sample seed `seed` of `family`'s twin. `nominal` holds the twin's nominal values under the tables' keys
    (catalog geometry, or the scene parser's suggestions for the VLM-authored setting)."""
    if setting not in SETTINGS:
        raise VPTwinError(f"unknown setting {setting!r}; expected one of {', '.join(SETTINGS)}")
    if family not in R.FAMILY_OBJECTS:
        raise VPTwinError(f"unknown task family {family!r}")
    objects = R.FAMILY_OBJECTS[family]
    placement = sample_placement(setting, seed, rng)
    if seed == 0:
        return SeedSample(0, setting, None, placement, {})
    if setting == "measured-catalog":
        return SeedSample(seed, setting, severity_of(seed), placement, _catalog_params(seed, objects, nominal, rng))
    return SeedSample(seed, setting, None, placement, _vlm_params(objects, nominal, rng))


def seed_rng(episode_id: str, setting: str, seed: int, salt: int = 0) -> np.random.Generator:
    """Deterministic generator per (episode, setting, seed): re-running a bank reproduces it exactly."""
    import hashlib

    digest = hashlib.sha256(f"{episode_id}|{setting}|{seed}|{salt}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))
