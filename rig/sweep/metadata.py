"""The metadata records a sweep writes once, at the start of its session."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from pathlib import Path

from rig import __version__
from rig.config import Dish, RigConfig, RobotConfig
from rig.coverage import spec_from_config
from rig.session import channels as ch


def _sha256(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def session_metadata(
    cfg: RigConfig, dish: Dish, robot: RobotConfig, sim: bool, seed: int | None, tilt: bool
) -> dict[str, dict[str, object]]:
    intr = cfg.camera.intrinsics()
    return {
        ch.META_SESSION: {
            "software": "rig",
            "version": __version__,
            "format": ch.FORMAT_VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "sim": "true" if sim else "false",
            "seed": seed if seed is not None else "",
            "robot": robot.name,
            "robot_kind": robot.kind,
            "tilt": "true" if tilt else "false",
            "dish": dish.name,
            "background": cfg.sim.background if sim else "",
        },
        ch.META_CAMERA: {
            "width": cfg.camera.width,
            "height": cfg.camera.height,
            "fps": cfg.camera.fps,
            "fx": intr.fx,
            "fy": intr.fy,
            "cx": intr.cx,
            "cy": intr.cy,
            "height_at_zero_mm": cfg.guide.height_at_zero_mm,
            "exposure_s": cfg.camera.exposure_ms / 1e3,
            "readout_s": cfg.camera.readout_ms / 1e3,
            "light_latency_s": cfg.lights.latency_ms / 1e3,
            "lights_every_n_frames": cfg.lights.every_n_frames,
        },
        ch.META_DISH: {
            "name": dish.name,
            "class_id": dish.class_id,
            "shape": dish.shape,
            "diameter_mm": dish.diameter_mm,
            "height_mm": dish.height_mm,
            "weight_g": dish.weight_g,
            "box_mm": dish.box_mm,
            "ink_rgb": ",".join(str(c) for c in dish.ink_rgb),
            "keypoints": dish.keypoints,
            "top_diameter_mm": dish.top_diameter_mm,
            "pick_rim_diameter_mm": dish.pick_rim_diameter_mm,
            # which photo a simulated dish wore, by name and content, never by this machine's path
            "texture": Path(dish.texture).name if dish.texture else "",
            "texture_sha256": _sha256(dish.texture) if dish.texture else "",
        },
        ch.META_CATALOG: {"names": json.dumps({str(k): v for k, v in cfg.catalog.names().items()})},
        ch.META_CONFIG: {"path": cfg.path, "toml": cfg.redacted_toml()},
        ch.META_COVERAGE: dict(spec_from_config(cfg, dish, robot.kind, tilt).to_metadata()),
    }
