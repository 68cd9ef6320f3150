"""The paper's bimanual tabletop rig (Appendix "Platform and workspace") as MuJoCo geometry.

World frame: the table centre is (x, y) = (0, 0), +y points from the robot toward the black backdrop, +z is up,
the floor is z = 0 and the table top is z = 0.744 m. Two AgileX Piper arms (primitive geometry on the published
kinematic frames: the MIT piper_control / menagerie chain) sit behind the near table edge and face +y; the static
third-view camera sits between them. `build_rig(spec, look)` adds all of it to an `mujoco.MjSpec`; objects are
added separately (`objects.add_object`). Everything that changes the picture but not the physics lives in `Look`.

Names the rest of the code relies on (with arm prefix "left/" or "right/"): bodies `base_link`, `link1..6`,
`finger_l`, `finger_r`; joints `joint1..6`, `finger_l`, `finger_r`; site `tcp`; actuators `a1..a6`, `gripper`
(its control is the gripper *opening* in metres: both fingers together); camera `third_view`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

# ---- workspace constants (metres, world frame) -------------------------------------------------------------
TABLE_SIZE = (1.20, 0.60)  # x, y extent of the table top
TABLE_TOP_Z = 0.744
TABLE_THICKNESS = 0.03
ARM_BASE_Z = 0.755  # base centres 75.5 cm above the floor
ARM_BASES = {"left": (-0.316, -0.454, ARM_BASE_Z), "right": (0.301, -0.454, ARM_BASE_Z)}
ARM_YAW = np.pi / 2  # each base's +x (the Piper's forward) points along world +y
CAMERA_POS = (0.007, -0.451, 1.000)
CAMERA_PITCH_DEG = 25.0  # down from horizontal
CAMERA_ROLL_DEG = 1.93
CAMERA_YAW_DEG = 0.0
CAMERA_FOVY_DEG = 60.0  # not given in the paper; wide enough to see all five markers and the bases' reach
MARKER_DIAMETER = 0.025
MARKER_OFFSET = 0.20
MARKERS: dict[str, tuple[float, float]] = {
    "center": (0.0, 0.0),
    "left": (-MARKER_OFFSET, 0.0),
    "right": (MARKER_OFFSET, 0.0),
    "far": (0.0, MARKER_OFFSET),
    "near": (0.0, -MARKER_OFFSET),
}
ARMS = ("left", "right")

# ---- Piper kinematics (parent-frame offsets; every revolute axis is local z) ---------------------------------
# Frames and inertias from the MIT-licensed piper_control / mujoco_menagerie agilex_piper model; joint limits from
# the AgileX datasheet as published in piper_control.
PIPER_CHAIN: tuple[tuple[str, tuple, tuple, tuple], ...] = (
    ("link1", (0, 0, 0.123), (0.707105, 0, 0, -0.707108), (-2.687, 2.687)),
    ("link2", (0, 0, 0), (0.499998, 0.5, -0.500002, -0.5), (0.0, 3.4)),
    ("link3", (0.28358, 0.028726, 0), (0.998726, 0, 0, 0.0504536), (-3.05, 0.0)),
    ("link4", (-0.24221, 0.068514, 0), (0.544767, -0.544769, -0.450809, 0.450808), (-1.85, 1.85)),
    ("link5", (0, 0, 0), (0.707105, 0.707108, 0, 0), (-1.3, 1.3)),
    ("link6", (0, 0.091, 0.0014165), (0, 0, -0.707105, -0.707108), (-1.75, 1.75)),
)
PIPER_INERTIA = {  # pos, quat, mass, diaginertia
    "link1": (
        (0.00131676, 0.000310289, -0.00922875),
        (0.557105, 0.432155, 0.377373, 0.600388),
        0.097868,
        (9.25942e-05, 8.3083e-05, 7.69469e-05),
    ),
    "link2": (
        (0.148794, -0.00242027, 0.00175155),
        (-0.0249063, 0.70684, 0.00803509, 0.706889),
        0.290889,
        (0.00177549, 0.00173142, 0.00014552),
    ),
    "link3": (
        (-0.0996835, 0.0349477, 0.000508026),
        (0.0777021, 0.702287, -0.0990541, 0.700674),
        0.290848,
        (0.000241946, 0.000222224, 0.000100384),
    ),
    "link4": (
        (0.000276465, -0.00102804, -0.00472831),
        (0.492305, 0.505285, 0.503294, 0.499017),
        0.127087,
        (4.87057e-05, 4.10595e-05, 3.82001e-05),
    ),
    "link5": (
        (8.82262e-05, 0.0566829, -0.0019612),
        (0.507447, 0.490986, 0.506887, 0.494466),
        0.144711,
        (5.63237e-05, 4.88652e-05, 4.39642e-05),
    ),
    "link6": (
        (0.0010312, 0.0121761, 0.0315481),
        (0.0230402, 0.707091, 0.0373344, 0.70576),
        0.195187,
        (0.000154294, 0.000125965, 6.43536e-05),
    ),
}
ARM_SERVO_KP = 300.0  # joint position servos (N m / rad); no gravity compensation, so a held arm droops
TCP_OFFSET = 0.145  # TCP on link6 +z (approach axis); fingers close along link6 +-y
FINGER_TRAVEL = 0.04  # per finger: the gripper opens 0..80 mm
GRIPPER_MAX_OPENING = 2 * FINGER_TRAVEL
# Ready pose, per arm (6 joints): tool pitched 60 deg down in front of the base, outside the camera's view.
HOME_Q = np.array([0.0, 0.86, -0.913, 0.0, 1.187, 0.0])  # TCP 20 cm ahead, 22 cm above the table


@dataclass
class Look:
    """Visual appearance only (no physics): colours, textures, lights, and the camera's calibration offset.

    The twin default is `Look()`; the proxy-real world uses a different one (see `proxy_real.REALITY_LOOK`).
    """

    table_rgba: tuple[float, float, float, float] = (0.62, 0.50, 0.38, 1.0)
    table_texture: str = "flat"  # "flat" | "checker" | "noise": a builtin MuJoCo texture on the table top
    table_texture_rgb2: tuple[float, float, float] = (0.55, 0.43, 0.32)
    floor_rgba: tuple[float, float, float, float] = (0.35, 0.35, 0.37, 1.0)
    backdrop_rgba: tuple[float, float, float, float] = (0.04, 0.04, 0.05, 1.0)
    arm_rgba: tuple[float, float, float, float] = (0.82, 0.82, 0.85, 1.0)
    gripper_rgba: tuple[float, float, float, float] = (0.12, 0.12, 0.12, 1.0)
    marker_rgba: tuple[float, float, float, float] = (0.85, 0.08, 0.08, 1.0)
    object_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # multiplies every object colour
    light_pos: tuple[float, float, float] = (0.0, -0.2, 2.2)
    light_diffuse: tuple[float, float, float] = (0.75, 0.75, 0.75)
    fill_light_diffuse: tuple[float, float, float] = (0.30, 0.30, 0.30)
    ambient: tuple[float, float, float] = (0.25, 0.25, 0.25)
    # Calibration error of the third-view camera relative to the paper's nominal pose.
    camera_offset_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_offset_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch (down +), yaw
    camera_fovy_deg: float = CAMERA_FOVY_DEG

    def tint(self, rgba: tuple[float, ...]) -> list[float]:
        r, g, b = (np.clip(np.asarray(rgba[:3]) * np.asarray(self.object_tint), 0, 1)).tolist()
        return [r, g, b, float(rgba[3]) if len(rgba) > 3 else 1.0]


def _fmt(values) -> str:
    return " ".join(f"{float(v):.7g}" for v in values)


def _capsule(p0, p1, radius: float, cls: str = "link") -> str:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    if np.linalg.norm(p1 - p0) < 1e-4:
        return f'<geom class="{cls}" type="sphere" size="{radius}" pos="{_fmt(p0)}"/>'
    return f'<geom class="{cls}" type="capsule" size="{radius}" fromto="{_fmt(p0)} {_fmt(p1)}"/>'


_LINK_GEOMS = {
    "link1": [((0, 0, -0.05), (0, 0, 0.0), 0.045)],
    "link2": [((0, 0, -0.03), (0, 0, 0.03), 0.04), ((0.0, 0, 0), (0.28358, 0.028726, 0), 0.035)],
    "link3": [((0, 0, -0.03), (0, 0, 0.03), 0.035), ((0, 0, 0), (-0.24221, 0.068514, 0), 0.03)],
    "link4": [((0, 0, 0), (0, 0, 0), 0.032)],
    "link5": [((0, 0, 0), (0, 0.08, 0), 0.03)],
    "link6": [],
}


def arm_body_xml(prefix: str = "", pos=(0, 0, 0), quat=(1, 0, 0, 0)) -> str:
    """MJCF `<body>` tree of one Piper arm; every name carries `prefix`. Shared by MuJoCo and Pinocchio."""
    s = [
        f'<body name="{prefix}base_link" pos="{_fmt(pos)}" quat="{_fmt(quat)}">',
        '<inertial pos="-0.0098 0 0.041" mass="1.02" diaginertia="0.0027 0.0028 0.0009"/>',
        '<geom class="link" type="cylinder" size="0.045 0.06" pos="0 0 0.06"/>',
    ]
    for name, bpos, bquat, (lo, hi) in PIPER_CHAIN:
        ipos, iquat, mass, inertia = PIPER_INERTIA[name]
        s.append(f'<body name="{prefix}{name}" pos="{_fmt(bpos)}" quat="{_fmt(bquat)}">')
        s.append(f'<inertial pos="{_fmt(ipos)}" quat="{_fmt(iquat)}" mass="{mass}" diaginertia="{_fmt(inertia)}"/>')
        s.append(f'<joint name="{prefix}joint{name[-1]}" class="arm" axis="0 0 1" range="{lo} {hi}"/>')
        s += [_capsule(a, b, r) for a, b, r in _LINK_GEOMS[name]]
    # Gripper in the link6 frame: approach +z, fingers slide along +-y.
    s += [
        '<geom class="grip" type="cylinder" size="0.035 0.01" pos="0 0 0.01"/>',
        '<geom class="grip" type="box" size="0.022 0.05 0.03" pos="0 0 0.05"/>',
        f'<site name="{prefix}tcp" pos="0 0 {TCP_OFFSET}" size="0.006" rgba="1 0 0 1" group="4"/>',
    ]
    for side, sign in (("finger_l", 1), ("finger_r", -1)):
        s += [
            f'<body name="{prefix}{side}" pos="0 0 0.08">',
            '<inertial pos="0 0 0.035" mass="0.0265" diaginertia="1e-5 1e-5 6e-6"/>',
            f'<joint name="{prefix}{side}" class="finger" axis="0 {sign} 0" range="0 {FINGER_TRAVEL}"/>',
            f'<geom class="finger" type="box" size="0.009 0.004 0.035" pos="0 {0.004 * sign} 0.035"/>',
            "</body>",
        ]
    s += ["</body>"] * (len(PIPER_CHAIN) + 1)
    return "\n".join(s)


def arm_defaults_xml(look: Look) -> str:
    return f"""<default>
  <default class="arm"><joint damping="2" armature="0.05" frictionloss="0.1"/>
    <position kp="{ARM_SERVO_KP:g}" kv="20" forcerange="-60 60"/></default>
  <default class="finger"><joint type="slide" damping="5" armature="0.01"/>
    <geom condim="4" friction="1.5 0.02 0.001" solref="0.005 1" solimp="0.95 0.99 0.001"
          rgba="{_fmt(look.gripper_rgba)}" priority="1" contype="2" conaffinity="1" density="0"/></default>
  <default class="link"><geom rgba="{_fmt(look.arm_rgba)}" contype="2" conaffinity="1" density="0"/></default>
  <default class="grip"><geom rgba="{_fmt(look.gripper_rgba)}" contype="2" conaffinity="1" density="0"/></default>
