"""Twin authoring to USD (usd-core UsdPhysics) and the conversion back to MuJoCo.

Authoring: each catalog object (world/objects.py dataclass) is built once in a scratch MjSpec, and its compiled
rigid geometry is written as UsdPhysics prims — static or rigid bodies (RigidBodyAPI, MassAPI with centre of
mass and principal inertia), colliders (CollisionAPI on Cube/Sphere/Cylinder/Capsule gprims) with bound physics
materials (friction), and the drawer's PrismaticJoint (limits = travel, `physxJoint:jointFriction` = static
effort, linear DriveAPI damping). UsdPhysics has no deformable schema, so the towel and the cloth are a
visual block with `vptwin:soft:*` attributes (softbody kind `folded_pack` / `thin_shell`, mass, friction,
thickness, grid, stiffness) — the stand-in for the paper's PhysX surface deformables. MuJoCo-only contact
details ride along as `vptwin:mjc:*` attributes.

Conversion: `add_stage_to_spec(stage_path, spec)` reads the stage back with pxr only — bodies, joints, colliders,
masses and materials become MjSpec bodies/geoms/joints (the rigid physics comes from the UsdPhysics attributes,
not from the catalog), soft bodies become flexcomps. It returns the object list the `Simulator` needs for its
pose bookkeeping.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, fields
from pathlib import Path

import mujoco
import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade

from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text
from vptwin_rt.world import objects as O

KINDS: dict[str, type] = {"cup": O.Cup, "cube": O.Cube, "drawer": O.Drawer, "towel": O.TowelPack, "cloth": O.ClothSheet}
SOFT_KIND = {O.TowelPack: "folded_pack", O.ClothSheet: "thin_shell"}
ROOT = "/World/Objects"


class USDConversionError(VPTwinError):
    """A USD stage does not describe a twin this converter can build."""


def kind_of(obj: O.SceneObject) -> str:
    return next(k for k, cls in KINDS.items() if isinstance(obj, cls))


# ---------------------------------------------------------------------------------------------------------------
# authoring
# ---------------------------------------------------------------------------------------------------------------
def _quatd(q) -> Gf.Quatd:
    return Gf.Quatd(float(q[0]), Gf.Vec3d(float(q[1]), float(q[2]), float(q[3])))


def _set_pose(xformable: UsdGeom.Xformable, pos, quat) -> None:
    xformable.ClearXformOpOrder()
    xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, pos)))
    xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(_quatd(quat))


def _attr(prim: Usd.Prim, name: str, type_name, value) -> None:
    prim.CreateAttribute(name, type_name, custom=True).Set(value)


def _prim_name(mjc_name: str) -> str:
    """USD prim names are identifiers; MuJoCo names carry '/' (the original rides along as vptwin:mjc:name)."""
    return mjc_name.replace("/", "__")


class _Author:
    def __init__(self, stage: Usd.Stage):
        self.stage = stage
        self.materials: dict[float, UsdShade.Material] = {}

    def material(self, friction: float) -> UsdShade.Material:
        key = round(float(friction), 9)
        if key not in self.materials:
            mat = UsdShade.Material.Define(self.stage, f"/World/PhysicsMaterials/mat_{len(self.materials)}")
            api = UsdPhysics.MaterialAPI.Apply(mat.GetPrim())
            api.CreateStaticFrictionAttr(key)
            api.CreateDynamicFrictionAttr(key)
            api.CreateRestitutionAttr(0.0)
            self.materials[key] = mat
        return self.materials[key]

    def geom(self, parent: str, m: mujoco.MjModel, g: int, index: int) -> None:
        name = m.geom(g).name or f"{m.body(int(m.geom_bodyid[g])).name}_g{index}"  # MuJoCo names are global
        path = f"{parent}/{_prim_name(name)}"
        gtype, size = int(m.geom_type[g]), m.geom_size[g]
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            prim = UsdGeom.Cube.Define(self.stage, path)
            prim.CreateSizeAttr(1.0)
        elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            prim = UsdGeom.Sphere.Define(self.stage, path)
            prim.CreateRadiusAttr(float(size[0]))
        elif gtype in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            cls = UsdGeom.Cylinder if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER else UsdGeom.Capsule
            prim = cls.Define(self.stage, path)
            prim.CreateRadiusAttr(float(size[0]))
            prim.CreateHeightAttr(float(2 * size[1]))
            prim.CreateAxisAttr(UsdGeom.Tokens.z)
        else:
            raise USDConversionError(f"geom {name}: MuJoCo geom type {gtype} has no USD primitive here")
        _set_pose(prim, m.geom_pos[g], m.geom_quat[g])
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            prim.AddScaleOp().Set(Gf.Vec3f(*(2 * size).tolist()))
        rgba = m.geom_rgba[g]
        prim.CreateDisplayColorAttr([Gf.Vec3f(*rgba[:3].tolist())])
        prim.CreateDisplayOpacityAttr([float(rgba[3])])
        p = prim.GetPrim()
        collides = bool(m.geom_contype[g] or m.geom_conaffinity[g])
        UsdPhysics.CollisionAPI.Apply(p).CreateCollisionEnabledAttr(collides)
        if collides:
            UsdShade.MaterialBindingAPI.Apply(p).Bind(
                self.material(m.geom_friction[g][0]), UsdShade.Tokens.weakerThanDescendants, "physics")
        _attr(p, "vptwin:mjc:name", Sdf.ValueTypeNames.String, name)
        _attr(p, "vptwin:mjc:friction", Sdf.ValueTypeNames.Float3, Gf.Vec3f(*m.geom_friction[g].tolist()))
        _attr(p, "vptwin:mjc:condim", Sdf.ValueTypeNames.Int, int(m.geom_condim[g]))
        _attr(p, "vptwin:mjc:priority", Sdf.ValueTypeNames.Int, int(m.geom_priority[g]))
        group = int(m.geom_group[g])
        _attr(p, "vptwin:mjc:group", Sdf.ValueTypeNames.Int, group)
        if group >= O.COLLISION_GROUP:  # a contact-only shell: not for rendering
            prim.CreatePurposeAttr(UsdGeom.Tokens.guide)
        _attr(p, "vptwin:mjc:solref", Sdf.ValueTypeNames.FloatArray, m.geom_solref[g].tolist())
        _attr(p, "vptwin:mjc:solimp", Sdf.ValueTypeNames.FloatArray, m.geom_solimp[g].tolist())

    def rigid_object(self, obj: O.SceneObject) -> None:
        scratch = mujoco.MjSpec()
        O.add_object(scratch, obj)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            m = scratch.compile()
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        root = f"{ROOT}/{obj.name}"
        for b in range(1, m.nbody):
            name = m.body(b).name
            parent = int(m.body_parentid[b])
            path = f"{root}/{_prim_name(name)}"
            xf = UsdGeom.Xform.Define(self.stage, path)
            _set_pose(xf, d.xpos[b], d.xquat[b])  # flattened: every body prim carries its world pose at q = 0
            prim = xf.GetPrim()
            _attr(prim, "vptwin:mjc:name", Sdf.ValueTypeNames.String, name)
            njnt, jadr = int(m.body_jntnum[b]), int(m.body_jntadr[b])
            if njnt:
                UsdPhysics.RigidBodyAPI.Apply(prim)
                mass = UsdPhysics.MassAPI.Apply(prim)
                mass.CreateMassAttr(float(m.body_mass[b]))
                mass.CreateCenterOfMassAttr(Gf.Vec3f(*m.body_ipos[b].tolist()))
                mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*m.body_inertia[b].tolist()))
                mass.CreatePrincipalAxesAttr(Gf.Quatf(*map(float, m.body_iquat[b])))
                if njnt != 1:
                    raise USDConversionError(f"{name}: {njnt} joints on one body")
                jtype = int(m.jnt_type[jadr])
                if jtype in (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE):
                    body0 = f"{root}/{_prim_name(m.body(parent).name)}" if parent else None
                    self.joint(m, jadr, path, body0, d, b, parent)
                elif jtype != mujoco.mjtJoint.mjJNT_FREE:
                    raise USDConversionError(f"{name}: joint type {jtype} is not free, slide or hinge")
            elif parent and int(m.body_jntnum[parent]):
                raise USDConversionError(f"{name}: a welded child of a moving body is not supported")
            for i, g in enumerate(range(int(m.body_geomadr[b]), int(m.body_geomadr[b] + m.body_geomnum[b]))):
                self.geom(path, m, g, i)
        self.catalog(self.stage.GetPrimAtPath(root) or UsdGeom.Scope.Define(self.stage, root).GetPrim(), obj)

    def joint(self, m, j: int, body1: str, body0: str | None, d, b: int, parent: int) -> None:
        kind = "linear" if int(m.jnt_type[j]) == mujoco.mjtJoint.mjJNT_SLIDE else "angular"
        cls = UsdPhysics.PrismaticJoint if kind == "linear" else UsdPhysics.RevoluteJoint
        joint = cls.Define(self.stage, f"{body1}_{_prim_name(m.joint(j).name)}")
        _attr(joint.GetPrim(), "vptwin:mjc:name", Sdf.ValueTypeNames.String, m.joint(j).name)
        if body0:
            joint.CreateBody0Rel().SetTargets([Sdf.Path(body0)])
        joint.CreateBody1Rel().SetTargets([Sdf.Path(body1)])
        # Joint frame: its +X is the MuJoCo axis. In body1 at the anchor; in body0 the same frame at q = 0.
        axis = m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j])
        rot1 = Gf.Rotation(Gf.Vec3d(1, 0, 0), Gf.Vec3d(*axis.tolist())).GetQuat()
        joint.CreateAxisAttr(UsdPhysics.Tokens.x)
        joint.CreateLocalPos1Attr(Gf.Vec3f(*m.jnt_pos[j].tolist()))
        joint.CreateLocalRot1Attr(Gf.Quatf(rot1))
        world_r1 = Gf.Rotation(_quatd(d.xquat[b])) * Gf.Rotation(rot1)
        anchor_world = d.xpos[b] + d.xmat[b].reshape(3, 3) @ m.jnt_pos[j]
        if parent:
            r0 = Gf.Rotation(_quatd(d.xquat[parent])).GetInverse()
            local0 = d.xmat[parent].reshape(3, 3).T @ (anchor_world - d.xpos[parent])
            joint.CreateLocalPos0Attr(Gf.Vec3f(*local0.tolist()))
            joint.CreateLocalRot0Attr(Gf.Quatf((world_r1 * r0).GetQuat()))
        else:
            joint.CreateLocalPos0Attr(Gf.Vec3f(*anchor_world.tolist()))
            joint.CreateLocalRot0Attr(Gf.Quatf(world_r1.GetQuat()))
        lo, hi = m.jnt_range[j]
        if kind == "angular":
            lo, hi = np.degrees(lo), np.degrees(hi)  # UsdPhysics revolute limits are degrees
        joint.CreateLowerLimitAttr(float(lo))
        joint.CreateUpperLimitAttr(float(hi))
        joint.CreateCollisionEnabledAttr(False)
        p = joint.GetPrim()
        _attr(p, "physxJoint:jointFriction", Sdf.ValueTypeNames.Float, float(m.dof_frictionloss[m.jnt_dofadr[j]]))
        drive = UsdPhysics.DriveAPI.Apply(p, kind)
        drive.CreateTypeAttr("force")
        drive.CreateStiffnessAttr(0.0)
        drive.CreateDampingAttr(float(m.dof_damping[m.jnt_dofadr[j]]))
        _attr(p, "vptwin:mjc:armature", Sdf.ValueTypeNames.Float, float(m.dof_armature[m.jnt_dofadr[j]]))
        _attr(p, "vptwin:mjc:solref_friction", Sdf.ValueTypeNames.FloatArray, m.dof_solref[m.jnt_dofadr[j]].tolist())
        _attr(p, "vptwin:mjc:solimp_friction", Sdf.ValueTypeNames.FloatArray, m.dof_solimp[m.jnt_dofadr[j]].tolist())

    def soft_object(self, obj: O.TowelPack | O.ClothSheet) -> None:
        root = f"{ROOT}/{obj.name}"
        block = UsdGeom.Cube.Define(self.stage, root)
        block.CreateSizeAttr(1.0)
        if isinstance(obj, O.TowelPack):
            size, z = obj.size, obj.size[2] / 2
        else:
            size, z = (*obj.size, obj.thickness), obj.drop_height
        _set_pose(block, (obj.pos[0], obj.pos[1], O.TABLE_TOP_Z + z), (1, 0, 0, 0))
        block.AddScaleOp().Set(Gf.Vec3f(*map(float, size)))
        block.CreateDisplayColorAttr([Gf.Vec3f(*obj.rgba[:3])])
        p = block.GetPrim()
        _attr(p, "vptwin:softbody", Sdf.ValueTypeNames.Token, SOFT_KIND[type(obj)])
        _attr(p, "vptwin:soft:mass", Sdf.ValueTypeNames.Double, float(obj.mass))
        _attr(p, "vptwin:soft:friction", Sdf.ValueTypeNames.Double, float(obj.friction))
        _attr(p, "vptwin:soft:stiffness_timeconst", Sdf.ValueTypeNames.Double, float(obj.stiffness_timeconst))
        _attr(p, "vptwin:soft:damping_ratio", Sdf.ValueTypeNames.Double, float(obj.damping_ratio))
        _attr(p, "vptwin:soft:grid", Sdf.ValueTypeNames.IntArray, list(obj.grid))
        if isinstance(obj, O.ClothSheet):
            _attr(p, "vptwin:soft:thickness", Sdf.ValueTypeNames.Double, float(obj.thickness))
            _attr(p, "vptwin:soft:drop_height", Sdf.ValueTypeNames.Double, float(obj.drop_height))
        self.catalog(p, obj)

    @staticmethod
    def catalog(prim: Usd.Prim, obj: O.SceneObject) -> None:
        """Provenance: the catalog entry the object was authored from (not read back for physics)."""
        _attr(prim, "vptwin:kind", Sdf.ValueTypeNames.Token, kind_of(obj))
        _attr(prim, "vptwin:catalog", Sdf.ValueTypeNames.String, json.dumps(asdict(obj), sort_keys=True))


def author_stage(objects: list[O.SceneObject], path: str | Path, provenance: dict[str, str] | None = None) -> Path:
    """Write a UsdPhysics stage (.usda) describing `objects` on the rig's table; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    scene = UsdPhysics.Scene.Define(stage, "/World/physicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0, 0, -1))
    scene.CreateGravityMagnitudeAttr(9.81)
    UsdGeom.Scope.Define(stage, ROOT)
    for key, value in sorted((provenance or {}).items()):
        _attr(world.GetPrim(), "vptwin:provenance:" + key.replace(".", "_"), Sdf.ValueTypeNames.String, str(value))
    author = _Author(stage)
    for obj in objects:
        if O.is_deformable(obj):
            author.soft_object(obj)
        else:
            UsdGeom.Xform.Define(stage, f"{ROOT}/{obj.name}")
            author.rigid_object(obj)
    text = layer.ExportToString()
    atomic_write_text(path, text)  # seed workers and resumed runs never read half a twin
    return path



