"""`ProxyRealWorld`: the embedded stand-in for the physical rig, behind the `RobotDriver` interface.

Every episode it draws hidden "true" physics (masses, frictions, drawer effort, towel and cloth properties, a
few millimetres of placement error) from `REALITY`, a distribution no twin is told, and it renders with its own
`REALITY_LOOK` (table texture, colours, lighting, a small camera calibration error) plus sensor noise. Twins
must therefore be approximate, as in the paper.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.world import objects as ob
from vptwin_rt.world.driver import Observation
from vptwin_rt.world.families import Layout
from vptwin_rt.world.rig import Look, home_q14
from vptwin_rt.world.sim import CONTROL_HZ, Simulator

T0_NS = 1_700_000_000_000_000_000  # fixed epoch so the same seed gives the same bytes


@dataclass(frozen=True)
class RealityDistribution:
    """Uniform ranges (lo, hi) of the hidden physics. Deliberately off the catalog's nominal values."""

    placement_error_m: float = 0.006
    cup_mass: tuple[float, float] = (0.030, 0.058)
    cup_friction: tuple[float, float] = (0.9, 1.5)
    cup_wall: tuple[float, float] = (0.0008, 0.0014)
    cube_mass: tuple[float, float] = (0.040, 0.080)
    cube_friction: tuple[float, float] = (1.1, 1.7)
    drawer_static_effort: tuple[float, float] = (1.2, 3.5)
    drawer_damping: tuple[float, float] = (2.5, 6.0)
    drawer_tray_mass: tuple[float, float] = (0.30, 0.50)
    drawer_friction: tuple[float, float] = (0.6, 1.0)
    towel_mass: tuple[float, float] = (0.030, 0.055)
    towel_friction: tuple[float, float] = (0.8, 1.2)
    towel_stiffness_timeconst: tuple[float, float] = (0.006, 0.02)
    towel_height: tuple[float, float] = (0.018, 0.022)
    cloth_mass: tuple[float, float] = (0.003, 0.006)
    cloth_friction: tuple[float, float] = (0.5, 0.8)
    cloth_stiffness_timeconst: tuple[float, float] = (0.006, 0.02)


    def with_gap(self, g: float) -> RealityDistribution:
        """The sim-to-real gap scaled by `g`: each hidden range [lo, hi] around the twin's nominal n becomes
        [n + g (lo - n), n + g (hi - n)], clipped to `PHYSICAL_BOUNDS`, and the placement error g x its own.
        g = 1 is this distribution itself (the same object, so recordings stay byte-identical); g = 0 is the
        twin's nominal physics with no placement error. The look and the sensor model do not scale."""
        if not np.isfinite(g) or g < 0:
            raise VPTwinError(f"--gap must be a finite number >= 0, got {g}")
        if g == 1.0:
            return self
        changes: dict[str, object] = {"placement_error_m": g * self.placement_error_m}
        for name, (lo, hi) in PHYSICAL_BOUNDS.items():
            n, (a, b) = NOMINAL[name], getattr(self, name)
            changes[name] = (float(np.clip(n + g * (a - n), lo, hi)), float(np.clip(n + g * (b - n), lo, hi)))
        return dataclasses.replace(self, **changes)


def _default(cls, name: str) -> float:
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


