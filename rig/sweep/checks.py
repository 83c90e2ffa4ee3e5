"""What a sweep refuses, or warns about, before anything moves."""

from __future__ import annotations

from rig.config import ConfigError, Dish, RigConfig, RobotConfig
from rig.robots.select import dish_top_mm

CAMERA_CLEARANCE_MM = 50.0  # closest the lens may come to the top of the dish


def check_geometry(cfg: RigConfig, dish: Dish, robot: RobotConfig, tilt: bool) -> None:
    """Refuse a sweep whose lowest camera position would hit (or nearly touch) the dish."""
    tilt_deg = cfg.tilt.sweep_max_deg if (tilt and cfg.tilt is not None) else 0.0
    top = dish_top_mm(dish, robot.kind, tilt, tilt_deg)
    lowest = cfg.guide.height_at_zero_mm + cfg.guide.sweep_min_mm
    if lowest - top < CAMERA_CLEARANCE_MM:
        raise ConfigError(
            cfg.path,
            "guide.height_at_zero_mm",
            f"the camera at its lowest ({cfg.guide.height_at_zero_mm:g} + sweep_min_mm "
            f"{cfg.guide.sweep_min_mm:g} = {lowest:g} mm above the platform) must be at least "
            f"{CAMERA_CLEARANCE_MM:g} mm above the top of {dish.name} on the {robot.kind} "
            f"({top:.0f} mm); raise height_at_zero_mm or sweep_min_mm",
        )
    from rig.coverage import spec_from_config

    if not spec_from_config(cfg, dish, robot.kind, tilt).reachable().any():
        raise ConfigError(
            cfg.path,
            "coverage.cells_x",
            f"no field-of-view cell's centre is reachable by {dish.name} on the {robot.kind} "
            "at any camera height band (docs/coverage.md): raise cells_x/cells_y or "
            "height_bands",
        )


def timing_warnings(cfg: RigConfig, guard_ms: float = 2.0, delivery_ms: float = 1.0) -> list[str]:
    """What in the camera and light timing will cost every pair, said up front.

    The sweep requests a switch right after a frame is delivered; it takes effect
    latency_ms later. Unless that lands in the dark gap before an exposure (with the
    labeller's guard), each switch spoils the frame it falls in, and then no clean
    white frame is ever next to a clean UV frame: annotation finds no pairs."""
    c, li = cfg.camera, cfg.lights
    period_ms = 1000.0 / c.fps
    gap_ms = period_ms - c.exposure_ms - c.readout_ms
    phase_ms = (li.latency_ms + delivery_ms) % period_ms
    if phase_ms + guard_ms < gap_ms:
        return []
    return [
        f"{cfg.path}: [lights.latency_ms] a switch takes effect {li.latency_ms:g} ms after it "
        f"is requested, outside the {gap_ms:.1f} ms gap between one frame's readout and the "
        f"next exposure at {c.fps:g} fps: the frame after every switch will be mixed and no "
        "white frame will sit next to a UV frame (no pairs); shorten camera.exposure_ms, "
        "lower camera.fps, or measure the latency again"
    ]
