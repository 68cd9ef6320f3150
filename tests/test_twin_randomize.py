"""Placement and physics randomization rules over many draws (fixed seeds, statistical checks with scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from vptwin_rt.errors import VPTwinError
from vptwin_rt.twin import randomize as rz
from vptwin_rt.twin import ranges as R

CATALOG_NOMINAL = {"towel.height_cm": 2.0, "cup.wall_mm": 1.0, "cloth.thickness_mm": 1.0}
DRAWS = 600


def draws(setting: str, seed: int, family: str, nominal=CATALOG_NOMINAL, n: int = DRAWS):
    return [rz.sample_seed(setting, seed, family, nominal, rz.seed_rng(f"ep{i}", setting, seed)) for i in range(n)]


def test_seed_zero_is_nominal():
    for setting in rz.SETTINGS:
        s = rz.sample_seed(setting, 0, "pickup_cup_cloth", CATALOG_NOMINAL, np.random.default_rng(0))
        assert s.placement.mm == 0 and s.params == {} and s.placement.offset_m() == (0.0, 0.0)


@pytest.mark.parametrize(("seed", "allowed"), [(1, {1, 2}), (3, {1, 2}), (4, {3, 4}), (6, {3, 4}), (7, {5}), (9, {5})])
def test_catalog_placement_millimetres(seed, allowed):
    samples = draws("measured-catalog", seed, "grasp_cup")
    mms = [s.placement.mm for s in samples]
    assert set(mms) == allowed
    if len(allowed) == 2:  # two-point uniform: a binomial test at 1 %
        k = sum(m == min(allowed) for m in mms)
        assert stats.binomtest(k, len(mms), 0.5).pvalue > 0.01
    axes = [s.placement.axis for s in samples]
    counts = [axes.count(a) for a in R.PLACEMENT_AXES]
    assert stats.chisquare(counts).pvalue > 0.01
    for s in samples:  # one axis only, exact millimetres, the other coordinate untouched
        dx, dy = s.placement.offset_m()
        moved = dx if s.placement.axis[1] == "x" else dy
        still = dy if s.placement.axis[1] == "x" else dx
        assert still == 0.0
        assert round(abs(moved) * 1000, 9) == s.placement.mm
        assert np.sign(moved) == (1 if s.placement.axis[0] == "+" else -1)


def test_vlm_placement_uniform_one_to_five():
    mms = [s.placement.mm for seed in range(1, 10) for s in draws("vlm-authored", seed, "wipe_table", n=120)]
    counts = [mms.count(m) for m in (1, 2, 3, 4, 5)]
    assert sum(counts) == len(mms)
    assert stats.chisquare(counts).pvalue > 0.01


@pytest.mark.parametrize("family", ["wipe_table", "grasp_cup", "pickup_cup_cloth", "place_cube_drawer"])
def test_catalog_physics_follow_severity_table(family):
    objects = R.FAMILY_OBJECTS[family]
    for seed in range(1, 10):
        level = (seed - 1) // 3
        samples = draws("measured-catalog", seed, family, n=300)
        for key, levels in R.PHYSICS_RANGES.items():
            if key.split(".")[0] not in objects:
                assert all(key not in s.params for s in samples)
                continue
            values = np.array([s.params[key] for s in samples])
            r = levels[level]
            if isinstance(r, R.TwoPoint):
                assert set(np.unique(values)) == {r.a, r.b}
                assert stats.binomtest(int((values == r.a).sum()), len(values), 0.5).pvalue > 0.01
            else:
                assert values.min() >= r.low and values.max() <= r.high
                assert stats.kstest(values, stats.uniform(r.low, r.high - r.low).cdf).pvalue > 0.01


def test_catalog_geometry_perturbations():
    heights, walls = [], []
    for seed in range(1, 10):
        for s in draws("measured-catalog", seed, "wipe_table", n=100):
            heights.append(round((s.params["towel.height_cm"] - 2.0) * 10, 6))
        for s in draws("measured-catalog", seed, "grasp_cup", n=100):
            walls.append(round(s.params["cup.wall_mm"], 6))
    # 2.0 cm +-3 mm clipped to [1.7, 2.3] keeps every delta; all six values occur about equally.
    assert set(heights) == {-3, -2, -1, 1, 2, 3}
    assert stats.chisquare([heights.count(d) for d in (-3, -2, -1, 1, 2, 3)]).pvalue > 0.01
    # 1.0 mm -1/0/+1 mm, clipped to [0.3, 1.5] mm: the wall range is narrower than the two-step spread.
    assert set(walls) == {0.3, 1.0, 1.5}
    # Clipping: a 2.2 cm towel can never exceed 2.3; a 0.4 mm cup wall never goes below 0.3.
    tall = draws("measured-catalog", 5, "wipe_table", {**CATALOG_NOMINAL, "towel.height_cm": 2.2}, n=200)
    assert max(s.params["towel.height_cm"] for s in tall) == pytest.approx(2.3)
    thin = draws("measured-catalog", 5, "grasp_cup", {**CATALOG_NOMINAL, "cup.wall_mm": 0.4}, n=200)
    assert min(s.params["cup.wall_mm"] for s in thin) == pytest.approx(0.3)


def test_cloth_thickness_changes_only_on_seeds_3_6_9():
    for seed in range(1, 11):
        samples = draws("measured-catalog", seed, "remove_cloth", n=200)
        has = ["cloth.thickness_mm" in s.params for s in samples]
        if seed % 9 in (0, 3, 6):
            assert all(has)
            offsets = {round(s.params["cloth.thickness_mm"] - 1.0, 6) for s in samples}
            # 1.0 mm - {1,2,3} clips to 0.5; + {1,2,3} gives 2, 3, 4 -> 3.8.
            assert offsets == {-0.5, 1.0, 2.0, 2.8}
        else:
            assert not any(has)


def test_vlm_parameters_uniform_in_authored_interval_around_suggestion():
    suggested = {"cup.height_cm": 9.5, "cup.mass_g": 50.0}  # parser estimates shift c; offsets stay the table's
    samples = [s for seed in range(1, 10) for s in draws("vlm-authored", seed, "grasp_cup", suggested, n=80)]
    for key, row in R.VLM_RANGES.items():
        if not key.startswith("cup."):
            continue
        c = suggested.get(key, row.suggested)
        lo, hi = c - row.minus, c + row.plus
        values = np.array([s.params[key] for s in samples])
        assert values.min() >= lo and values.max() <= hi
        assert stats.kstest(values, stats.uniform(lo, hi - lo).cdf).pvalue > 0.01
    assert not any(k.startswith("towel.") for s in samples for k in s.params)


def test_vlm_towel_mass_is_sampled_uniformly_from_its_own_row():
    """The appendix samples every authored parameter uniformly from its interval, the towel-mass row included:
    the mass draw is not replaced by density x volume (that product is not uniform and rarely equals the draw)."""
    samples = draws("vlm-authored", 2, "wipe_table", {}, n=300)
    row = R.VLM_RANGES["towel.mass_g"]
    mass = np.array([s.params["towel.mass_g"] for s in samples])
    assert mass.min() >= row.low and mass.max() <= row.high
    assert stats.kstest(mass, stats.uniform(row.low, row.high - row.low).cdf).pvalue > 0.01
    product = np.array([s.params["towel.density_kg_m3"] * s.params["towel.width_cm"] * s.params["towel.depth_cm"]
                        * s.params["towel.height_cm"] * 1e-3 for s in samples])
    assert np.mean(np.abs(mass - np.clip(product, row.low, row.high)) < 0.01) < 0.05
    assert 90 * 16 * 16 * 1.8 * 1e-3 == pytest.approx(row.suggested, abs=0.01)  # the suggested rows agree


def test_severity_and_errors():
    assert [rz.severity_of(k) for k in range(11)] == [None] + ["mild"] * 3 + ["mid"] * 3 + ["harsh"] * 3 + ["mild"]
    with pytest.raises(VPTwinError, match="setting"):
        rz.sample_seed("isaac", 1, "grasp_cup", {}, np.random.default_rng(0))
    with pytest.raises(VPTwinError, match="family"):
        rz.sample_seed("vlm-authored", 1, "juggle", {}, np.random.default_rng(0))


def test_seed_rng_is_deterministic_and_distinct():
    a = rz.sample_seed("measured-catalog", 4, "grasp_cup", CATALOG_NOMINAL, rz.seed_rng("e", "measured-catalog", 4))
    b = rz.sample_seed("measured-catalog", 4, "grasp_cup", CATALOG_NOMINAL, rz.seed_rng("e", "measured-catalog", 4))
    c = rz.sample_seed("measured-catalog", 5, "grasp_cup", CATALOG_NOMINAL, rz.seed_rng("e", "measured-catalog", 5))
    assert a == b and a.record() == b.record() and a.params != c.params