</default>"""


def single_arm_xml(look: Look | None = None) -> str:
    """One arm at the origin, no actuators: the model Pinocchio builds (`ik.ArmKinematics`)."""
    look = look or Look()
    return (
        f'<mujoco model="piper"><compiler angle="radian" autolimits="true"/>{arm_defaults_xml(look)}'
        f"<worldbody>{arm_body_xml('')}</worldbody></mujoco>"
    )


def camera_axes(look: Look) -> tuple[np.ndarray, np.ndarray]:
    """(position, 3x3 rotation with columns = camera x (image right), y (image up), z (backward))."""
    roll_off, pitch_off, yaw_off = np.radians(look.camera_offset_rpy_deg)
    pitch = np.radians(CAMERA_PITCH_DEG) + pitch_off
    yaw = np.radians(CAMERA_YAW_DEG) + yaw_off
    roll = np.radians(CAMERA_ROLL_DEG) + roll_off
    forward = np.array([-np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), -np.sin(pitch)])
    right = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up = np.cross(right, forward)
    # Roll turns the image about the optical axis (positive: image content rotates clockwise).
    right_r = np.cos(roll) * right + np.sin(roll) * up
    up_r = -np.sin(roll) * right + np.cos(roll) * up
    pos = np.asarray(CAMERA_POS) + np.asarray(look.camera_offset_pos)
    return pos, np.column_stack([right_r, up_r, -forward])


def _arm_xml(look: Look) -> str:
    """One arm with its actuators and finger coupling; attached under prefix "left/" or "right/"."""
    actuators = [f'<position name="a{i}" joint="joint{i}" class="arm"/>' for i in range(1, 7)]
    # ctrl = opening of both fingers (gear 2 on one finger; the other follows through the equality)
    actuators.append(
        f'<position name="gripper" joint="finger_l" gear="2" kp="400" kv="10" '
        f'forcerange="-40 40" ctrlrange="0 {GRIPPER_MAX_OPENING}"/>'
    )
    return f"""<mujoco model="piper"><compiler angle="radian" autolimits="true"/>{arm_defaults_xml(look)}
