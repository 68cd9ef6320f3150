"""The Foxglove layout in docs/ names our topics as the registry spells them, every panel it places is
configured, and the logs it opens carry the Foxglove schemas its panels display (RawImage rgb8, JointStates)."""

from __future__ import annotations

import json
import re

from replay.log import open_log
from schemas import topics
from tests.conftest import REPO, write_episode

LAYOUT = REPO / "docs" / "foxglove" / "vptwin_layout.json"


def _panels(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def _topics_and_joints(config: dict) -> tuple[set[str], set[str]]:
    found, joints = set(), set()
    for panel, settings in config.items():
        if panel.startswith("Image!"):
            found.add(settings["imageMode"]["imageTopic"])
        elif panel.startswith("Plot!"):
            for path in settings["paths"]:
                topic, rest = re.match(r"^(/[^.]+)\.(.*)$", path["value"]).groups()
                found.add(topic)
                joints.update(re.findall(r'name=="([^"]+)"', rest))
        elif panel.startswith("RawMessages!"):
            found.add(settings["topicPath"])
    return found, joints


def test_layout_uses_registry_topics_and_joint_names():
    layout = json.loads(LAYOUT.read_text())
    config = layout["configById"]
    placed = _panels(layout["layout"])
    for tab in (p for p in placed if p.startswith("Tab!")):
        placed += [t["layout"] for t in config[tab]["tabs"]]
    assert set(placed) == set(config), "every placed panel configured, every configured panel placed"
    found, joints = _topics_and_joints(config)
    assert all(topics.classify(t) is not None for t in found), found
    assert {topics.CAMERA.name, topics.ACTION.name, topics.JOINT_STATE.name, topics.VERDICT.name,
            topics.TRIAL_OUTCOME.name, topics.seed_camera(0).name, topics.prediction_camera("vptwin").name} <= found
    assert joints == set(topics.JOINT_NAMES)


def test_logs_carry_the_schemas_the_panels_display(tmp_path):
    log_path = write_episode(tmp_path / "ep.mcap", n=3, seeds=1)
    with open_log(log_path) as log:
        assert log.schema_name(topics.CAMERA.name) == "foxglove.RawImage"
        assert log.schema_name(topics.seed_camera(0).name) == "foxglove.RawImage"
        assert log.schema_name(topics.ACTION.name) == "foxglove.JointStates"
        _, msg = next((t, m) for _, t, m in log.messages([topics.CAMERA.name]))
        assert msg.encoding == "rgb8"  # an encoding Foxglove's Image panel decodes
        _, states = next((t, m) for _, t, m in log.messages([topics.JOINT_STATE.name]))
        assert [j.name for j in states.joints] == list(topics.JOINT_NAMES)  # what the plot filters select
