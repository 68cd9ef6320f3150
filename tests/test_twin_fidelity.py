"""Every sampled twin parameter reaches the compiled twin: cup wall, drawer dimensions, cloth friction, towel mass.

Each expectation is computed here from the sampled value in the table's unit (mm, g, paper-scale friction), not
read back from the builder, so a parameter that is sampled but not applied (or floored away) fails.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from vptwin_rt.twin import author
from vptwin_rt.twin import randomize as rz
from vptwin_rt.twin import ranges as R
from vptwin_rt.world import objects as O
from vptwin_rt.world.rig import TABLE_TOP_Z
from vptwin_rt.world.sim import build_scene, compile_spec


def compiled(objs: list[O.SceneObject]) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = compile_spec(build_scene(objs))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def twin_model(plan: author.TwinPlan, k: int, tmp_path) -> tuple[rz.SeedSample, mujoco.MjModel]:
    """Seed k of a plan as the bank builds it: authored to USD, converted back, compiled."""
    sample, path, _ = author.author_seed(plan, k, tmp_path)
    return sample, author.simulator_from_stage(path, (32, 32)).model


# ---- cup wall ---------------------------------------------------------------------------------------------------
def test_cup_wall_seeds_differ_in_the_compiled_twin(tmp_path):
    """Two catalog seeds whose only geometric difference is the cup wall compile to different wall geoms:
    the visual wall is the sampled thickness, the contact shell that plus the 2.7 mm pad (3 mm at 0.3 mm)."""
    plan = author.catalog_plan("ep-wall", "grasp_cup", "center", "green")
    by_wall: dict[float, int] = {}
    for k in range(1, 40):
        wall = rz.sample_seed(plan.setting, k, plan.family, plan.nominal, rz.seed_rng(plan.episode_id, plan.setting, k))
        by_wall.setdefault(round(wall.params["cup.wall_mm"], 6), k)
    assert set(by_wall) == {0.3, 1.0, 1.5}  # the appendix's 1.0 mm -1/0/+1 clipped to [0.3, 1.5]
    thick = {}
    for wall_mm, k in by_wall.items():
        sample, m = twin_model(plan, k, tmp_path)
        visual = 2 * m.geom("cup/wall0_visual").size[0] * 1000
        shell = 2 * m.geom("cup/wall0").size[0] * 1000
        assert visual == pytest.approx(wall_mm, abs=1e-6)
        assert shell == pytest.approx(wall_mm + 2.7, abs=1e-6) and shell >= 3.0 - 1e-9
        assert m.geom("cup/wall0_visual").contype == 0 and m.geom("cup/wall0").contype != 0
        assert m.geom("cup/wall0").group[0] == O.COLLISION_GROUP  # hidden from the camera after the USD trip
        thick[wall_mm] = (visual, shell)
    assert len({v for v, _ in thick.values()}) == 3 and len({s for _, s in thick.values()}) == 3


def test_cup_shell_shares_the_visual_outer_face():
    for wall_mm in (0.3, 1.5):
        m, d = compiled([author.apply_params(O.Cup(), {"cup.wall_mm": wall_mm})])
        vis, shell = m.geom("cup/wall3_visual").id, m.geom("cup/wall3").id
        normal = d.geom_xmat[vis].reshape(3, 3)[:, 0]  # box x = the wall's thickness direction
        outer_vis = d.geom_xpos[vis] @ normal + m.geom_size[vis][0]
        outer_shell = d.geom_xpos[shell] @ normal + m.geom_size[shell][0]
        assert outer_shell == pytest.approx(outer_vis, abs=1e-6)  # 7-digit XML numbers
    # mass rides on the shell and base only: the visual walls add none
    assert m.body("cup/body").mass[0] == pytest.approx(O.Cup().mass)


# ---- drawer dimensions ------------------------------------------------------------------------------------------
def drawer_expectations(p: dict[str, float]) -> dict[str, float]:
    """Closed-form drawer geometry (metres) from a VLM sample in the table's units (docs/twin.md)."""
    mm = lambda k: p[f"drawer.{k}_mm"] / 1000  # noqa: E731
    cm = lambda k: p[f"drawer.{k}_cm"] / 100  # noqa: E731
    ow = mm("outer_wall")
    cavity = min(cm("cavity_depth"), cm("height") - 2 * ow)
    return {
        "side wall half-thickness": ow / 2,
        "lid half-thickness": (cm("height") - ow - cavity) / 2,
        "tray outer half-width": cm("width") / 2 - ow - mm("side_gap"),
        "tray underside height": ow + mm("bottom_gap"),
        "tray wall half-height": (cavity - mm("bottom_gap") - mm("lid_well")) / 2,
        "front half-thickness": mm("front") / 2,
        "tray wall half-thickness": mm("tray_wall") / 2,
    }


def drawer_measured(m: mujoco.MjModel, d: mujoco.MjData) -> dict[str, float]:
    return {
        "side wall half-thickness": m.geom("drawer/side_pos_x").size[0],
        "lid half-thickness": m.geom("drawer/lid").size[2],
        "tray outer half-width": m.geom("drawer/tray_floor").size[0],
        "tray underside height": d.body("drawer/tray").xpos[2] - TABLE_TOP_Z,
        "tray wall half-height": m.geom("drawer/tray_side_pos_x").size[2],
        "front half-thickness": m.geom("drawer/tray_front").size[1],
        "tray wall half-thickness": m.geom("drawer/tray_side_pos_x").size[0],
    }


