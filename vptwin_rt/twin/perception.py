"""Scene parsing from real third-view stills: the backend interface and its offline OpenCV default.

A `SceneParser` receives an episode's stills at 0, 20, 40, 60, 70, 80 and 100 % (the paper's keyframes) and the
known camera calibration, and returns a `scene_parse.json` document (prompts/scene_parse.json): objects, their
parts' motion, soft-body kind, relations (covering), plus the `vptwin` extension — the marker slot of each object
(decided from the 0 % still only), its catalog kind and dimension estimates under Table tab:vlm_ranges' keys.

`OfflineSceneParser` does this with OpenCV on the pixels alone: it never reads simulator state. An
OpenAI-compatible VLM backend implements the same `parse()` by sending `PROMPTS["scene_parse"]` with the stills
and validating the fenced JSON against `SCHEMAS["scene_parse"]`; callers do not change.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Protocol

import cv2
import numpy as np

from vptwin_rt.errors import VPTwinError
from vptwin_rt.twin import ranges as R
from vptwin_rt.world import rig

KEYFRAMES = (0.0, 0.2, 0.4, 0.6, 0.7, 0.8, 1.0)


def _load(name: str) -> str:
    return resources.files("vptwin_rt.twin.prompts").joinpath(name).read_text()


PROMPTS: dict[str, str] = {"scene_parse": _load("scene_parse.txt"), "success": _load("success.txt")}
SCHEMAS: dict[str, dict] = {"scene_parse": json.loads(_load("scene_parse.json")),
                            "success": json.loads(_load("success.json"))}


def keyframe_indices(n_frames: int, fractions=KEYFRAMES) -> list[int]:
    return [int(round(f * (n_frames - 1))) for f in fractions]


class SceneParser(Protocol):
    def parse(self, stills: dict[float, np.ndarray], family_hint: str | None = None) -> dict:
        """stills: keyframe fraction -> HxWx3 uint8 RGB. Returns a scene_parse.json document."""
        ...


# ---------------------------------------------------------------------------------------------------------------
# camera model (the rig's nominal calibration: the parser knows nothing of the real camera's small error)
# ---------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    look: rig.Look = field(default_factory=rig.Look)

    @property
    def focal(self) -> float:
        return 0.5 * self.height / np.tan(np.radians(self.look.camera_fovy_deg) / 2)

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> pixel (u, v) (..., 2); v grows downward."""
        pos, rot = rig.camera_axes(self.look)
        pc = (np.asarray(xyz, float) - pos) @ rot  # camera coordinates: x right, y up, z backward
        depth = -pc[..., 2]
        u = self.width / 2 + self.focal * pc[..., 0] / depth
        v = self.height / 2 - self.focal * pc[..., 1] / depth
        return np.stack([u, v], axis=-1)

    def ray(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, rot = rig.camera_axes(self.look)
        u, v = np.asarray(uv, float)
        d_cam = np.array([(u - self.width / 2) / self.focal, -(v - self.height / 2) / self.focal, -1.0])
        return pos, rot @ d_cam

    def on_table(self, uv: np.ndarray, z: float = rig.TABLE_TOP_Z) -> np.ndarray:
        """Back-project a pixel onto the horizontal plane at height z."""
        origin, d = self.ray(uv)
        s = (z - origin[2]) / d[2]
        return origin + s * d

    def height_at(self, uv_top: np.ndarray, xy_plane_y: float) -> float:
        """Height above the table of the point seen at `uv_top` lying in the vertical plane y = xy_plane_y."""
        origin, d = self.ray(uv_top)
        s = (xy_plane_y - origin[1]) / d[1]
        return float(origin[2] + s * d[2] - rig.TABLE_TOP_Z)


# ---------------------------------------------------------------------------------------------------------------
# pixel analysis
# ---------------------------------------------------------------------------------------------------------------
COLOR_NAMES = ("red", "yellow", "green", "blue", "white")


def _hsv(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)  # H 0..180, S, V 0..255


def red_mask(rgb: np.ndarray) -> np.ndarray:
    h, s, v = np.moveaxis(_hsv(rgb), -1, 0)
    return ((h < 8) | (h > 170)) & (s > 140) & (v > 90)


def color_name(rgb_mean: np.ndarray) -> str:
    hsv = _hsv(np.clip(rgb_mean, 0, 255).astype(np.uint8).reshape(1, 1, 3))[0, 0]
    h, s, v = hsv
    if s < 60 and v > 150:
        return "white"
    if h < 10 or h > 165:
        return "red"
    if h < 35:
        return "yellow"
    if h < 90:
        return "green"
    return "blue"


def table_region(cam: Camera) -> np.ndarray:
    """Mask of the tabletop's projection (inset 1 cm)."""
    tx, ty = rig.TABLE_SIZE[0] / 2 - 0.01, rig.TABLE_SIZE[1] / 2 - 0.01
    corners = np.array([[-tx, -ty], [tx, -ty], [tx, ty], [-tx, ty]])
    uv = cam.project(np.c_[corners, np.full(4, rig.TABLE_TOP_Z)])
    mask = np.zeros((cam.height, cam.width), np.uint8)
    cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
    return mask.astype(bool)


def foreground(rgb: np.ndarray, cam: Camera) -> np.ndarray:
    """Pixels that are not bare tabletop (nor a marker), anywhere above the table's footprint in the image.

    Lighting makes the table's brightness vary across the image, so chroma decides: a pixel is an object when
    its (a, b) colour is far from the table's, or when it is much brighter than the table (white objects)."""
    table = table_region(cam)
    lab = cv2.cvtColor(cv2.GaussianBlur(rgb, (3, 3), 0), cv2.COLOR_RGB2LAB).astype(np.float32)
    ref = np.median(lab[table], axis=0)  # the table covers most of its region: the median is its colour
    chroma = np.linalg.norm(lab[..., 1:] - ref[1:], axis=-1)
    brighter = lab[..., 0] - ref[0]
    fg = (chroma > 14.0) | (brighter > 45.0)
    rows = np.flatnonzero(table.any(axis=1))
    allowed = np.zeros_like(table)
    allowed[: rows.max() + 1] = table.any(axis=0)[None, :]
    fg &= allowed
    fg &= cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) > 35  # the backdrop is dark and far: not an object
    # markers are the table's, not objects: small red components (the near marker projects the largest)
    marker_red = red_mask(rgb)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(marker_red.astype(np.uint8), 8)
    limit = 2.5 * max(_marker_areas(cam).values()) + 4
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < limit:
            fg[cv2.dilate((labels == i).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)] = False
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)).astype(bool)
    return fg


