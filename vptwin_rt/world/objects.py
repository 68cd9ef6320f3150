"""The object catalog: cup, cube, drawer, folded towel pack, cloth sheet — dataclasses whose fields fully
determine their geometry and physics, and `add_object(spec, obj, look)` that puts one into an `MjSpec`.

Catalog defaults follow the paper's Table `tab:task_placements` (human-checked dimensions, nominal masses). The
proxy-real world and the twins build the same dataclasses with their own parameter values; nothing else changes
the physics. Positions are world coordinates of the object's footprint centre on the table top (z is ignored
for table objects; the cloth is dropped from `drop_height` over it).

MuJoCo element names are prefixed with "<name>/": `cup/body`, `cube/body`, `drawer/cabinet`, `drawer/tray`,
`drawer/slide` (joint), `towel/flex`, `cloth/flex`. Pose names reported by `Simulator.object_poses()`: rigid
objects as `<name>`; the drawer as `<name>` (the sliding tray) and `<name>/cabinet`; deformables as `<name>`
(vertex centroid) plus `<name>/v<k>` sample vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from vptwin_rt.world.rig import TABLE_TOP_Z, Look

RGBA = tuple[float, float, float, float]
COLORS: dict[str, RGBA] = {
    "green": (0.15, 0.65, 0.25, 1.0),
    "blue": (0.15, 0.30, 0.80, 1.0),
    "red": (0.85, 0.12, 0.10, 1.0),
    "white": (0.93, 0.93, 0.92, 1.0),
    "towel_blue": (0.20, 0.40, 0.85, 1.0),
    "drawer_white": (0.92, 0.92, 0.90, 1.0),
    "knob_yellow": (0.95, 0.80, 0.10, 1.0),
}
# Thin walls collide with at least this thickness: softer contacts would let fingers or cloth tunnel through.
MIN_COLLISION_WALL = 0.003
# The thinnest cup wall any table samples (Appendix: catalog clip [0.3, 1.5] mm, VLM 0.30 - 1.30 mm). A cup's
# collision shell is its wall padded inward by MIN_COLLISION_WALL - THINNEST_CUP_WALL, so it is never thinner than
# MIN_COLLISION_WALL and every sampled millimetre still moves it; its outer face is the visual wall's outer face.
THINNEST_CUP_WALL = 0.0003
CUP_COLLISION_PAD = MIN_COLLISION_WALL - THINNEST_CUP_WALL
# Visual-only geoms (no contact, no mass) are in group 1; collision-only shells in group 3, which renders hide.
VISUAL_GROUP = 1
COLLISION_GROUP = 3
# The rig table's sliding friction (rig.py). PhysX, the paper's simulator, combines two materials' coefficients
# by their average (its default combine mode); MuJoCo takes the higher-priority geom's. The cloth outranks the
# table and the cup, so a paper-scale cloth friction mu acts in MuJoCo as the PhysX average against the table.
TABLE_FRICTION = 0.8
# Catalog cloth friction on the paper's (PhysX material) scale: the centre of Table tab:physics_ranges' mild
# interval 1.4 - 2.0 (the nominal seed 0 sits where seeds 1-3 sample).
CLOTH_FRICTION_NOMINAL = 1.7
# The cloth's contact priority equals the fingers' (rig.py): its own friction then governs cloth-table and
# cloth-cup contacts, while finger-cloth contacts take the larger (finger) friction, so a pressing finger can
# drag the cloth over the cup.
CLOTH_PRIORITY = 1


def cloth_contact_friction(paper_friction: float) -> float:
    """MuJoCo sliding friction of a cloth whose paper-scale (PhysX material) friction is `paper_friction`:
    the PhysX average against the table, (mu + TABLE_FRICTION) / 2."""
    return 0.5 * (float(paper_friction) + TABLE_FRICTION)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.7g}" for v in values)


@dataclass
class Cup:
    """Tapered open cup: a base disc plus a ring of wall segments (hollow, so cloth can drape over it).

    `wall_thickness` is the visual wall (group 1, no contact); the contact shell (group 3, hidden, carries the
    mass) shares its outer face and is `wall_thickness + CUP_COLLISION_PAD` thick (see `cup_collision_wall`)."""

    name: str = "cup"
    pos: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    height: float = 0.10
    bottom_radius: float = 0.025
    top_radius: float = 0.035
    wall_thickness: float = 0.001
    base_thickness: float = 0.002
    mass: float = 0.040
    friction: float = 1.2
    segments: int = 16
    rgba: RGBA = COLORS["green"]


@dataclass
class Cube:
    name: str = "cube"
    pos: tuple[float, float] = (0.2, 0.0)
    yaw: float = 0.0
    edge: float = 0.05
    mass: float = 0.050
    friction: float = 1.5
    rgba: RGBA = COLORS["red"]


@dataclass
class Drawer:
    """Cabinet fixed to the table with a tray on a prismatic joint; the front (and its knob) faces the robot (-y).

    Joint `<name>/slide`: q = opening in metres, 0 (closed) .. travel. `static_effort` is the joint's Coulomb
    friction (MuJoCo frictionloss, N) and `damping` its viscous damping (N s/m).

    Geometry (Table tab:vlm_ranges' drawer rows; `drawer_xml` builds exactly this): the cabinet is a bottom plate,
    two side walls and a back wall `outer_wall` thick and a lid on top; `cavity_depth` is the cabinet's interior
    height from the bottom plate to the lid's underside (at most height - 2 outer_wall; the lid takes the rest).
    The tray is the cabinet's interior shrunk by `side_gap` at the sides and back, `bottom_gap` below and
    `lid_well` (the headroom between the tray's rim and the lid) above; its floor, side and back walls are `wall`
    thick and its front panel, flush with the cabinet's front, is `front` thick. The catalog values reproduce the
    catalog drawer's human-checked 20 x 20 x 7 cm box with a 4 mm shell and 2 mm clearances.
    """

    name: str = "drawer"
    pos: tuple[float, float] = (0.0, 0.0)
    width: float = 0.20  # x
    depth: float = 0.20  # y
    height: float = 0.07
    wall: float = 0.004  # tray wall (floor, sides, back)
    cavity_depth: float = 0.061  # cabinet interior height under the lid
    outer_wall: float = 0.004  # cabinet bottom plate, side and back walls
    lid_well: float = 0.002  # tray rim to lid underside
    side_gap: float = 0.002  # tray to cabinet side / back walls
    bottom_gap: float = 0.002  # tray floor to cabinet bottom plate
    front: float = 0.004  # tray front panel thickness (y)
    travel: float = 0.15
    static_effort: float = 2.0
    damping: float = 4.0
    tray_mass: float = 0.40
    friction: float = 0.85
    knob_radius: float = 0.014
    knob_stem_radius: float = 0.007
    knob_length: float = 0.03
    rgba: RGBA = COLORS["drawer_white"]
    knob_rgba: RGBA = COLORS["knob_yellow"]

    def cavity(self) -> float:
        """The cabinet's interior height actually built: `cavity_depth`, at most height - 2 outer_wall."""
        return min(self.cavity_depth, self.height - 2 * self.outer_wall)

    def floor_top(self) -> float:
        """Height of the tray floor's top surface above the table."""
        return self.outer_wall + self.bottom_gap + self.wall

    def knob_world(self, opening: float = 0.0) -> np.ndarray:
        """World position of the knob stem's middle (the grasp point) at a given opening."""
        stem_y = self.pos[1] - self.depth / 2 - self.knob_length * 0.4 - opening
        return np.array([self.pos[0], stem_y, TABLE_TOP_Z + self.height * 0.5])


@dataclass
class TowelPack:
    """Folded towel: a 3-D trilinear flex block; stiffness as the strain-equality time constant (smaller = stiffer)."""

    name: str = "towel"
    pos: tuple[float, float] = (0.0, 0.0)
    size: tuple[float, float, float] = (0.15, 0.15, 0.02)
    mass: float = 0.040
    friction: float = 1.0
    stiffness_timeconst: float = 0.01
    damping_ratio: float = 1.0
    grid: tuple[int, int, int] = (5, 5, 2)
    rgba: RGBA = COLORS["towel_blue"]


@dataclass
class ClothSheet:
    """Thin cloth as a 2-D flex grid held by edge equalities; `thickness` is the collision thickness."""

    name: str = "cloth"
    pos: tuple[float, float] = (0.0, 0.0)
    size: tuple[float, float] = (0.50, 0.53)
    thickness: float = 0.006  # twice the vertex radius; >= the cup's collision wall or the cloth tunnels
    mass: float = 0.004
    # MuJoCo coefficient (`cloth_contact_friction` of the paper-scale nominal 1.7 = 1.25): below the fingers' 1.5,
    # so a pressing finger drags the cloth over the table and the cup
    friction: float = 0.5 * (CLOTH_FRICTION_NOMINAL + TABLE_FRICTION)
    stiffness_timeconst: float = 0.01
    damping_ratio: float = 1.0
    grid: tuple[int, int] = (11, 12)
    drop_height: float = 0.115  # above the table top
    rgba: RGBA = COLORS["white"]


SceneObject = Cup | Cube | Drawer | TowelPack | ClothSheet


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))


