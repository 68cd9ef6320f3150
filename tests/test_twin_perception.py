"""The offline scene parser on recorded proxy-real episodes: the marker slot of every placement, from pixels only."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from replay import open_log  # noqa: E402
from vptwin_rt.twin import perception as P  # noqa: E402
from vptwin_rt.twin.demo_logs import record_demo, record_still  # noqa: E402
from vptwin_rt.world import rig  # noqa: E402
from vptwin_rt.world.families import FAMILIES  # noqa: E402

SCRIPTED = ("grasp_cup", "open_close_drawer", "place_cube_drawer")
TARGET = {"wipe_table": "towel", "grasp_cup": "cup", "pickup_cup_cloth": "cup", "remove_cloth": "cup",
          "open_close_drawer": "drawer", "place_cube_drawer": "cube"}
MIN_ACCURACY = 0.85  # measured 50/52 (96 %) over 2 variants x 2 seeds of every placement at 64 px


def test_camera_projection_round_trips_and_matches_render():
    cam = P.Camera(64, 64)
    for x, y in rig.MARKERS.values():
        uv = cam.project(np.array([x, y, rig.TABLE_TOP_Z]))
        np.testing.assert_allclose(cam.on_table(uv)[:2], (x, y), atol=1e-9)
        assert 0 <= uv[0] < 64 and 0 <= uv[1] < 64


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("episodes")
    logs = []
    for family, fam in FAMILIES.items():
        for placement in fam.placements:
            for seed in (0, 1):
                path = folder / f"{family}-{placement}-{seed}.mcap"
                maker = record_demo if family in SCRIPTED and seed == 0 else record_still
                logs.append(maker(path, family, placement, fam.variants[seed % len(fam.variants)], seed=seed))
    return logs


def test_parser_finds_the_marker_of_every_placement(recorded):
    parser = P.OfflineSceneParser()
    hits, misses = 0, []
    for path in recorded:
        with open_log(path) as log:
            _, frames = log.frames()
            meta = log.meta
        idx = P.keyframe_indices(len(frames))
        doc = parser.parse({f: frames[i] for f, i in zip(P.KEYFRAMES, idx)}, family_hint=meta.family)
        assert P.validate(doc) == []
        got = doc["vptwin"]["slots"].get(TARGET[meta.family])
        hits += got == meta.placement
        if got != meta.placement:
            misses.append((path.name, got))
    accuracy = hits / len(recorded)
    print(f"marker accuracy {hits}/{len(recorded)} = {accuracy:.0%}; misses {misses}")
    assert accuracy >= MIN_ACCURACY, misses
    placements = {(p.name.split("-")[0], p.name.split("-")[1]) for p in recorded}
    assert len(placements) == sum(len(f.placements) for f in FAMILIES.values())  # every placement was seen


def test_parse_document_shape_and_cover_relation(recorded):
    path = next(p for p in recorded if p.name.startswith("remove_cloth-left"))
    with open_log(path) as log:
        _, frames = log.frames()
    doc = P.OfflineSceneParser().parse({0.0: frames[0]}, family_hint="remove_cloth")
    kinds = doc["vptwin"]["kinds"]
    cloth = next(o for o in doc["objects"] if kinds[o["id"]] == "cloth")
    cup = next(o for o in doc["objects"] if kinds[o["id"]] == "cup")
    assert cloth["softbody"] == "thin_shell" and cup["softbody"] == "none"
    assert {"other_id": cup["id"], "relation": "covering"} in cloth["relations"]
    row = doc["per_image"][0]
    assert cup["id"] in row["present"] and cup["id"] not in row["visible"]  # covered: present, not visible
    for key, value in doc["vptwin"]["estimates"].items():
        assert P.R.VLM_RANGES[key].low <= value <= P.R.VLM_RANGES[key].high


def test_prompts_and_schemas_are_data():
    assert P.PROMPTS["scene_parse"].startswith("Look at these photographs.")
    assert "success.json" in P.PROMPTS["success"]
    assert P.SCHEMAS["scene_parse"]["required"] == ["objects", "per_image"]
    assert P.SCHEMAS["success"]["required"] == ["episodes", "kinds"]
    assert P.validate({"objects": [{"id": "obj_1"}]}) != []