def _marker_areas(cam: Camera) -> dict[str, float]:
    r = rig.MARKER_DIAMETER / 2
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    out = {}
    for name, (x, y) in rig.MARKERS.items():
        uv = cam.project(np.c_[x + r * np.cos(ang), y + r * np.sin(ang), np.full(24, rig.TABLE_TOP_Z)])
        out[name] = float(cv2.contourArea(uv.astype(np.float32)))
    return out


def _marker_area(cam: Camera) -> float:
    """Expected pixel area of a marker sticker at the table centre."""
    r = rig.MARKER_DIAMETER / 2
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    uv = cam.project(np.c_[r * np.cos(ang), r * np.sin(ang), np.full(24, rig.TABLE_TOP_Z)])
    return float(cv2.contourArea(uv.astype(np.float32)))


def marker_visibility(rgb: np.ndarray, cam: Camera) -> dict[str, float]:
    """Fraction of each marker's expected sticker pixels that look red (1 = fully visible, 0 = covered)."""
    red = red_mask(rgb)
    out = {}
    r = rig.MARKER_DIAMETER / 2
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    for name, (x, y) in rig.MARKERS.items():
        uv = cam.project(np.c_[x + r * np.cos(ang), y + r * np.sin(ang), np.full(24, rig.TABLE_TOP_Z)])
        mask = np.zeros(red.shape, np.uint8)
        cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))  # tolerate the real camera's calibration error
        area = max(mask.sum(), 1)
        out[name] = float(min(1.0, red[mask.astype(bool)].sum() / max(area * 0.5, 1)))
    return out


@dataclass
class Blob:
    mask: np.ndarray
    area: int
    bbox: tuple[int, int, int, int]  # x, y, w, h
    color: str
    rgb: np.ndarray

    @property
    def bottom_center(self) -> np.ndarray:
        ys, xs = np.nonzero(self.mask)
        bottom = ys.max()
        return np.array([xs[ys >= bottom - 1].mean(), bottom + 0.5])

    @property
    def top(self) -> np.ndarray:
        ys, xs = np.nonzero(self.mask)
        return np.array([xs[ys == ys.min()].mean(), ys.min() - 0.5])


def blobs(rgb: np.ndarray, cam: Camera, min_area: int | None = None) -> list[Blob]:
    fg = foreground(rgb, cam)
    min_area = min_area or max(6, int(3 * _marker_area(cam)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), 8)
    out = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_area:
            continue
        m = labels == i
        mean = rgb[m].reshape(-1, 3).mean(axis=0)
        bbox = tuple(int(v) for v in stats[i, :4])
        out.append(Blob(m, int(stats[i, cv2.CC_STAT_AREA]), bbox, color_name(mean), mean))
    return sorted(out, key=lambda b: -b.area)