@pytest.mark.parametrize("seed", [1, 5, 9])
def test_vlm_drawer_dimensions_follow_the_sample(seed):
    suggested = {k: row.suggested for k, row in R.VLM_RANGES.items()}
    sample = rz.sample_seed("vlm-authored", seed, "open_close_drawer", suggested,
                            rz.seed_rng("ep-drawer", "vlm-authored", seed))
    for key in ("lid_well_mm", "outer_wall_mm", "side_gap_mm", "bottom_gap_mm", "front_mm"):
        assert f"drawer.{key}" in sample.params
    m, d = compiled([author.apply_params(O.Drawer(), sample.params)])
    want, got = drawer_expectations(sample.params), drawer_measured(m, d)
    for name, value in want.items():
        assert got[name] == pytest.approx(value, abs=1e-7), name


@pytest.mark.parametrize("key, moves", [
    ("lid_well_mm", {"tray wall half-height": -0.5}),
    ("outer_wall_mm", {"side wall half-thickness": 0.5, "lid half-thickness": -0.5, "tray outer half-width": -1.0,
                       "tray underside height": 1.0}),
    ("side_gap_mm", {"tray outer half-width": -1.0}),
    ("bottom_gap_mm", {"tray underside height": 1.0, "tray wall half-height": -0.5}),
    ("front_mm", {"front half-thickness": 0.5}),
])
def test_each_drawer_dimension_moves_its_geometry(key, moves):
    """+1 mm of one sampled dimension (all else at the VLM suggestion) moves exactly the geometry the layout says,
    by the closed-form amount (mm per mm), and nothing else."""
    base = {k: r.suggested for k, r in R.VLM_RANGES.items() if k.startswith("drawer.")}
    bumped = {**base, f"drawer.{key}": base[f"drawer.{key}"] + 1.0}
    before = drawer_measured(*compiled([author.apply_params(O.Drawer(), base)]))
    after = drawer_measured(*compiled([author.apply_params(O.Drawer(), bumped)]))
    for name in before:
        assert (after[name] - before[name]) * 1000 == pytest.approx(moves.get(name, 0.0), abs=1e-6), name


def test_vlm_drawer_dimensions_survive_the_usd_trip(tmp_path):
    """The seed's stage (what the bank simulates) carries the sampled drawer geometry."""
    parse = {"vptwin": {"slots": {"drawer": "center"}, "estimates": {}}}
    plan = author.vlm_plan("ep-usd-drawer", "open_close_drawer", "default", parse)
    sample, m = twin_model(plan, 4, tmp_path)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    want, got = drawer_expectations(sample.params), drawer_measured(m, d)
    for name, value in want.items():
        assert got[name] == pytest.approx(value, abs=1e-6), name


def test_catalog_drawer_still_holds_a_cube_under_its_lid():
    """The catalog geometry keeps the place_cube_drawer clearance: a 5 cm cube on the floor clears the lid."""
    dr = O.Drawer()
    assert dr.floor_top() + O.Cube().edge < dr.outer_wall + dr.cavity() - 0.004
    assert dr.knob_world()[1] == pytest.approx(dr.pos[1] - dr.depth / 2 - dr.knob_length * 0.4)


# ---- cloth friction ---------------------------------------------------------------------------------------------
def test_catalog_cloth_friction_nominal_is_in_the_mild_interval():
    mild = R.PHYSICS_RANGES["cloth.friction"][0]
    assert mild.low <= O.CLOTH_FRICTION_NOMINAL <= mild.high
    table = compile_spec(build_scene([])).geom("table").friction[0]  # the rig's table, read from the model
    # seed 0 of the catalog twin acts with the PhysX average of the nominal against the table
    plan = author.catalog_plan("ep-cloth", "remove_cloth", "center", "white")
    _, objs = plan.seed(0)
    cloth = next(o for o in objs if isinstance(o, O.ClothSheet))
    assert cloth.friction == pytest.approx((O.CLOTH_FRICTION_NOMINAL + table) / 2)
    assert cloth.friction < 1.5  # below the fingers' friction, so the pressing finger still drags the sheet


def test_sampled_cloth_friction_reaches_the_flex(tmp_path):
    plan = author.catalog_plan("ep-cloth", "remove_cloth", "center", "white")
    table = compile_spec(build_scene([])).geom("table").friction[0]
    seen = set()
    for k in (1, 7, 8):  # one mild, two harsh (two-point {0.60, 2.20})
        sample, m = twin_model(plan, k, tmp_path)
        mu = sample.params["cloth.friction"]
        flex = m.flex_friction[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "cloth/flex")][0]
        assert flex == pytest.approx((mu + table) / 2, rel=1e-6)
        seen.add(round(flex, 6))
    assert len(seen) > 1


# ---- towel mass -------------------------------------------------------------------------------------------------
def test_vlm_towel_mass_is_its_own_draw_and_reaches_the_twin(tmp_path):
    parse = {"vptwin": {"slots": {"towel": "center"}, "estimates": {}}}
    plan = author.vlm_plan("ep-towel", "wipe_table", "blue", parse)
    sample, path, _ = author.author_seed(plan, 3, tmp_path)
    sim = author.simulator_from_stage(path, (32, 32))
    p = sample.params
    from_density = p["towel.density_kg_m3"] * p["towel.width_cm"] * p["towel.depth_cm"] * p["towel.height_cm"] * 1e-3
    assert p["towel.mass_g"] != pytest.approx(np.clip(from_density, 1.47, 101.47), abs=0.5)
    towel = next(o for o in sim.objects if isinstance(o, O.TowelPack))
    assert towel.mass == pytest.approx(p["towel.mass_g"] / 1000)
    m = sim.model
    towel_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith("towel/")]
    assert sum(m.body_mass[b] for b in towel_bodies) == pytest.approx(p["towel.mass_g"] / 1000, rel=1e-4)
