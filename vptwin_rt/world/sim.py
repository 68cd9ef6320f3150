"""`Simulator`: MjModel/MjData behind the 15 Hz, 14-D action interface, with third-view rendering.

Actions and joint states use the project's joint order: left_joint1..6, left_gripper, right_joint1..6,
right_gripper (radians; gripper = opening of both fingers in metres). One `step` holds the action as position
targets for `substeps` physics steps (1/15 s in all).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from vptwin_rt.world import rig
from vptwin_rt.world.objects import ClothSheet, Drawer, SceneObject, TowelPack, add_object

CONTROL_HZ = 15.0
JOINT_NAMES: tuple[str, ...] = tuple(
    [f"left_joint{i}" for i in range(1, 7)] + ["left_gripper"]
    + [f"right_joint{i}" for i in range(1, 7)] + ["right_gripper"])


def build_scene(objects: Sequence[SceneObject], look: rig.Look | None = None, substeps: int = 34) -> mujoco.MjSpec:
    """Rig plus objects as one spec (not yet compiled)."""
    look = look or rig.Look()
    spec = mujoco.MjSpec()
    rig.build_rig(spec, look)
    rig.configure_options(spec, substeps=substeps, control_hz=CONTROL_HZ)
    for obj in objects:
        add_object(spec, obj, look)
    return spec


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    return spec.compile()


def _sample_grid(shape: tuple[int, ...], per_axis: int) -> list[int]:
    """Flat flex-vertex indices of an evenly spaced per_axis x per_axis sample (top layer for 3-D grids)."""
    nx, ny = shape[0], shape[1]
    nz = shape[2] if len(shape) > 2 else 1
    xs = np.unique(np.round(np.linspace(0, nx - 1, per_axis)).astype(int))
    ys = np.unique(np.round(np.linspace(0, ny - 1, per_axis)).astype(int))
    return [int((ix * ny + iy) * nz + (nz - 1)) for ix in xs for iy in ys]


class Simulator:
    """A compiled rig scene. Build it from catalog objects (`from_objects`) or from any model that
    `rig.build_rig` + `objects.add_object` produced, with the matching object list."""

    def __init__(self, model: mujoco.MjModel, objects: Sequence[SceneObject], size: tuple[int, int] = (128, 128),
                 settle_s: float = 0.0):
        self.model = model
        self.data = mujoco.MjData(model)
        self.objects = list(objects)
        self.height, self.width = size
        self.substeps = max(1, int(round(1.0 / (CONTROL_HZ * model.opt.timestep))))
        self.settle_s = settle_s
        self._renderer: mujoco.Renderer | None = None
        self._camera_id = model.camera("third_view").id
        self._qadr = []  # per arm: 6 joint qpos addresses + 2 finger addresses
        for arm in rig.ARMS:
            names = [f"{arm}/joint{i}" for i in range(1, 7)] + [f"{arm}/finger_l", f"{arm}/finger_r"]
            self._qadr.append([model.joint(n).qposadr[0] for n in names])
        self._ctrl_ids = [model.actuator(n).id for arm in rig.ARMS for n in rig.ArmNames(arm).actuators]
        self._ctrl_lo = model.actuator_ctrlrange[self._ctrl_ids, 0].copy()
        self._ctrl_hi = model.actuator_ctrlrange[self._ctrl_ids, 1].copy()
        limited = model.actuator_ctrllimited[self._ctrl_ids].astype(bool)
        self._ctrl_lo[~limited], self._ctrl_hi[~limited] = -np.inf, np.inf
        self._pose_spec = self._pose_layout()
        self.frame_index = 0

    @classmethod
    def from_objects(cls, objects: Sequence[SceneObject], look: rig.Look | None = None,
                     size: tuple[int, int] = (128, 128), substeps: int | None = None) -> Simulator:
        deformable = any(isinstance(o, (ClothSheet, TowelPack)) for o in objects)
        cloth = any(isinstance(o, ClothSheet) for o in objects)
        if substeps is None:  # cloth needs no 2 ms steps (sim.md: 4 ms is stable and ~2x faster)
            substeps = 17 if cloth else 34
        settle = 0.8 if cloth else (0.3 if deformable else 0.1)
        return cls(compile_spec(build_scene(objects, look, substeps)), objects, size, settle_s=settle)

    # ---- pose bookkeeping -------------------------------------------------------------------------------------
    def _pose_layout(self) -> list[tuple[str, str, int]]:
        """(reported name, kind, id) for every pose object_poses() reports."""
        out: list[tuple[str, str, int]] = []
        m = self.model
        for obj in self.objects:
            if isinstance(obj, (ClothSheet, TowelPack)):
                fid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, f"{obj.name}/flex")
                out.append((obj.name, "flex_centroid", fid))
                adr = int(m.flex_vertadr[fid])
                per_axis = 7 if isinstance(obj, ClothSheet) else 3
                for k, v in enumerate(_sample_grid(obj.grid, per_axis)):
                    out.append((f"{obj.name}/v{k}", "flex_vertex", adr + v))
            elif isinstance(obj, Drawer):
                out.append((obj.name, "body", m.body(f"{obj.name}/tray").id))
                out.append((f"{obj.name}/cabinet", "body", m.body(f"{obj.name}/cabinet").id))
            else:
                out.append((obj.name, "body", m.body(f"{obj.name}/body").id))
        return out

    @property
    def pose_names(self) -> list[str]:
        return [name for name, _, _ in self._pose_spec]

    def object_poses(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """(names, positions (n, 3) metres, quaternions wxyz (n, 4)); deformables report identity rotations."""
        d = self.data
        n = len(self._pose_spec)
        pos = np.zeros((n, 3))
        quat = np.tile([1.0, 0, 0, 0], (n, 1))
        for i, (_, kind, idx) in enumerate(self._pose_spec):
            if kind == "body":
                pos[i], quat[i] = d.xpos[idx], d.xquat[idx]
            elif kind == "flex_vertex":
                pos[i] = d.flexvert_xpos[idx]
            else:
                adr, num = self.model.flex_vertadr[idx], self.model.flex_vertnum[idx]
                pos[i] = d.flexvert_xpos[adr:adr + num].mean(axis=0)
        return self.pose_names, pos, quat

    def drawer_opening(self, name: str = "drawer") -> float:
        return float(self.data.qpos[self.model.joint(f"{name}/slide").qposadr[0]])

    # ---- control ----------------------------------------------------------------------------------------------
    def reset(self, q0: np.ndarray | None = None) -> None:
        """Arms to q0 (14-D, default `rig.home_q14()`), objects to their catalog poses; deformables settle."""
        q0 = rig.home_q14() if q0 is None else np.asarray(q0, float)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for k, adr in enumerate(self._qadr):
            d.qpos[adr[:6]] = q0[7 * k:7 * k + 6]
            d.qpos[adr[6:]] = q0[7 * k + 6] / 2
        d.ctrl[self._ctrl_ids] = np.clip(q0, self._ctrl_lo, self._ctrl_hi)
        mujoco.mj_forward(m, d)
        if self.settle_s > 0:
            mujoco.mj_step(m, d, nstep=int(round(self.settle_s / m.opt.timestep)))
        self.frame_index = 0

    def step(self, action14: np.ndarray) -> None:
        """Hold `action14` as joint position / gripper-opening targets for 1/15 s."""
        action = np.asarray(action14, float)
        if action.shape != (14,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 14 finite floats, got shape {action.shape}")
        self.data.ctrl[self._ctrl_ids] = np.clip(action, self._ctrl_lo, self._ctrl_hi)
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        self.frame_index += 1

    def joint_state(self) -> np.ndarray:
        d = self.data
        out = []
        for adr in self._qadr:
            out += list(d.qpos[adr[:6]]) + [d.qpos[adr[6]] + d.qpos[adr[7]]]
        return np.asarray(out)

    def tcp_pose(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        site = self.data.site(f"{arm}/tcp")
        return site.xpos.copy(), site.xmat.reshape(3, 3).copy()

    # ---- rendering --------------------------------------------------------------------------------------------
    def render(self) -> np.ndarray:
        """Third-view RGB frame, (H, W, 3) uint8; shadows and MSAA off (5-10x faster on llvmpipe)."""
        if self._renderer is None:
            self.model.vis.quality.offsamples = 0
            self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, self.width)
            self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, self.height)
            _load_llvm_users_in_safe_order()
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        r = self._renderer
        r.update_scene(self.data, camera=self._camera_id)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        return r.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _load_llvm_users_in_safe_order() -> None:
    """Load torch's Triton before MuJoCo's EGL context brings in Mesa's llvmpipe.

    Both carry their own LLVM; when Mesa's is loaded first, the lazy import of Triton (torch pulls it in when an
    optimizer is built) segfaults the process. Loading Triton first is safe in either use order, so a process
    may render scenes and then train a predictor (as `vptwin demo` and user scripts do).
    """
    try:
        import torch._dynamo  # noqa: F401  (imports triton when it is installed)
    except ImportError:
        pass


def nominal_poses(objects: Sequence[SceneObject]) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The object poses of a layout as its catalog places them, at rest (`Simulator.object_poses` after a reset):
    where an operator sets them out, for a robot that measures none."""
    sim = Simulator.from_objects(objects, size=(16, 16))
    try:
        sim.reset()
        return sim.object_poses()
    finally:
        sim.close()
