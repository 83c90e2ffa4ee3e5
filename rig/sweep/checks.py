"""What a sweep refuses, or warns about, before anything moves."""

from __future__ import annotations

from rig.config import ConfigError, Dish, RigConfig, RobotConfig
from rig.lighting.phase import CameraTiming, gap_advice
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


def timing_warnings(
    cfg: RigConfig,
    guard_ms: float = 2.0,
    delivery_ms: float = 1.0,
    *,
    fps: float | None = None,
    exposure_ms: float | None = None,
    readout_ms: float | None = None,
) -> list[str]:
    """What in the camera and light timing will cost pairs, said up front, for every
    camera. `fps`, `exposure_ms`, `readout_ms` override the config with what an opened
    camera reports.

    Both edges of the dark gap between one frame's readout and the next exposure are
    checked: a switch landing within `guard_ms` of either spoils a frame. With
    `[lights] control = "phase_locked"` every switch is aimed at mid-gap, so only the
    latency jitter can push it out; with "frame_locked" it is requested when a frame
    is delivered and lands `latency_ms` later, wherever that falls."""
    c, li = cfg.camera, cfg.lights
    fps = fps or c.fps
    exposure = c.exposure_ms if exposure_ms is None else exposure_ms
    readout = c.readout_ms if readout_ms is None else readout_ms
    period_ms = 1000.0 / fps
    gap_ms = period_ms - exposure - readout
    out: list[str] = []
    reported = fps != c.fps or exposure != c.exposure_ms or readout != c.readout_ms
    if reported and gap_ms <= 0:
        return [
            f"{cfg.path}: the camera reports {fps:g} fps, exposure {exposure:g} ms and "
            f"readout {readout:g} ms: exposure + readout exceed the {period_ms:.2f} ms "
            "period, so there is no dark gap and every switch mixes a frame; shorten "
            "the exposure or lower the fps on the camera"
        ]
    if gap_ms < 2 * guard_ms:
        out.append(
            f"{cfg.path}: [camera] exposure {exposure:g} ms + readout {readout:g} ms leave a "
            f"{gap_ms:.1f} ms gap at {fps:g} fps, less than twice the labeller's {guard_ms:g} ms "
            f"guard: no switch can be clean; exposure_ms <= "
            f"{max(0.0, period_ms - readout - 2 * guard_ms - 4 * li.jitter_ms):.1f} would fit"
        )
        return out
    if li.control == "phase_locked":
        timing = CameraTiming(period_ms / 1e3, exposure / 1e3, readout / 1e3)
        advice = gap_advice(timing, li.jitter_ms / 1e3, li.every_n_frames)
        if advice is not None:
            out.append(f"{cfg.path}: [lights.jitter_ms] {advice}")
        return out
    # frame-locked: where in the gap the switch lands, from the gap's start
    phase_ms = (li.latency_ms + delivery_ms) % period_ms
    early, late = phase_ms < guard_ms, phase_ms + guard_ms > gap_ms
    if early or late:
        where = (
            f"{phase_ms:.1f} ms after the readout ends, within the {guard_ms:g} ms guard"
            if early
            else f"{phase_ms - gap_ms:.1f} ms into the next exposure"
            if phase_ms < period_ms
            else "inside a frame"
        )
        if late and phase_ms + guard_ms <= gap_ms + 1e-9:
            where = f"within {guard_ms:g} ms of the next exposure"
        out.append(
            f'{cfg.path}: [lights.latency_ms] with control = "frame_locked" a switch takes '
            f"effect {li.latency_ms:g} ms after it is requested, {where}, outside the "
            f"{gap_ms:.1f} ms gap between one frame's readout and the next exposure at "
            f"{fps:g} fps: the frame after every switch will be mixed and no white frame "
            'will sit next to a UV frame (no pairs); use control = "phase_locked", '
            "shorten camera.exposure_ms, lower camera.fps, or measure the latency again "
            "(rig lights calibrate)"
        )
    return out


def reported_timing(camera: object) -> dict[str, float]:
    """What an opened camera says about its own timing, where it says anything: the
    fps and exposure an OpenCV/V4L2 driver read back after they were asked for
    (`controls`), as keyword arguments for `timing_warnings`."""
    out: dict[str, float] = {}
    controls = getattr(camera, "controls", None)
    if not isinstance(controls, dict):
        return out
    fps = str(controls.get("fps", ""))
    if "reads " in fps:
        try:
            v = float(fps.rsplit("reads ", 1)[1])
            if v > 0:
                out["fps"] = v
        except ValueError:
            pass
    exp = str(controls.get("exposure", ""))
    if "reads back " in exp:
        try:
            v = float(exp.rsplit("reads back ", 1)[1]) / 10.0  # V4L2 counts 100 µs
            if v > 0:
                out["exposure_ms"] = v
        except ValueError:
            pass
    return out
