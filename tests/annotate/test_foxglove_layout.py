"""docs/foxglove-layout.json names only topics and fields rig writes."""

from __future__ import annotations

import json
from pathlib import Path

from rig.annotate.overlays import TRUTH, UV, WHITE
from rig.session import channels as ch

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def _panels(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict)
    return _panels(node["first"]) + _panels(node["second"])


def test_layout_panels_show_the_session_and_the_overlays():
    layout = json.loads(LAYOUT.read_text())
    cfg = layout["configById"]
    assert sorted(_panels(layout["layout"])) == sorted(cfg)
    image = cfg["Image!camera"]["imageMode"]
    assert image["imageTopic"] == ch.IMAGE
    assert image["synchronize"] is True  # each image with the labels of its own timestamp
    assert set(image["annotations"]) == {WHITE, UV, TRUTH}
    assert all(a["visible"] for a in image["annotations"].values())
    paths = [p["value"] for c in cfg.values() for p in c.get("paths", [])]
    assert paths, "plots and state transitions"
    for value in paths:
        topic, fieldname = value.rsplit(".", 1)
        _, schema = ch.SCHEMAS[topic]
        assert fieldname in schema["properties"], value
    assert {ch.ROBOT, ch.GUIDE, ch.TILT} <= {v.rsplit(".", 1)[0] for v in paths}
    assert cfg["RawMessages!events"]["topicPath"] == ch.EVENT
