"""USD round trip: author a UsdPhysics stage, reopen it with pxr, convert it to MuJoCo, simulate."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pxr import Usd, UsdPhysics  # noqa: E402

from vptwin_rt.files import file_sha256
from vptwin_rt.twin import author as A  # noqa: E402
from vptwin_rt.twin import usd  # noqa: E402
from vptwin_rt.world import objects as O  # noqa: E402
from vptwin_rt.world import rig, sim  # noqa: E402

RIGID = [O.Cup(pos=(0.2, 0.0), yaw=0.3, mass=0.045), O.Drawer(static_effort=2.5), O.Cube(pos=(-0.2, 0.0))]


def converted(objects, tmp_path, offset=(0.0, 0.0)):
    path = usd.author_stage(objects, tmp_path / "twin.usda")
    spec = mujoco.MjSpec()
    rig.build_rig(spec)
    objs = usd.add_stage_to_spec(path, spec, offset)
    return path, sim.compile_spec(spec), objs


def test_stage_is_plain_usdphysics(tmp_path):
    path = usd.author_stage(RIGID, tmp_path / "twin.usda")
    stage = Usd.Stage.Open(str(path))
    rigid = [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.RigidBodyAPI)]
    joints = [p for p in stage.Traverse() if p.IsA(UsdPhysics.PrismaticJoint)]
    colliders = [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.CollisionAPI)]
    assert sorted(p.GetName() for p in rigid) == ["cube__body", "cup__body", "drawer__tray"]
    assert len(joints) == 1 and len(colliders) > 20
    j = UsdPhysics.PrismaticJoint(joints[0])
    assert j.GetLowerLimitAttr().Get() == 0.0 and j.GetUpperLimitAttr().Get() == pytest.approx(0.15)
    assert joints[0].GetAttribute("physxJoint:jointFriction").Get() == pytest.approx(2.5)
    cup = stage.GetPrimAtPath("/World/Objects/cup/cup__body")
    assert UsdPhysics.MassAPI(cup).GetMassAttr().Get() == pytest.approx(0.045)


def test_round_trip_matches_direct_build(tmp_path):
    _, m, objs = converted(RIGID, tmp_path)
    ref = sim.compile_spec(sim.build_scene(RIGID))
    assert [type(o) for o in objs] == [type(o) for o in RIGID]
    dm, dr = mujoco.MjData(m), mujoco.MjData(ref)
    mujoco.mj_forward(m, dm)
    mujoco.mj_forward(ref, dr)
    for body in ("cup/body", "cube/body", "drawer/tray"):
        assert m.body(body).mass[0] == pytest.approx(ref.body(body).mass[0], rel=1e-6)
        np.testing.assert_allclose(m.body(body).inertia, ref.body(body).inertia, rtol=1e-5)
        np.testing.assert_allclose(dm.body(body).xpos, dr.body(body).xpos, atol=1e-6)
        np.testing.assert_allclose(dm.body(body).xquat, dr.body(body).xquat, atol=1e-6)
    j, jr = m.joint("drawer/slide"), ref.joint("drawer/slide")
    np.testing.assert_allclose(j.range, jr.range, atol=1e-6)
    assert m.dof_frictionloss[j.dofadr[0]] == pytest.approx(2.5)
    assert m.dof_damping[j.dofadr[0]] == pytest.approx(ref.dof_damping[jr.dofadr[0]])
    np.testing.assert_allclose(dm.xaxis[j.id], dr.xaxis[jr.id], atol=1e-6)
    # every collider comes back with its size and friction (geoms sorted by world position, names aside)
    def geoms(model, data):
        rows = [np.r_[data.geom_xpos[g], model.geom_size[g], model.geom_friction[g][0]] for g in range(model.ngeom)
                if model.geom_bodyid[g]
                and model.body(model.geom_bodyid[g]).name.split("/")[0] in ("cup", "cube", "drawer")]
        return np.array(sorted(map(tuple, np.round(rows, 5))))
    np.testing.assert_allclose(geoms(m, dm), geoms(ref, dr), atol=2e-5)


def test_usd_attributes_drive_the_physics(tmp_path):
    """Editing the stage (mass, static effort) changes the converted model: the USD is the source of truth."""
    path = usd.author_stage(RIGID, tmp_path / "twin.usda")
    stage = Usd.Stage.Open(str(path))
    UsdPhysics.MassAPI(stage.GetPrimAtPath("/World/Objects/cube/cube__body")).GetMassAttr().Set(0.2)
    joint = next(p for p in stage.Traverse() if p.IsA(UsdPhysics.PrismaticJoint))
    joint.GetAttribute("physxJoint:jointFriction").Set(7.0)
    stage.GetRootLayer().Save()
    spec = mujoco.MjSpec()
    rig.build_rig(spec)
    usd.add_stage_to_spec(path, spec)
    m = sim.compile_spec(spec)
    assert m.body("cube/body").mass[0] == pytest.approx(0.2)
    assert m.dof_frictionloss[m.joint("drawer/slide").dofadr[0]] == pytest.approx(7.0)


def pull(m, force: float, seconds: float = 1.0) -> float:
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    tray = m.body("drawer/tray").id
    adr = m.joint("drawer/slide").qposadr[0]
    for _ in range(int(seconds / m.opt.timestep)):
        d.xfrc_applied[tray, 1] = -force  # toward the robot: the opening direction
        mujoco.mj_step(m, d)
    return float(d.qpos[adr])


def test_converted_drawer_holds_below_static_effort_and_slides_above(tmp_path):
    drawer = [O.Drawer(static_effort=2.0)]
    _, m, _ = converted(drawer, tmp_path)
    ref = sim.compile_spec(sim.build_scene(drawer))
    held, slid = pull(m, 1.0), pull(m, 6.0)
    assert abs(held) < 0.005 and slid > 0.05  # a few mm of creep (soft friction constraint), then it slides
    assert held == pytest.approx(pull(ref, 1.0), abs=5e-4) and slid == pytest.approx(pull(ref, 6.0), abs=5e-3)


def test_soft_bodies_and_placement_offset_simulate(tmp_path):
    objs = [O.Cup(pos=(0.0, 0.0)), O.ClothSheet(pos=(0.0, 0.0), mass=0.005, friction=1.9)]
    path, m, back = converted(objs, tmp_path, offset=(0.004, -0.002))
    stage = Usd.Stage.Open(str(path))
    assert stage.GetPrimAtPath("/World/Objects/cloth").GetAttribute("vptwin:softbody").Get() == "thin_shell"
    cloth = next(o for o in back if isinstance(o, O.ClothSheet))
    assert cloth.mass == pytest.approx(0.005) and cloth.friction == pytest.approx(1.9)
    assert cloth.pos == pytest.approx((0.004, -0.002))
    s = sim.Simulator(m, back, (32, 32), settle_s=0.4)
    s.reset()
    names, pos, _ = s.object_poses()
    cup = pos[names.index("cup")]
    assert cup[:2] == pytest.approx((0.004, -0.002), abs=2e-3)
    # the sheet has draped over the cup: its centroid sits below the drop height but above the table
    centroid = pos[names.index("cloth")]
    assert rig.TABLE_TOP_Z < centroid[2] < rig.TABLE_TOP_Z + 0.11
    assert np.isfinite(pos).all()
    s.close()


def test_seed_stages_are_content_addressed(tmp_path):
    plan = A.catalog_plan("ep", "grasp_cup", "near", "green")
    a = A.author_seed(plan, 3, tmp_path)
    b = A.author_seed(plan, 3, tmp_path)
    c = A.author_seed(plan, 4, tmp_path)
    assert a[2] == b[2] != c[2]
    assert a[1].name == f"{a[2]}.usda" and file_sha256(a[1]) == a[2]
    dx, dy = a[0].placement.offset_m()
    _, objs = plan.seed(3)
    assert objs[0].pos == pytest.approx((0.0 + dx, -0.2 + dy))
