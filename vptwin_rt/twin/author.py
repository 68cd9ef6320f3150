"""Twin authoring for one episode: which objects, with which parameters, in which USD, built into a `Simulator`.

* measured-catalog: the catalog layout of the episode's family / variant at its logged placement slot (the paper's
  human-checked geometry), nominal masses and frictions; seeds 1-9 override parameters from Table
  tab:physics_ranges and perturb towel height / cup wall / cloth thickness.
* vlm-authored: the scene parser's objects, slot and dimension estimates; the nominal values are its suggestions
  (Table tab:vlm_ranges' suggested column where it has no estimate) and seeds sample [c - minus, c + plus].

Every seed is authored to its own UsdPhysics stage (the seed's placement shift and parameters baked in) and the
simulator is built from that stage by `usd.add_stage_to_spec`, so a rollout is reproducible from its USD alone.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import file_sha256
from vptwin_rt.twin import randomize as rz
from vptwin_rt.twin import ranges as R
from vptwin_rt.twin import usd
from vptwin_rt.world import objects as O
from vptwin_rt.world import rig
from vptwin_rt.world.families import get_family, make_layout
from vptwin_rt.world.sim import CONTROL_HZ, Simulator, compile_spec

# The paper's catalog cloth is 1.0 mm thick; the catalog twin collides with a thicker sheet (world/objects.py:
# thinner vertex radii tunnel through cup walls), so a sampled thickness applies as an offset from 1.0 mm.
CLOTH_PAPER_THICKNESS_MM = 1.0
# The catalog cloth's nominal friction is O.CLOTH_FRICTION_NOMINAL on the tables' (PhysX material) scale; a
# table value mu applies as MuJoCo friction O.cloth_contact_friction(mu) = (mu + table friction) / 2.
# The VLM table has a dynamic effort (N) but MuJoCo's joint has viscous damping: scale the catalog damping by
# dynamic effort / suggested dynamic effort.
VLM_DYNAMIC_EFFORT_REF_N = R.VLM_RANGES["drawer.dynamic_effort_n"].suggested


def catalog_nominal(objects: list[O.SceneObject]) -> dict[str, float]:
    """The measured-catalog nominal values the geometric perturbations start from (tables' keys and units)."""
    out: dict[str, float] = {}
    for obj in objects:
        if isinstance(obj, O.TowelPack):
            out["towel.height_cm"] = obj.size[2] * 100
        elif isinstance(obj, O.Cup):
            out["cup.wall_mm"] = obj.wall_thickness * 1000
        elif isinstance(obj, O.ClothSheet):
            out["cloth.thickness_mm"] = CLOTH_PAPER_THICKNESS_MM
    return out


def apply_params(obj: O.SceneObject, params: dict[str, float], base: O.SceneObject | None = None) -> O.SceneObject:
    """`obj` with the table-keyed parameters of its kind applied (SI conversion here); `base` is the catalog
    object offsets are measured from (cloth thickness, drawer damping). A cloth friction from the tables is a
    PhysX material value and applies through `objects.cloth_contact_friction`."""
    base = base or obj
    p = {k.split(".", 1)[1]: v for k, v in params.items() if k.split(".", 1)[0] == usd.kind_of(obj)}
    ch: dict = {}
    if isinstance(obj, O.Cup):
        ch = {"mass": p.get("mass_g", obj.mass * 1000) / 1000, "friction": p.get("friction", obj.friction),
              "wall_thickness": p.get("wall_mm", obj.wall_thickness * 1000) / 1000,
              "height": p.get("height_cm", obj.height * 100) / 100,
              "bottom_radius": p.get("bottom_radius_cm", obj.bottom_radius * 100) / 100,
              "top_radius": p.get("top_radius_cm", obj.top_radius * 100) / 100,
              "base_thickness": p.get("base_mm", obj.base_thickness * 1000) / 1000}
    elif isinstance(obj, O.Cube):
        ch = {"mass": p.get("mass_g", obj.mass * 1000) / 1000, "friction": p.get("friction", obj.friction),
              "edge": p.get("edge_cm", obj.edge * 100) / 100}
    elif isinstance(obj, O.Drawer):
        ch = {"static_effort": p.get("static_effort_n", obj.static_effort),
              "width": p.get("width_cm", obj.width * 100) / 100, "depth": p.get("depth_cm", obj.depth * 100) / 100,
              "height": p.get("height_cm", obj.height * 100) / 100,
              "cavity_depth": p.get("cavity_depth_cm", obj.cavity_depth * 100) / 100,
              "travel": p.get("travel_cm", obj.travel * 100) / 100,
              "tray_mass": p.get("mass_g", obj.tray_mass * 1000) / 1000, "friction": p.get("friction", obj.friction),
              "wall": p.get("tray_wall_mm", obj.wall * 1000) / 1000,
              "outer_wall": p.get("outer_wall_mm", obj.outer_wall * 1000) / 1000,
              "lid_well": p.get("lid_well_mm", obj.lid_well * 1000) / 1000,
              "side_gap": p.get("side_gap_mm", obj.side_gap * 1000) / 1000,
              "bottom_gap": p.get("bottom_gap_mm", obj.bottom_gap * 1000) / 1000,
              "front": p.get("front_mm", obj.front * 1000) / 1000,
              "knob_radius": p.get("handle_radius_cm", obj.knob_radius * 100) / 100}
        if "dynamic_effort_n" in p:
            ch["damping"] = base.damping * p["dynamic_effort_n"] / VLM_DYNAMIC_EFFORT_REF_N
    elif isinstance(obj, O.TowelPack):
        ch = {"mass": p.get("mass_g", obj.mass * 1000) / 1000, "friction": p.get("friction", obj.friction),
              "size": (p.get("width_cm", obj.size[0] * 100) / 100, p.get("depth_cm", obj.size[1] * 100) / 100,
                       p.get("height_cm", obj.size[2] * 100) / 100)}
    elif isinstance(obj, O.ClothSheet):
        ch = {"mass": p.get("mass_g", obj.mass * 1000) / 1000,
              "size": (p.get("width_cm", obj.size[0] * 100) / 100, p.get("depth_cm", obj.size[1] * 100) / 100)}
        if "friction" in p:  # the tables' cloth friction is a PhysX material value: it acts as the PhysX average
            ch["friction"] = O.cloth_contact_friction(p["friction"])
        if "thickness_mm" in p:
            ch["thickness"] = base.thickness + (p["thickness_mm"] - CLOTH_PAPER_THICKNESS_MM) / 1000
    return dataclasses.replace(obj, **ch)


@dataclasses.dataclass
class TwinPlan:
    """The nominal twin of one episode in one setting, plus what its seeds randomize around."""

    episode_id: str
    family: str
    setting: str
    objects: list[O.SceneObject]  # nominal (seed 0) objects
    nominal: dict[str, float]  # randomizer nominal values (tables' keys)
    parse: dict | None = None  # scene_parse.json document (vlm-authored)

    def seed(self, k: int) -> tuple[rz.SeedSample, list[O.SceneObject]]:
        rng = rz.seed_rng(self.episode_id, self.setting, k)
        sample = rz.sample_seed(self.setting, k, self.family, self.nominal, rng)
        dx, dy = sample.placement.offset_m()
        objs = []
        for obj in self.objects:
            moved = apply_params(obj, sample.params, base=obj)
            if not isinstance(obj, O.Drawer):  # the drawer is fixed to the table (Table tab:task_placements)
                moved = dataclasses.replace(moved, pos=(obj.pos[0] + dx, obj.pos[1] + dy))
            objs.append(moved)
        return sample, objs


def catalog_plan(episode_id: str, family: str, placement: str, variant: str) -> TwinPlan:
    layout = make_layout(family, placement or _default_placement(family), variant or None)
    return TwinPlan(episode_id, family, "measured-catalog", layout.objects, catalog_nominal(layout.objects))


def vlm_plan(episode_id: str, family: str, variant: str, parse: dict) -> TwinPlan:
    """Nominal VLM twin: the parser's slot, its estimates over the VLM table's suggested values."""
    ext = parse.get("vptwin", {})
    slots = ext.get("slots", {})
    placement = next(iter(slots.values()), "") if slots else ""
    if not placement:
        raise VPTwinError(f"{episode_id}: the scene parse assigns no marker slot to any object")
    layout = make_layout(family, placement if family not in ("open_close_drawer",) else "center", variant or None)
    suggested = {k: row.suggested for k, row in R.VLM_RANGES.items()}
    suggested.update({k: float(v) for k, v in ext.get("estimates", {}).items() if k in R.VLM_RANGES})
    objects = [apply_params(o, suggested) for o in layout.objects]
    if family == "place_cube_drawer":  # the cube's slot is the non-centre one the parser found
        cube_slot = slots.get("cube") or placement
        objects = [dataclasses.replace(o, pos=rig.MARKERS[cube_slot]) if isinstance(o, O.Cube) else o
                   for o in objects]
    return TwinPlan(episode_id, family, "vlm-authored", objects, suggested, parse)


def _default_placement(family: str) -> str:
    return get_family(family).placements[0]


def author_seed(plan: TwinPlan, k: int, out_dir: Path) -> tuple[rz.SeedSample, Path, str]:
    """Author seed k's stage to a content-addressed file `<out_dir>/<sha256>.usda`; returns (sample, path, sha)."""
    sample, objs = plan.seed(k)
    tmp = out_dir / f".{plan.episode_id}.{plan.setting}.{k}.usda"
    usd.author_stage(objs, tmp, {"episode": plan.episode_id, "setting": plan.setting, "seed": str(k),
                                 **{f"param.{key}": f"{v:.6g}" for key, v in sample.params.items()}})
    sha = file_sha256(tmp)
    final = out_dir / f"{sha}.usda"
    tmp.replace(final)
    return sample, final, sha


def simulator_from_stage(stage_path: Path, size: tuple[int, int]) -> Simulator:
    """Rig (default Look, fixed table / camera / lights / robot) plus the stage's objects, ready to reset."""
    import mujoco

    spec = mujoco.MjSpec()
    rig.build_rig(spec, rig.Look())
    objs = usd.add_stage_to_spec(stage_path, spec)
    cloth = any(isinstance(o, O.ClothSheet) for o in objs)
    deformable = any(O.is_deformable(o) for o in objs)
    rig.configure_options(spec, substeps=17 if cloth else 34, control_hz=CONTROL_HZ)  # as Simulator.from_objects
    settle = 0.8 if cloth else (0.3 if deformable else 0.1)
    return Simulator(compile_spec(spec), objs, size, settle_s=settle)


def replay(sim: Simulator, actions: np.ndarray, q0: np.ndarray | None = None):
    """Run recorded actions; yields (frame_index, rgb, names, positions, quats) for frame 0..N-1.

    Frame i is rendered before action i is applied, as the recorder pairs frame i with action i."""
    sim.reset(q0)
    for i, action in enumerate(actions):
        names, pos, quat = sim.object_poses()
        yield i, sim.render(), names, pos, quat
        sim.step(action)