# ---------------------------------------------------------------------------------------------------------------
# conversion
# ---------------------------------------------------------------------------------------------------------------
def _decompose(matrix: Gf.Matrix4d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = Gf.Transform(matrix)
    q = t.GetRotation().GetQuat()
    return np.array(t.GetTranslation()), np.array([q.GetReal(), *q.GetImaginary()]), np.array(t.GetScale())


def _get(prim: Usd.Prim, name: str, default=None):
    a = prim.GetAttribute(name)
    v = a.Get() if a and a.HasValue() else None
    return default if v is None else v


def _bound_friction(prim: Usd.Prim) -> float | None:
    mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial("physics")[0]
    if mat and mat.GetPrim().HasAPI(UsdPhysics.MaterialAPI):
        return float(UsdPhysics.MaterialAPI(mat.GetPrim()).GetDynamicFrictionAttr().Get())
    return None


def _add_geom(body: mujoco.MjsBody, prim: Usd.Prim, local: Gf.Matrix4d) -> None:
    pos, quat, scale = _decompose(local)
    g = body.add_geom(name=_get(prim, "vptwin:mjc:name", prim.GetName()), pos=pos, quat=quat)
    if prim.IsA(UsdGeom.Cube):
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = 0.5 * float(_get(prim, "size", 2.0)) * scale
    elif prim.IsA(UsdGeom.Sphere):
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = [float(_get(prim, "radius")) * scale[0], 0, 0]
    elif prim.IsA(UsdGeom.Cylinder) or prim.IsA(UsdGeom.Capsule):
        if _get(prim, "axis", "Z") != "Z":
            raise USDConversionError(f"{prim.GetPath()}: only Z-axis cylinders and capsules are supported")
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER if prim.IsA(UsdGeom.Cylinder) else mujoco.mjtGeom.mjGEOM_CAPSULE
        g.size = [float(_get(prim, "radius")) * scale[0], 0.5 * float(_get(prim, "height")) * scale[2], 0]
    else:
        raise USDConversionError(f"{prim.GetPath()}: collider type {prim.GetTypeName()} is not supported")
    color = _get(prim, "primvars:displayColor")
    opacity = _get(prim, "primvars:displayOpacity")
    if color:
        g.rgba = [*color[0], float(opacity[0]) if opacity else 1.0]
    if not UsdPhysics.CollisionAPI(prim).GetCollisionEnabledAttr().Get():
        g.contype = g.conaffinity = 0
    friction = np.array(_get(prim, "vptwin:mjc:friction", Gf.Vec3f(1.0, 0.005, 0.0001)), float)
    bound = _bound_friction(prim)
    if bound is not None:
        friction[0] = bound  # the UsdPhysics material is authoritative for sliding friction
    g.friction = friction
    g.condim = int(_get(prim, "vptwin:mjc:condim", 3))
    g.priority = int(_get(prim, "vptwin:mjc:priority", 0))
    g.group = int(_get(prim, "vptwin:mjc:group", 0))
    if (solref := _get(prim, "vptwin:mjc:solref")) is not None:
        g.solref = list(solref)
    if (solimp := _get(prim, "vptwin:mjc:solimp")) is not None:
        g.solimp = list(solimp)
    g.density = 0.0  # bodies carry explicit MassAPI inertials


def _set_inertial(body: mujoco.MjsBody, prim: Usd.Prim) -> None:
    mass = UsdPhysics.MassAPI(prim)
    m = mass.GetMassAttr().Get()
    if not m or m <= 0:
        raise USDConversionError(f"{prim.GetPath()}: a rigid body needs a positive physics:mass")
    body.explicitinertial = True
    body.mass = float(m)
    body.ipos = np.array(mass.GetCenterOfMassAttr().Get() or Gf.Vec3f(0, 0, 0), float)
    body.inertia = np.array(mass.GetDiagonalInertiaAttr().Get(), float)
    axes = mass.GetPrincipalAxesAttr().Get() or Gf.Quatf(1, 0, 0, 0)
    body.iquat = [axes.GetReal(), *axes.GetImaginary()]


def _add_joint(body: mujoco.MjsBody, jp: Usd.Prim) -> None:
    linear = jp.IsA(UsdPhysics.PrismaticJoint)
    joint = UsdPhysics.PrismaticJoint(jp) if linear else UsdPhysics.RevoluteJoint(jp)
    token = joint.GetAxisAttr().Get()
    base = {"X": (1, 0, 0), "Y": (0, 1, 0), "Z": (0, 0, 1)}[token]
    rot1 = Gf.Rotation(Gf.Quatd(joint.GetLocalRot1Attr().Get() or Gf.Quatf(1, 0, 0, 0)))
    axis = np.array(rot1.TransformDir(Gf.Vec3d(*base)))
    lo, hi = joint.GetLowerLimitAttr().Get(), joint.GetUpperLimitAttr().Get()
    if not linear and lo is not None:
        lo, hi = np.radians(lo), np.radians(hi)
    kind = "linear" if linear else "angular"
    j = body.add_joint(name=_get(jp, "vptwin:mjc:name", jp.GetName()),
                       type=mujoco.mjtJoint.mjJNT_SLIDE if linear else mujoco.mjtJoint.mjJNT_HINGE,
                       axis=axis, pos=np.array(joint.GetLocalPos1Attr().Get() or Gf.Vec3f(0, 0, 0), float))
    if lo is not None and hi is not None:
        j.range = [float(lo), float(hi)]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    if jp.HasAPI(UsdPhysics.DriveAPI, kind):
        j.damping = [float(UsdPhysics.DriveAPI(jp, kind).GetDampingAttr().Get() or 0.0), 0, 0]
    j.frictionloss = float(_get(jp, "physxJoint:jointFriction", 0.0))
    j.armature = float(_get(jp, "vptwin:mjc:armature", 0.0))
    if (sr := _get(jp, "vptwin:mjc:solref_friction")) is not None:
        j.solref_friction = list(sr)
    if (si := _get(jp, "vptwin:mjc:solimp_friction")) is not None:
        j.solimp_friction = list(si)


def _soft_object(prim: Usd.Prim, pos: np.ndarray, scale: np.ndarray, rgba) -> O.TowelPack | O.ClothSheet:
    kind = _get(prim, "vptwin:softbody")
    common = dict(
        name=prim.GetName(), pos=(float(pos[0]), float(pos[1])), mass=float(_get(prim, "vptwin:soft:mass")),
        friction=float(_get(prim, "vptwin:soft:friction")),
        stiffness_timeconst=float(_get(prim, "vptwin:soft:stiffness_timeconst")),
        damping_ratio=float(_get(prim, "vptwin:soft:damping_ratio")), grid=tuple(_get(prim, "vptwin:soft:grid")),
        rgba=rgba,
    )
    if kind == "folded_pack":
        return O.TowelPack(size=tuple(map(float, scale)), **common)
    if kind == "thin_shell":
        return O.ClothSheet(size=(float(scale[0]), float(scale[1])),
                            thickness=float(_get(prim, "vptwin:soft:thickness")),
                            drop_height=float(_get(prim, "vptwin:soft:drop_height")), **common)
    raise USDConversionError(f"{prim.GetPath()}: vptwin:softbody {kind!r} is not folded_pack or thin_shell")


def _catalog_object(prim: Usd.Prim) -> O.SceneObject:
    """The bookkeeping object (name, kind) of a rigid object root, as its provenance record states."""
    kind = _get(prim, "vptwin:kind")
    if kind not in KINDS:
        raise USDConversionError(f"{prim.GetPath()}: vptwin:kind {kind!r} is not one of {', '.join(KINDS)}")
    record = json.loads(_get(prim, "vptwin:catalog", "{}"))
    cls = KINDS[kind]
    names = {f.name for f in fields(cls)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in record.items() if k in names}
    return cls(**values)


def add_stage_to_spec(stage_path: str | Path, spec: mujoco.MjSpec,
                      offset: tuple[float, float] = (0.0, 0.0)) -> list[O.SceneObject]:
    """Convert the twin stage at `stage_path` into `spec` (bodies, joints, geoms, flexcomps); `offset` shifts every
    object in x, y (the placement perturbation of a seed). Returns the objects for `Simulator`'s pose bookkeeping."""
    stage = Usd.Stage.Open(str(stage_path))
    if stage is None:
        raise USDConversionError(f"{stage_path}: not a readable USD stage")
    root = stage.GetPrimAtPath(ROOT)
    if not root:
        raise USDConversionError(f"{stage_path}: no {ROOT} prim")
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    shift = Gf.Matrix4d().SetTranslate(Gf.Vec3d(offset[0], offset[1], 0.0))
    joints = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdPhysics.Joint):
            targets = UsdPhysics.Joint(prim).GetBody1Rel().GetTargets()
            if targets:
                joints[str(targets[0])] = prim
    out: list[O.SceneObject] = []
    for obj_prim in root.GetChildren():
        world = cache.GetLocalToWorldTransform(obj_prim) * shift
        if _get(obj_prim, "vptwin:softbody"):
            pos, _, scale = _decompose(world)
            color = _get(obj_prim, "primvars:displayColor")
            rgba = (*map(float, color[0]), 1.0) if color else (1.0, 1.0, 1.0, 1.0)
            soft = _soft_object(obj_prim, pos, scale, rgba)
            O.add_object(spec, soft)
            out.append(soft)
            continue
        made: dict[str, tuple[mujoco.MjsBody, Gf.Matrix4d]] = {}
        pending = list(obj_prim.GetChildren())
        while pending:  # parents (joint body0) before children
            prim = pending.pop(0)
            path = str(prim.GetPath())
            jp = joints.get(path)
            parent_path = None
            if jp is not None:
                b0 = UsdPhysics.Joint(jp).GetBody0Rel().GetTargets()
                parent_path = str(b0[0]) if b0 else None
                if parent_path and parent_path not in made:
                    if stage.GetPrimAtPath(parent_path).HasAPI(UsdPhysics.RigidBodyAPI):
                        raise USDConversionError(f"{path}: joints between two moving bodies are not supported")
                    pending.append(prim)
                    continue
            w = cache.GetLocalToWorldTransform(prim) * shift
            if parent_path:
                parent_body, parent_w = made[parent_path]
                pos, quat, _ = _decompose(w * parent_w.GetInverse())
            else:
                parent_body = spec.worldbody
                pos, quat, _ = _decompose(w)
            name = _get(prim, "vptwin:mjc:name", prim.GetName())
            body = parent_body.add_body(name=name, pos=pos, quat=quat)
            if prim.HasAPI(UsdPhysics.RigidBodyAPI):
                _set_inertial(body, prim)
                if jp is not None:
                    _add_joint(body, jp)
                else:
                    body.add_freejoint(name=f"{name.split('/')[0]}/free")
            for child in prim.GetChildren():
                if child.HasAPI(UsdPhysics.CollisionAPI):
                    _add_geom(body, child, cache.GetLocalToWorldTransform(child) * shift * w.GetInverse())
            made[path] = (body, w)
        out.append(_catalog_object(obj_prim))
    return out