def split_colors(blob: Blob, rgb: np.ndarray) -> dict[str, np.ndarray]:
    """Per-colour sub-masks of a blob (a drawer's white body and yellow knob, a cube in front of a drawer)."""
    names = np.array([color_name(p) for p in rgb[blob.mask].reshape(-1, 3)])
    out = {}
    ys, xs = np.nonzero(blob.mask)
    for c in set(names):
        sel = names == c
        if sel.sum() >= 4:
            m = np.zeros_like(blob.mask)
            m[ys[sel], xs[sel]] = True
            out[str(c)] = m
    return out


# ---------------------------------------------------------------------------------------------------------------
# the offline parser
# ---------------------------------------------------------------------------------------------------------------
FAMILY_KINDS = R.FAMILY_OBJECTS


class OfflineSceneParser:
    """OpenCV rules over the stills. `family_hint` (the log's task family) names which catalog kinds to expect;
    without it the parser guesses kinds from colour, size and motion."""

    def parse(self, stills: dict[float, np.ndarray], family_hint: str | None = None) -> dict:
        if 0.0 not in stills:
            raise VPTwinError("scene parse needs the 0 % still")
        first = stills[0.0]
        cam = Camera(first.shape[1], first.shape[0])
        found = blobs(first, cam)
        vis = marker_visibility(first, cam)
        kinds = FAMILY_KINDS.get(family_hint or "", None) or self._guess_kinds(found, first, cam)
        objects, slots, estimates, kind_of = [], {}, {}, {}
        cloth = "cloth" in kinds
        for idx, kind in enumerate(kinds, start=1):
            oid = f"obj_{idx}"
            kind_of[oid] = kind
            blob = self._blob_for(kind, found, first)
            slot = self._slot(kind, blob, cam, first, vis, cloth)
            if slot:
                slots[kind] = slot
            estimates.update(self._estimates(kind, blob, cam, slot, first))
            objects.append(self._describe(oid, kind, blob, stills, cam))
        if cloth and "cup" in kinds:  # the cloth covers the cup: relations both ways
            cup_id = next(o for o, k in kind_of.items() if k == "cup")
            cloth_id = next(o for o, k in kind_of.items() if k == "cloth")
            for o in objects:
                if o["id"] == cloth_id:
                    o["relations"].append({"other_id": cup_id, "relation": "covering"})
                if o["id"] == cup_id:
                    o["relations"].append({"other_id": cloth_id, "relation": "covered_by"})
        if "cube" in kinds and "drawer" in kinds:
            pass  # the cube starts beside the drawer; 'inside' only holds later
        visible = [o["id"] for o in objects if not (cloth and kind_of[o["id"]] == "cup")]
        return {
            "objects": objects,
            "per_image": [{"image": 1, "visible": visible, "present": [o["id"] for o in objects]}],
            "vptwin": {"slots": slots, "kinds": kind_of, "estimates": estimates,
                       "marker_visibility": {k: round(v, 3) for k, v in vis.items()}},
        }

    # -- helpers ------------------------------------------------------------------------------------------
    @staticmethod
    def _guess_kinds(found: list[Blob], rgb: np.ndarray, cam: Camera) -> tuple[str, ...]:
        kinds: list[str] = []
        for b in found[:3]:
            sub = split_colors(b, rgb)
            if b.color == "white" and "yellow" in sub:
                kinds.append("drawer")
            elif b.color == "white":
                kinds += ["cloth", "cup"]
            elif b.color == "blue" and b.bbox[2] > 2.2 * b.bbox[3]:
                kinds.append("towel")
            elif b.bbox[3] > 1.2 * b.bbox[2]:
                kinds.append("cup")
            else:
                kinds.append("cube")
        return tuple(dict.fromkeys(kinds)) or ("cup",)

    @staticmethod
    def _blob_for(kind: str, found: list[Blob], rgb: np.ndarray) -> Blob | None:
        if not found:
            return None
        preferred = {"cloth": ("white",), "drawer": ("white",), "cube": ("red", "blue"), "cup": ("green", "blue"),
                     "towel": ("blue",)}[kind]
        matching = [b for b in found if b.color in preferred]
        return matching[0] if matching else found[0]

    @staticmethod
    def _slot(kind: str, blob: Blob | None, cam: Camera, rgb: np.ndarray, vis: dict[str, float],
              cloth: bool) -> str:
        if kind == "drawer":
            candidates = ["center"]
        elif cloth:
            candidates = ["left", "center", "right"]
        else:
            candidates = list(rig.MARKERS)
        if blob is None:  # nothing seen: the least visible marker is covered
            return min(candidates, key=lambda n: vis[n])
        if cloth and kind in ("cup", "cloth"):
            # The sheet hangs symmetrically around the cup it covers: its horizontal centre (in metres, at the
            # blob's middle row) is the cup's x. Where the image border cuts the sheet, measure from the other
            # edge with the catalog half-width.
            ys, xs = np.nonzero(blob.mask)
            row = int(np.median(ys))
            cols = xs[ys == row]
            lo_x = cam.on_table(np.array([cols.min(), row + 0.5]))[0]
            hi_x = cam.on_table(np.array([cols.max() + 1, row + 0.5]))[0]
            half = R.VLM_RANGES["cloth.width_cm"].suggested / 200
            if cols.min() <= 0 < cam.width - 1 - cols.max():
                x = hi_x - half
            elif cols.max() >= cam.width - 1 and cols.min() > 0:
                x = lo_x + half
            else:
                x = 0.5 * (lo_x + hi_x)
            return min(candidates, key=lambda n: abs(rig.MARKERS[n][0] - x))
        footprint = cam.on_table(blob.bottom_center)
        half_depth = {"cup": 0.03, "towel": 0.075, "cube": 0.025}.get(kind, 0.03)  # front edge -> centre
        xy = footprint[:2] + np.array([0.0, half_depth])
        dists = {n: float(np.hypot(*(xy - np.asarray(rig.MARKERS[n])))) for n in candidates}
        return min(dists, key=dists.get)

    @staticmethod
    def _estimates(kind: str, blob: Blob | None, cam: Camera, slot: str, rgb: np.ndarray) -> dict[str, float]:
        if blob is None or not slot:
            return {}
        x, y, w, h = blob.bbox
        mx, my = rig.MARKERS[slot]
        # width: the blob's horizontal extent projected at the object's depth
        left = cam.on_table(np.array([x, y + h]))
        right = cam.on_table(np.array([x + w, y + h]))
        width = float(abs(right[0] - left[0]))
        height = cam.height_at(blob.top, my)
        est: dict[str, float] = {}
        if kind == "cup":
            est = {"cup.height_cm": height * 100, "cup.top_radius_cm": width * 50}
        elif kind == "cube":
            est = {"cube.edge_cm": min(width, max(height, 0.0)) * 100 if height > 0 else width * 100}
        elif kind == "towel":
            est = {"towel.width_cm": width * 100, "towel.height_cm": max(height, 0.0) * 100}
        elif kind == "drawer":
            est = {"drawer.width_cm": width * 100, "drawer.height_cm": height * 100}
        elif kind == "cloth":
            est = {"cloth.width_cm": width * 100}
        # An authored value must be plausible: keep it inside the VLM range file's interval.
        return {k: float(np.clip(v, R.VLM_RANGES[k].low, R.VLM_RANGES[k].high)) for k, v in est.items()}

    @staticmethod
    def _describe(oid: str, kind: str, blob: Blob | None, stills: dict[float, np.ndarray], cam: Camera) -> dict:
        motion = "unknown"
        if blob is not None:
            later = [f for f in sorted(stills) if f > 0]
            mask0 = blob.mask
            changes = []
            for f in later:
                fg = foreground(stills[f], cam)
                inter = (fg & mask0).sum() / max(mask0.sum(), 1)
                changes.append(1 - inter)
            moved = max(changes, default=0.0)
            motion = {"drawer": "translates_in_plane", "cloth": "flexes", "towel": "flexes"}.get(
                kind, "lifts_off" if moved > 0.3 else "stays_put")
        parts = [{"id": "part_1", "appearance": f"{blob.color if blob else 'unseen'} {kind} body", "motion": motion}]
        if kind == "drawer":
            parts = [{"id": "part_1", "appearance": "white housing", "motion": "stays_put"},
                     {"id": "part_2", "appearance": "front with yellow knob", "motion": "translates_in_plane"}]
        return {
            "id": oid,
            "appearance": f"{blob.color if blob else 'hidden'} {kind}",
            "parts": parts,
            "softbody": {"cloth": "thin_shell", "towel": "folded_pack"}.get(kind, "none"),
            "relations": [],
            "notes": "" if blob is not None else "not visible at 0 %; present from the episode's later stills",
        }


def validate(doc: dict, schema: str = "scene_parse") -> list[str]:
    """Minimal structural check of a parse against the schema's required keys (no jsonschema dependency)."""
    spec = SCHEMAS[schema]
    problems = [f"missing '{k}'" for k in spec["required"] if k not in doc]
    if schema == "scene_parse":
        item = spec["properties"]["objects"]["items"]
        for o in doc.get("objects", []):
            problems += [f"object {o.get('id')}: missing '{k}'" for k in item["required"] if k not in o]
            if o.get("softbody") not in item["properties"]["softbody"]["enum"]:
                problems.append(f"object {o.get('id')}: bad softbody {o.get('softbody')!r}")
    return problems