<worldbody>{arm_body_xml("")}</worldbody>
<equality><joint joint1="finger_r" joint2="finger_l" polycoef="0 1 0 0 0" solref="0.005 1"/></equality>
<actuator>{"".join(actuators)}</actuator></mujoco>"""


def _add_static_scene(spec: mujoco.MjSpec, look: Look) -> None:
    box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
    wb = spec.worldbody
    wb.add_light(
        name="key", pos=list(look.light_pos), dir=[0, 0.15, -1], diffuse=list(look.light_diffuse), castshadow=False
    )
    wb.add_light(
        name="fill",
        pos=[0.6, -1.0, 1.6],
        dir=[-0.3, 0.6, -0.6],
        diffuse=list(look.fill_light_diffuse),
        castshadow=False,
    )
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], rgba=list(look.floor_rgba))
    wb.add_geom(
        name="backdrop",
        type=box,
        size=[1.5, 0.01, 1.0],
        pos=[0, 0.8, 1.0],
        rgba=list(look.backdrop_rgba),
        contype=0,
        conaffinity=0,
    )
    table_kw: dict = {"rgba": list(look.table_rgba)}
    if look.table_texture != "flat":
        builtin = (
            mujoco.mjtBuiltin.mjBUILTIN_CHECKER if look.table_texture == "checker" else mujoco.mjtBuiltin.mjBUILTIN_FLAT
        )
        tex = spec.add_texture(
            name="table_tex",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=builtin,
            width=256,
            height=256,
            rgb1=list(look.table_rgba[:3]),
            rgb2=list(look.table_texture_rgb2),
        )
        if look.table_texture == "noise":
            tex.mark = mujoco.mjtMark.mjMARK_RANDOM
            tex.random = 0.3
            tex.markrgb = list(look.table_texture_rgb2)
        mat = spec.add_material(name="table_mat", texrepeat=[6, 3])
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "table_tex"
        table_kw = {"material": "table_mat"}
    tx, ty = TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2
    wb.add_geom(
        name="table",
        type=box,
        size=[tx, ty, TABLE_THICKNESS / 2],
        pos=[0, 0, TABLE_TOP_Z - TABLE_THICKNESS / 2],
        friction=[0.8, 0.005, 0.0001],
        **table_kw,
    )
    leg_h = (TABLE_TOP_Z - TABLE_THICKNESS) / 2
    for sx in (-1, 1):
        for sy in (-1, 1):
            wb.add_geom(
                type=box,
                size=[0.025, 0.025, leg_h],
                pos=[sx * (tx - 0.05), sy * (ty - 0.05), leg_h],
                contype=0,
                conaffinity=0,
                **table_kw,
            )
    for name, (x, y) in MARKERS.items():
        wb.add_geom(
            name=f"marker_{name}",
            type=cyl,
            size=[MARKER_DIAMETER / 2, 0.0002, 0],
            pos=[x, y, TABLE_TOP_Z + 0.0002],
            rgba=list(look.marker_rgba),
            contype=0,
            conaffinity=0,
        )
    for arm in ARMS:
        bx, by, bz = ARM_BASES[arm]
        wb.add_geom(
            name=f"{arm}_pedestal",
            type=box,
            size=[0.07, 0.07, bz / 2],
            pos=[bx, by, bz / 2],
            rgba=[0.15, 0.15, 0.16, 1],
            contype=0,
            conaffinity=0,
        )
    cam_pos, cam_r = camera_axes(look)
    cam = wb.add_camera(name="third_view", pos=cam_pos.tolist(), fovy=look.camera_fovy_deg)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = np.r_[cam_r[:, 0], cam_r[:, 1]].tolist()


def configure_options(spec: mujoco.MjSpec, substeps: int = 34, control_hz: float = 15.0) -> None:
    """Physics and render options shared by every scene: implicitfast, elliptic cones, no MSAA/shadows."""
    spec.option.timestep = 1.0 / (control_hz * substeps)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640


def build_rig(spec: mujoco.MjSpec, look: Look | None = None) -> None:
    """Add floor, backdrop, table, markers, both Piper arms with grippers and actuators, lights and the camera."""
    look = look or Look()
    configure_options(spec)
    spec.visual.headlight.ambient = list(look.ambient)
    spec.visual.headlight.diffuse = [0.2, 0.2, 0.2]
    _add_static_scene(spec, look)
    half_yaw = ARM_YAW / 2
    for arm in ARMS:
        frame = spec.worldbody.add_frame(pos=list(ARM_BASES[arm]), quat=[np.cos(half_yaw), 0, 0, np.sin(half_yaw)])
        spec.attach(mujoco.MjSpec.from_string(_arm_xml(look)), frame=frame, prefix=f"{arm}/")


def home_q14() -> np.ndarray:
    """The 14-D ready configuration (both arms at HOME_Q, grippers open 6 cm)."""
    arm = np.r_[HOME_Q, 0.06]
    return np.r_[arm, arm]


@dataclass
class ArmNames:
    """MuJoCo element names of one arm (prefix + local name)."""

    arm: str
    joints: list[str] = field(init=False)
    actuators: list[str] = field(init=False)

    def __post_init__(self) -> None:
        self.joints = [f"{self.arm}/joint{i}" for i in range(1, 7)]
        self.actuators = [f"{self.arm}/a{i}" for i in range(1, 7)] + [f"{self.arm}/gripper"]

    @property
    def tcp(self) -> str:
        return f"{self.arm}/tcp"

    @property
    def base(self) -> str:
        return f"{self.arm}/base_link"
