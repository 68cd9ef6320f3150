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
# The cloth's contact priority equals the fingers' (rig.py): its own friction then governs cloth-table and
# cloth-cup contacts, while finger-cloth contacts take the larger (finger) friction, so a pressing finger can
# drag the cloth over the cup.
CLOTH_PRIORITY = 1


def _fmt(values) -> str:
    return " ".join(f"{float(v):.7g}" for v in values)


@dataclass
class Cup:
    """Tapered open cup: a base disc plus a ring of wall segments (hollow, so cloth can drape over it)."""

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
    """

    name: str = "drawer"
    pos: tuple[float, float] = (0.0, 0.0)
    width: float = 0.20  # x
    depth: float = 0.20  # y
    height: float = 0.07
    wall: float = 0.004
    cavity_depth: float = 0.055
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
    friction: float = 0.65  # cotton on a table or cup; below the fingers' 1.5, so a pressing finger drags it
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


def cup_xml(cup: Cup, look: Look) -> str:
    rgba = _fmt(look.tint(cup.rgba))
    wall = max(cup.wall_thickness, MIN_COLLISION_WALL)
    base_t = max(cup.base_thickness, 0.002)
    slope = np.arctan2(cup.top_radius - cup.bottom_radius, cup.height)
    slant = cup.height / np.cos(slope)
    mid_r = 0.5 * (cup.top_radius + cup.bottom_radius)
    seg_half_w = np.pi * cup.top_radius / cup.segments * 1.1 + wall / 2  # overlap, so no gaps at the top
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
        pos = (mid_r * np.cos(a), mid_r * np.sin(a), cup.height / 2)
        s.append(
            f'<geom name="wall{i}" type="box" size="{wall / 2} {seg_half_w} {slant / 2}" '
            f'pos="{_fmt(pos)}" quat="{_fmt(q)}" mass="{m_seg}" rgba="{rgba}" condim="4" friction="{fric}"/>'
        )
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
    rgba = _fmt(look.tint(dr.rgba))
    knob = _fmt(look.tint(dr.knob_rgba))
    hx, hy, hz = dr.width / 2, dr.depth / 2, dr.height / 2
    w = dr.wall / 2
    fric = f"{dr.friction} 0.005 0.0001"
    gap = 0.002
    top_t = dr.height - dr.cavity_depth - 2 * dr.wall - gap  # lid thickness above the cavity
    top_t = max(top_t, dr.wall)
    s = [
        f'<body name="cabinet" pos="{dr.pos[0]} {dr.pos[1]} {TABLE_TOP_Z}">',
        f'<geom type="box" size="{hx} {hy} {w}" pos="0 0 {w}" rgba="{rgba}" friction="{fric}"/>',
        f'<geom type="box" size="{hx} {hy} {top_t / 2}" pos="0 0 {dr.height - top_t / 2}" rgba="{rgba}" friction="{fric}"/>',
        f'<geom type="box" size="{w} {hy} {hz}" pos="{hx - w} 0 {hz}" rgba="{rgba}" friction="{fric}"/>',
        f'<geom type="box" size="{w} {hy} {hz}" pos="{-hx + w} 0 {hz}" rgba="{rgba}" friction="{fric}"/>',
        f'<geom type="box" size="{hx} {w} {hz}" pos="0 {hy - w} {hz}" rgba="{rgba}" friction="{fric}"/>',
    ]
    # Tray: fits inside with `gap` clearance; its front panel closes the cabinet's open (-y) face.
    tx = hx - dr.wall - gap
    ty = hy - dr.wall / 2 - gap
    tray_h = dr.height - top_t - dr.wall - 2 * gap
    tz0 = dr.wall + gap  # tray bottom height in the cabinet frame
    front_y = -hy + w
    s += [
        f'<body name="tray" pos="0 {-gap / 2} {tz0}">',
        f'<joint name="slide" type="slide" axis="0 -1 0" range="0 {dr.travel}" '
        f'frictionloss="{dr.static_effort}" damping="{dr.damping}" '
        'solimpfriction="0.99 0.999 0.001" solreffriction="0.004 1"/>',
        f'<inertial pos="0 0 {tray_h / 2}" mass="{dr.tray_mass}" diaginertia="0.003 0.003 0.003"/>',
        f'<geom type="box" size="{tx} {ty - dr.wall} {w}" pos="0 {dr.wall / 2} {w}" rgba="{rgba}" density="0" friction="{fric}"/>',
        f'<geom type="box" size="{hx} {w} {(dr.height - tz0) / 2 - 0.001}" pos="0 {front_y} {(dr.height - tz0) / 2 - 0.001 - 0.0}" '
        f'rgba="{rgba}" density="0" friction="{fric}"/>',
        f'<geom type="box" size="{tx} {w} {tray_h / 2}" pos="0 {ty - w} {tray_h / 2}" rgba="{rgba}" density="0" friction="{fric}"/>',
        f'<geom type="box" size="{w} {ty} {tray_h / 2}" pos="{tx - w} 0 {tray_h / 2}" rgba="{rgba}" density="0" friction="{fric}"/>',
        f'<geom type="box" size="{w} {ty} {tray_h / 2}" pos="{-tx + w} 0 {tray_h / 2}" rgba="{rgba}" density="0" friction="{fric}"/>',
        # knob: a stem with a wider head, sticking out toward the robot at the front's mid height
        f'<geom name="knob_stem" type="cylinder" size="{dr.knob_stem_radius} {dr.knob_length * 0.4}" '
        f'pos="0 {front_y - w - dr.knob_length * 0.4} {hz - tz0}" quat="0.7071068 0.7071068 0 0" rgba="{knob}" '
        f'density="0" friction="1.2 0.01 0.001"/>',
        f'<geom name="knob_head" type="cylinder" size="{dr.knob_radius} {dr.knob_length * 0.1}" '
        f'pos="0 {front_y - w - dr.knob_length * 0.9} {hz - tz0}" quat="0.7071068 0.7071068 0 0" rgba="{knob}" '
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