# The twin's catalog value of every hidden quantity (the centre the gap scale stretches the ranges around).
NOMINAL: dict[str, float] = {
    "cup_mass": _default(ob.Cup, "mass"), "cup_friction": _default(ob.Cup, "friction"),
    "cup_wall": _default(ob.Cup, "wall_thickness"),
    "cube_mass": _default(ob.Cube, "mass"), "cube_friction": _default(ob.Cube, "friction"),
    "drawer_static_effort": _default(ob.Drawer, "static_effort"), "drawer_damping": _default(ob.Drawer, "damping"),
    "drawer_tray_mass": _default(ob.Drawer, "tray_mass"), "drawer_friction": _default(ob.Drawer, "friction"),
    "towel_mass": _default(ob.TowelPack, "mass"), "towel_friction": _default(ob.TowelPack, "friction"),
    "towel_stiffness_timeconst": _default(ob.TowelPack, "stiffness_timeconst"),
    "towel_height": _default(ob.TowelPack, "size")[2],
    "cloth_mass": _default(ob.ClothSheet, "mass"), "cloth_friction": _default(ob.ClothSheet, "friction"),
    "cloth_stiffness_timeconst": _default(ob.ClothSheet, "stiffness_timeconst"),
}
# What a scaled range may not cross: positive masses, frictions MuJoCo can hold an object with, a cup wall the
# contact shell can be built from, soft-contact time constants above twice the ~2 ms physics step (1/510 s), a
# towel that stays a pack.
PHYSICAL_BOUNDS: dict[str, tuple[float, float]] = {
    "cup_mass": (0.005, 0.5), "cup_friction": (0.1, 3.0), "cup_wall": (0.0003, 0.004),
    "cube_mass": (0.005, 0.5), "cube_friction": (0.1, 3.0),
    "drawer_static_effort": (0.0, 20.0), "drawer_damping": (0.0, 40.0), "drawer_tray_mass": (0.05, 3.0),
    "drawer_friction": (0.1, 3.0),
    "towel_mass": (0.005, 0.5), "towel_friction": (0.1, 3.0), "towel_stiffness_timeconst": (0.004, 0.1),
    "towel_height": (0.008, 0.04),
    "cloth_mass": (0.0005, 0.05), "cloth_friction": (0.1, 3.0), "cloth_stiffness_timeconst": (0.004, 0.1),
}
if set(NOMINAL) != set(PHYSICAL_BOUNDS) or set(NOMINAL) | {"placement_error_m"} != {
        f.name for f in dataclasses.fields(RealityDistribution)}:
    raise ImportError("proxy_real: NOMINAL and PHYSICAL_BOUNDS must name every hidden range of RealityDistribution")

REALITY = RealityDistribution()

REALITY_LOOK = Look(
    table_rgba=(0.66, 0.52, 0.37, 1.0),
    table_texture="noise",
    table_texture_rgb2=(0.55, 0.42, 0.30),
    floor_rgba=(0.30, 0.29, 0.28, 1.0),
    backdrop_rgba=(0.02, 0.02, 0.02, 1.0),
    arm_rgba=(0.88, 0.88, 0.90, 1.0),
    gripper_rgba=(0.08, 0.08, 0.09, 1.0),
    marker_rgba=(0.90, 0.12, 0.10, 1.0),
    object_tint=(1.05, 0.97, 0.93),
    light_pos=(0.15, -0.35, 2.0),
    light_diffuse=(0.85, 0.82, 0.78),
    fill_light_diffuse=(0.25, 0.27, 0.30),
    ambient=(0.28, 0.27, 0.25),
    camera_offset_pos=(0.004, -0.003, 0.005),
    camera_offset_rpy_deg=(0.4, -0.6, 0.3),
)


@dataclass(frozen=True)
class SensorModel:
    """Camera noise: per-episode gain and colour cast, per-pixel Gaussian read noise (in 0..255 units)."""

    read_noise_std: float = 2.0
    gain_range: tuple[float, float] = (0.96, 1.04)
    cast_std: float = 0.015


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(*lo_hi))


