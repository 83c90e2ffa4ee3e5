"""Write a photo-rig session as an MCAP file, from docs/session-format.md alone.

Uses the `mcap` library's writer directly (not rig.session), so the sessions share
no code with the reader they test. Frames say `light_source: "unknown"` with the
schedule's light, as the format tells other tools to do; `/sim/truth` carries the
truth of every frame (the light that really lit each row, the grasp point, the
dish's box).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from .scene import PhotoRig, Scene

_OBJ = {"type": "object"}


def _schema(w: Writer, name: str) -> int:
    return w.register_schema(name=name, encoding="jsonschema", data=json.dumps(_OBJ).encode())


def write_session(path: Path, scene: Scene, frames: int) -> Path:
    """Record `frames` frames of `scene` to `path` (white on even seq, UV on odd)."""
    rig = PhotoRig(scene)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="photorig")
        ch: dict[str, int] = {}
        for topic, schema in (
            ("/camera/image", "foxglove.CompressedImage"),
            ("/camera/frame", "rig.FrameMeta"),
            ("/guide/state", "rig.GuideState"),
            ("/sim/truth", "rig.SimTruth"),
        ):
            ch[topic] = w.register_channel(
                topic=topic, message_encoding="json", schema_id=_schema(w, schema)
            )
        s = scene
        dish = {
            "name": f"photo-{s.dish}",
            "class_id": "0",
            "shape": "plate",
            "diameter_mm": str(s.dish_diameter_mm),
            "height_mm": "20",
            "weight_g": "100",
            "box_mm": str(s.dish_diameter_mm * 1.05),
            "ink_rgb": ",".join(str(c) for c in s.ink_rgb),
            "keypoints": "grasp",
            "top_diameter_mm": "0",
            "pick_rim_diameter_mm": "0",
        }
        camera = {
            "width": str(s.width),
            "height": str(s.height),
            "fps": str(s.fps),
            "fx": str(s.fx_px),
            "fy": str(s.fx_px),
            "cx": str((s.width - 1) / 2),
            "cy": str((s.height - 1) / 2),
            "height_at_zero_mm": str(s.camera_height_mm),
            "exposure_s": str(round(0.5 / s.fps, 6)),
            "readout_s": str(round(0.4 / s.fps, 6)),
            "light_latency_s": "0.002",
            "lights_every_n_frames": "1",
        }
        session = {
            "software": "photorig",
            "version": "1",
            "format": "1",
            "created_utc": "1970-01-01T00:00:00Z",
            "sim": "true",
            "seed": str(s.seed),
            "robot": "none",
            "robot_kind": "none",
            "tilt": "false",
            "dish": dish["name"],
            "background": s.background,
        }
        w.add_metadata("rig.session", session)
        w.add_metadata("rig.camera", camera)
        w.add_metadata("rig.dish", dish)

        def put(topic: str, t: float, msg: dict[str, Any], seq: int) -> None:
            ns = int(round(t * 1e9))
            w.add_message(
                channel_id=ch[topic],
                log_time=ns,
                publish_time=ns,
                data=json.dumps(msg).encode(),
                sequence=seq,
            )

        for seq in range(frames):
            f = rig.frame(seq)
            ns = int(round(f.t * 1e9))
            put(
                "/guide/state",
                f.t,
                {"t": f.t, "z_mm": 0.0, "camera_height_mm": s.camera_height_mm, "status": "Idle"},
                seq,
            )
            meta = {
                "seq": seq,
                "t": f.t,
                "exposure_s": 0.5 / s.fps,
                "readout_s": 0.4 / s.fps,
                "width": s.width,
                "height": s.height,
                "light": f.light,
                "light_source": "unknown",
                "light_reason": "photorig schedule: white on even frames",
            }
            put("/camera/frame", f.t, meta, seq)
            img = {
                "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
                "frame_id": "camera",
                "data": base64.b64encode(rig.encode(f.image)).decode(),
                "format": "jpeg",
                "seq": seq,
            }
            put("/camera/image", f.t, img, seq)
            put("/sim/truth", f.t, f.truth, seq)
        w.finish()
    return path