def _quat_mul(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def cup_collision_wall(cup: Cup) -> float:
    """Thickness of the cup's contact shell: the sampled wall plus CUP_COLLISION_PAD (>= MIN_COLLISION_WALL for
    every wall the tables sample), so each sampled millimetre of wall moves the shell's inner face by one."""
    return max(cup.wall_thickness + CUP_COLLISION_PAD, MIN_COLLISION_WALL)


def cup_xml(cup: Cup, look: Look) -> str:
    rgba = _fmt(look.tint(cup.rgba))
    wall = cup.wall_thickness  # what the camera sees
    shell = cup_collision_wall(cup)  # what contacts: same outer face, padded inward
    base_t = max(cup.base_thickness, 0.002)
    slope = np.arctan2(cup.top_radius - cup.bottom_radius, cup.height)
    slant = cup.height / np.cos(slope)
    mid_r = 0.5 * (cup.top_radius + cup.bottom_radius)
    inward = (shell - wall) / 2  # shell centre sits this far inside the visual wall's mid-surface (along the normal)
    m_base = cup.mass * 0.2
    m_seg = cup.mass * 0.8 / cup.segments
    fric = f"{cup.friction} 0.01 0.001"
    s = [
        f'<body name="body" pos="{cup.pos[0]} {cup.pos[1]} {TABLE_TOP_Z}" quat="{_fmt(_yaw_quat(cup.yaw))}">',
        '<freejoint name="free"/>',
        f'<geom name="base" type="cylinder" size="{cup.bottom_radius + wall / 2} {base_t / 2}" '
        f'pos="0 0 {base_t / 2}" mass="{m_base}" rgba="{rgba}" condim="4" friction="{fric}"/>',
    ]
    for i in range(cup.segments):
        a = 2 * np.pi * i / cup.segments
        # turn about z to the segment's azimuth, then lean outward about the local tangent (y) axis
        q = _quat_mul(_yaw_quat(a), (np.cos(slope / 2), 0.0, np.sin(slope / 2), 0.0))
        pos = np.array([mid_r * np.cos(a), mid_r * np.sin(a), cup.height / 2])
        normal = np.array([np.cos(a) * np.cos(slope), np.sin(a) * np.cos(slope), -np.sin(slope)])  # outward
        for name, t, p, extra in (
            (f"wall{i}", shell, pos - inward * normal,
             f'mass="{m_seg}" group="{COLLISION_GROUP}" condim="4" friction="{fric}"'),
            (f"wall{i}_visual", wall, pos, f'density="0" group="{VISUAL_GROUP}" contype="0" conaffinity="0"'),
        ):
            half_w = np.pi * cup.top_radius / cup.segments * 1.1 + t / 2  # overlap, so no gaps at the top
            s.append(f'<geom name="{name}" type="box" size="{t / 2} {half_w} {slant / 2}" '
                     f'pos="{_fmt(p)}" quat="{_fmt(q)}" rgba="{rgba}" {extra}/>')
    s.append("</body>")
    return "\n".join(s)


def cube_xml(cube: Cube, look: Look) -> str:
    h = cube.edge / 2
    return (
        f'<body name="body" pos="{cube.pos[0]} {cube.pos[1]} {TABLE_TOP_Z + h}" '
        f'quat="{_fmt(_yaw_quat(cube.yaw))}"><freejoint name="free"/>'
        f'<geom name="geom" type="box" size="{h} {h} {h}" mass="{cube.mass}" '
        f'rgba="{_fmt(look.tint(cube.rgba))}" condim="4" friction="{cube.friction} 0.01 0.001"/></body>'
    )


def drawer_xml(dr: Drawer, look: Look) -> str:
    """Cabinet and sliding tray as the `Drawer` docstring lays them out (all sizes are the dataclass's fields)."""
    rgba = _fmt(look.tint(dr.rgba))
    knob = _fmt(look.tint(dr.knob_rgba))
    hx, hy, hz = dr.width / 2, dr.depth / 2, dr.height / 2
    ow, tw = dr.outer_wall, dr.wall
    fric = f"{dr.friction} 0.005 0.0001"
    cavity = dr.cavity()
    lid_t = dr.height - ow - cavity

    def box(name: str, half, pos, extra: str = "") -> str:
        return (f'<geom name="{name}" type="box" size="{_fmt(half)}" pos="{_fmt(pos)}" rgba="{rgba}" '
                f'friction="{fric}" {extra}/>')

    s = [
        f'<body name="cabinet" pos="{dr.pos[0]} {dr.pos[1]} {TABLE_TOP_Z}">',
        box("bottom", (hx, hy, ow / 2), (0, 0, ow / 2)),
        box("lid", (hx, hy, lid_t / 2), (0, 0, dr.height - lid_t / 2)),
        box("side_pos_x", (ow / 2, hy, hz), (hx - ow / 2, 0, hz)),
        box("side_neg_x", (ow / 2, hy, hz), (-hx + ow / 2, 0, hz)),
        box("back", (hx, ow / 2, hz), (0, hy - ow / 2, hz)),
    ]
    # Tray (frame: cabinet centre, z at the tray's underside): the cabinet interior less the gaps and the lid well.
    tx = hx - ow - dr.side_gap  # outer half-width
    back_y = hy - ow - dr.side_gap  # outer face of the tray's back wall
    front_back_y = -hy + dr.front  # inner face of the front panel
    tz0 = ow + dr.bottom_gap
    tray_h = max(cavity - dr.bottom_gap - dr.lid_well, 2 * tw)  # floor + walls, up to the rim
    inner_hy = (back_y - front_back_y) / 2  # half-depth between the front panel and the back wall's outer face
    inner_cy = (back_y + front_back_y) / 2
    front_top = dr.height - 0.002 - tz0  # the front panel stops 2 mm under the cabinet's top
    t = 'density="0"'
    s += [
        f'<body name="tray" pos="0 0 {tz0}">',
        f'<joint name="slide" type="slide" axis="0 -1 0" range="0 {dr.travel}" '
        f'frictionloss="{dr.static_effort}" damping="{dr.damping}" '
        'solimpfriction="0.99 0.999 0.001" solreffriction="0.004 1"/>',
        f'<inertial pos="0 0 {tray_h / 2}" mass="{dr.tray_mass}" diaginertia="0.003 0.003 0.003"/>',
        box("tray_floor", (tx, inner_hy, tw / 2), (0, inner_cy, tw / 2), t),
        box("tray_front", (hx, dr.front / 2, front_top / 2), (0, -hy + dr.front / 2, front_top / 2), t),
        box("tray_back", (tx, tw / 2, tray_h / 2), (0, back_y - tw / 2, tray_h / 2), t),
        box("tray_side_pos_x", (tw / 2, inner_hy, tray_h / 2), (tx - tw / 2, inner_cy, tray_h / 2), t),
        box("tray_side_neg_x", (tw / 2, inner_hy, tray_h / 2), (-tx + tw / 2, inner_cy, tray_h / 2), t),
        # knob: a stem with a wider head, sticking out toward the robot at the front's mid height
        f'<geom name="knob_stem" type="cylinder" size="{dr.knob_stem_radius} {dr.knob_length * 0.4}" '
        f'pos="0 {-hy - dr.knob_length * 0.4} {hz - tz0}" quat="0.7071068 0.7071068 0 0" rgba="{knob}" '
        f'density="0" friction="1.2 0.01 0.001"/>',
        f'<geom name="knob_head" type="cylinder" size="{dr.knob_radius} {dr.knob_length * 0.1}" '
        f'pos="0 {-hy - dr.knob_length * 0.9} {hz - tz0}" quat="0.7071068 0.7071068 0 0" rgba="{knob}" '
        f'density="0" friction="1.2 0.01 0.001"/>',
        "</body>",
        "</body>",
    ]
    return "\n".join(s)


def towel_xml(t: TowelPack, look: Look) -> str:
    nx, ny, nz = t.grid
    sx, sy, sz = (t.size[0] / (nx - 1), t.size[1] / (ny - 1), (t.size[2] - 0.002) / max(nz - 1, 1))
    return f"""<flexcomp name="flex" type="grid" dim="3" count="{nx} {ny} {nz}" spacing="{sx:.6f} {sy:.6f} {sz:.6f}"
      pos="{t.pos[0]} {t.pos[1]} {TABLE_TOP_Z + t.size[2] / 2 + 0.0005}" mass="{t.mass}" radius="0.001" dof="trilinear"
      rgba="{_fmt(look.tint(t.rgba))}">
  <contact condim="3" solref="0.005 1" solimp=".95 .99 .0001" selfcollide="none" friction="{t.friction} 0.005 0.0001"/>
  <edge equality="strain" solref="{t.stiffness_timeconst} {t.damping_ratio}"/>
</flexcomp>"""


def cloth_xml(c: ClothSheet, look: Look) -> str:
    nx, ny = c.grid
    sx, sy = c.size[0] / (nx - 1), c.size[1] / (ny - 1)
    return f"""<flexcomp name="flex" type="grid" dim="2" count="{nx} {ny} 1" spacing="{sx:.6f} {sy:.6f} 0.01"
      pos="{c.pos[0]} {c.pos[1]} {TABLE_TOP_Z + c.drop_height}" mass="{c.mass}" radius="{c.thickness / 2}"
      rgba="{_fmt(look.tint(c.rgba))}">
  <contact condim="3" priority="{CLOTH_PRIORITY}" solref="0.005 1" solimp=".95 .99 .0001" selfcollide="none" friction="{c.friction} 0.005 0.0001"/>
  <edge equality="true" solref="{c.stiffness_timeconst} {c.damping_ratio}"/>
</flexcomp>"""


_BUILDERS = {Cup: cup_xml, Cube: cube_xml, Drawer: drawer_xml, TowelPack: towel_xml, ClothSheet: cloth_xml}


def object_xml(obj: SceneObject, look: Look) -> str:
    return _BUILDERS[type(obj)](obj, look)


def add_object(spec: mujoco.MjSpec, obj: SceneObject, look: Look | None = None) -> None:
    """Add one catalog object (its bodies, joints, flex) to `spec`; element names start with `obj.name`."""
    look = look or Look()
    if type(obj) not in _BUILDERS:
        raise TypeError(f"not a catalog object: {type(obj).__name__}")
    child = mujoco.MjSpec.from_string(f"<mujoco><worldbody>{object_xml(obj, look)}</worldbody></mujoco>")
    spec.attach(child, frame=spec.worldbody.add_frame(), prefix=f"{obj.name}/")


def is_deformable(obj: SceneObject) -> bool:
    return isinstance(obj, (TowelPack, ClothSheet))