def sample_true_objects(
    layout: Layout, rng: np.random.Generator, dist: RealityDistribution = REALITY
) -> list[ob.SceneObject]:
    """The layout's objects with hidden true physics and placement error drawn from `dist`."""
    out: list[ob.SceneObject] = []
    shared_offset = None  # cup and cloth move together (the cloth covers the cup)
    for obj in layout.objects:
        angle = rng.uniform(0, 2 * np.pi)
        radius = dist.placement_error_m * np.sqrt(rng.uniform())
        offset = np.array([np.cos(angle), np.sin(angle)]) * radius
        if isinstance(obj, ob.ClothSheet) and shared_offset is not None:
            offset = shared_offset + rng.normal(0, 0.003, 2)
        if isinstance(obj, ob.Cup):
            shared_offset = offset
        pos = tuple((np.asarray(obj.pos) + offset).tolist())
        if isinstance(obj, ob.Cup):
            new = dataclasses.replace(
                obj,
                pos=pos,
                yaw=float(rng.uniform(-np.pi, np.pi)),
                mass=_u(rng, dist.cup_mass),
                friction=_u(rng, dist.cup_friction),
                wall_thickness=_u(rng, dist.cup_wall),
            )
        elif isinstance(obj, ob.Cube):
            new = dataclasses.replace(
                obj,
                pos=pos,
                yaw=float(rng.uniform(-0.15, 0.15)),
                mass=_u(rng, dist.cube_mass),
                friction=_u(rng, dist.cube_friction),
            )
        elif isinstance(obj, ob.Drawer):  # fixed to the table: no placement error
            new = dataclasses.replace(
                obj,
                static_effort=_u(rng, dist.drawer_static_effort),
                damping=_u(rng, dist.drawer_damping),
                tray_mass=_u(rng, dist.drawer_tray_mass),
                friction=_u(rng, dist.drawer_friction),
            )
        elif isinstance(obj, ob.TowelPack):
            size = (obj.size[0], obj.size[1], _u(rng, dist.towel_height))
            new = dataclasses.replace(
                obj,
                pos=pos,
                size=size,
                mass=_u(rng, dist.towel_mass),
                friction=_u(rng, dist.towel_friction),
                stiffness_timeconst=_u(rng, dist.towel_stiffness_timeconst),
            )
        elif isinstance(obj, ob.ClothSheet):
            new = dataclasses.replace(
                obj,
                pos=pos,
                mass=_u(rng, dist.cloth_mass),
                friction=_u(rng, dist.cloth_friction),
                stiffness_timeconst=_u(rng, dist.cloth_stiffness_timeconst),
            )
        else:
            raise TypeError(type(obj).__name__)
        out.append(new)
    return out


class ProxyRealWorld:
    """The default "real" robot: MuJoCo with hidden physics, a distinct look and a noisy camera."""

    def __init__(
        self,
        size: tuple[int, int] = (128, 128),
        look: Look = REALITY_LOOK,
        reality: RealityDistribution = REALITY,
        sensor: SensorModel = SensorModel(),
        gap: float = 1.0,
    ):
        """`gap`: the sim-to-real gap scale applied to `reality` (`RealityDistribution.with_gap`)."""
        self.size = size
        self.look = look
        self.gap = gap
        self.reality = reality.with_gap(gap)
        self.sensor = sensor
        self.sim: Simulator | None = None
        self.true_objects: list[ob.SceneObject] = []
        self._rng = np.random.default_rng(0)
        self._gain = np.ones(3)
        self._tick = 0

    def reset(self, layout: Layout, seed: int | None = None) -> Observation:
        """Build the episode's world (hidden physics drawn from `seed`), arms at home; returns the first tick."""
        rng = np.random.default_rng([0x5EA1, 0 if seed is None else seed])
        self.true_objects = sample_true_objects(layout, rng, self.reality)
        self.close()
        self.sim = Simulator.from_objects(self.true_objects, self.look, self.size)
        self.sim.reset(home_q14())
        self._rng = np.random.default_rng(rng.integers(2**63))
        self._gain = _u(self._rng, self.sensor.gain_range) * (1 + self._rng.normal(0, self.sensor.cast_std, 3))
        self._tick = 0
        return self._observe()

    def step(self, action14: np.ndarray) -> Observation:
        if self.sim is None:
            raise RuntimeError("reset() the world before stepping it")
        self.sim.step(action14)
        self._tick += 1
        return self._observe()

    def _observe(self) -> Observation:
        frame = self.sim.render().astype(np.float32) * self._gain
        frame += self._rng.normal(0, self.sensor.read_noise_std, frame.shape)
        t_ns = T0_NS + int(round(self._tick * 1e9 / CONTROL_HZ))
        return Observation(
            np.clip(np.rint(frame), 0, 255).astype(np.uint8), self.sim.joint_state(), t_ns, self.sim.object_poses()
        )

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None
