"""rig.toml and the dish catalog → validated, typed, frozen config.

Every error names the file, the key and what was expected, because the person
reading it is standing next to a rig with a config open in an editor.
"""

from __future__ import annotations

import contextlib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.devices import Intrinsics
from rig.robots.coverage import sweep_area
from rig.robots.kinematics import BODY_RADIUS_MM, MAX_SPEED_MM_S


class ConfigError(ValueError):
    def __init__(self, path: Path | str, key: str, message: str) -> None:
        self.path = str(path)
        self.key = key
        super().__init__(f"{path}: [{key}] {message}" if key else f"{path}: {message}")


# --- small validated readers -----------------------------------------------------------------


class _Section:
    """Reads typed values out of one TOML table and remembers which keys it used,
    so unknown keys (typos) can be reported instead of silently ignored."""

    def __init__(self, path: Path, prefix: str, table: Any) -> None:
        if not isinstance(table, Mapping):
            raise ConfigError(path, prefix, f"expected a table, got {type(table).__name__}")
        self.path = path
        self.prefix = prefix
        self.table = table
        self.used: set[str] = set()

    def _key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def has(self, name: str) -> bool:
        return name in self.table

    def raw(self, name: str, default: Any = ...) -> Any:
        self.used.add(name)
        if name not in self.table:
            if default is ...:
                raise ConfigError(self.path, self._key(name), "is required but missing")
            return default
        return self.table[name]

    def text(self, name: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> Any:
        v = self.raw(name, default)
        if v is None and default is None:
            return None
        if not isinstance(v, str):
            raise ConfigError(self.path, self._key(name), f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise ConfigError(
                self.path, self._key(name), f"expected one of {', '.join(choices)}; got {v!r}"
            )
        return v

    def num(
        self,
        name: str,
        default: Any = ...,
        lo: float | None = None,
        hi: float | None = None,
        unit: str = "",
    ) -> Any:
        v = self.raw(name, default)
        if v is None and default is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(self.path, self._key(name), f"expected a number{unit}, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"{lo if lo is not None else '-inf'}..{hi if hi is not None else 'inf'}"
            raise ConfigError(self.path, self._key(name), f"expected {rng}{unit}, got {v!r}")
        return float(v)

    def integer(
        self, name: str, default: Any = ..., lo: int | None = None, hi: int | None = None
    ) -> Any:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(self.path, self._key(name), f"expected an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"{lo}..{hi}" if hi is not None else f"an integer >= {lo}"
            if lo is None:
                rng = f"an integer <= {hi}"
            raise ConfigError(self.path, self._key(name), f"expected {rng}, got {v!r}")
        return v

    def flag(self, name: str, default: Any = ...) -> Any:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise ConfigError(self.path, self._key(name), f"expected true or false, got {v!r}")
        return v

    def rgb(self, name: str, default: Any = ...) -> Any:
        v = self.raw(name, default)
        if isinstance(v, tuple):
            v = list(v)
        if (
            not isinstance(v, list)
            or len(v) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in v)
        ):
            raise ConfigError(
                self.path, self._key(name), f"expected [r, g, b] with integers 0..255, got {v!r}"
            )
        return (v[0], v[1], v[2])

    def sub(self, name: str, required: bool = False) -> _Section:
        self.used.add(name)
        if name not in self.table:
            if required:
                raise ConfigError(self.path, self._key(name), "table is required but missing")
            return _Section(self.path, self._key(name), {})
        return _Section(self.path, self._key(name), self.table[name])

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise ConfigError(
                self.path,
                self._key(unknown[0]),
                f"unknown key (known here: {', '.join(sorted(self.used)) or 'none'})",
            )


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "", "is a folder, not a file") from None
    except OSError as e:
        raise ConfigError(path, "", f"cannot be read: {e.strerror or e}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise ConfigError(
            path, "", f"is not UTF-8 text (byte {data[e.start]:#04x} on line {line}); TOML is UTF-8"
        ) from None


def _load_toml(path: Path) -> dict[str, Any]:
    text = _read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", f"is not valid TOML: {e}") from None


# --- dish catalog ------------------------------------------------------------------------------

KEYPOINT_LAYOUTS = ("grasp", "nine")
DISH_SHAPES = ("bowl", "plate", "cup")


@dataclass(frozen=True)
class Dish:
    name: str
    class_id: int
    diameter_mm: float
    height_mm: float
    weight_g: float
    ink_rgb: tuple[int, int, int]  # colour the ink glows under UV
    box_mm: float  # side of the square detection box, on the platform plane
    keypoints: str  # "grasp": one marker at the grasp point; "nine": 4 rim + 4 pick-rim + grasp
    shape: str = "bowl"
    colour_rgb: tuple[int, int, int] = (235, 235, 230)
    foot_diameter_mm: float = 0.0  # upside down, the foot ring is on top; 0 = derived
    pick_diameter_mm: float = 0.0  # diameter of the picking area's rim; 0 = derived
    texture: str = ""  # top-down photo of the dish (absolute path), "" = plain colour_rgb

    @property
    def top_diameter_mm(self) -> float:
        return self.foot_diameter_mm or self.diameter_mm * (0.35 if self.shape == "plate" else 0.45)

    @property
    def pick_rim_diameter_mm(self) -> float:
        return self.pick_diameter_mm or self.top_diameter_mm * 0.7


@dataclass(frozen=True)
class Catalog:
    path: str
    dishes: tuple[Dish, ...]

    def get(self, name: str) -> Dish:
        for d in self.dishes:
            if d.name == name:
                return d
        known = ", ".join(d.name for d in self.dishes)
        raise ConfigError(self.path, "dish", f"no dish named {name!r} (catalog has: {known})")

    def names(self) -> dict[int, str]:
        return {d.class_id: d.name for d in sorted(self.dishes, key=lambda d: d.class_id)}


TEXTURE_MIN_PX = 16


def _texture(catalog: Path, key: str, name: str | None) -> str:
    """A dish photo named in the catalog, relative to the catalog file: it must exist
    and be an image OpenCV reads, at least TEXTURE_MIN_PX on each side."""
    if name is None:
        return ""
    if not name.strip():
        raise ConfigError(catalog, key, "expected the file name of a top-down photo, got ''")
    p = Path(name).expanduser()
    p = p if p.is_absolute() else (catalog.parent / p)
    if not p.is_file():
        raise ConfigError(catalog, key, f"photo {name!r} not found (looked for {p})")
    import cv2  # only catalogs with photos pay for the import

    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise ConfigError(
            catalog, key, f"{p} is not an image OpenCV can read (PNG, JPEG, TIFF, WebP, ...)"
        )
    h, w = img.shape[:2]
    if min(h, w) < TEXTURE_MIN_PX:
        raise ConfigError(
            catalog, key, f"{p} is {w}x{h} px; expected at least {TEXTURE_MIN_PX} px on each side"
        )
    return str(p.resolve())


def load_catalog(path: str | Path) -> Catalog:
    path = Path(path)
    top = _Section(path, "", _load_toml(path))
    entries = top.raw("dish")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(path, "dish", "expected one or more [[dish]] tables")
    dishes: list[Dish] = []
    for i, entry in enumerate(entries):
        s = _Section(path, f"dish[{i}]", entry)
        shape = s.text("shape", "bowl", DISH_SHAPES)
        diameter = s.num("diameter_mm", lo=10, hi=600, unit=" mm")
        height = s.num("height_mm", lo=1, hi=300, unit=" mm")
        d = Dish(
            name=s.text("name"),
            class_id=s.integer("class_id", lo=0, hi=9999),
            diameter_mm=diameter,
            height_mm=height,
            weight_g=s.num("weight_g", lo=1, hi=20000, unit=" g"),
            ink_rgb=s.rgb("ink_rgb"),
            box_mm=s.num("box_mm", lo=1, hi=1000, unit=" mm"),
            keypoints=s.text("keypoints", "grasp", KEYPOINT_LAYOUTS),
            shape=shape,
            colour_rgb=s.rgb("colour_rgb", (235, 235, 230)),
            foot_diameter_mm=s.num("foot_diameter_mm", 0.0, lo=0, hi=diameter, unit=" mm"),
            pick_diameter_mm=s.num("pick_diameter_mm", 0.0, lo=0, hi=diameter, unit=" mm"),
            texture=_texture(path, f"dish[{i}].texture", s.text("texture", None)),
        )
        s.done()
        dishes.append(d)
    top.done()
    seen_names: dict[str, int] = {}
    seen_ids: dict[int, str] = {}
    for i, d in enumerate(dishes):
        if d.name in seen_names:
            raise ConfigError(path, f"dish[{i}].name", f"duplicate name {d.name!r}")
        if d.class_id in seen_ids:
            raise ConfigError(
                path,
                f"dish[{i}].class_id",
                f"class id {d.class_id} is already {seen_ids[d.class_id]!r}",
            )
        seen_names[d.name] = i
        seen_ids[d.class_id] = d.name
    return Catalog(path=str(path), dishes=tuple(dishes))


# --- rig.toml ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraConfig:
    url: str = "sim"
    width: int = 1280
    height: int = 720
    fps: float = 30.0
    hfov_deg: float = 90.0
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    exposure_ms: float = 8.0
    readout_ms: float = 18.4
    zed_left_eye: bool = False
    jpeg_quality: int = 92

    def intrinsics(self) -> Intrinsics:
        fx = self.fx or (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        return Intrinsics(
            fx=fx,
            fy=self.fy or fx,
            cx=self.cx if self.cx is not None else (self.width - 1) / 2,
            cy=self.cy if self.cy is not None else (self.height - 1) / 2,
        )


@dataclass(frozen=True)
class ArenaConfig:
    """The platform, in mm, origin under the camera's optical axis, x right, y down in the image."""

    width_mm: float = 500.0
    depth_mm: float = 320.0
    guard_mm: float = 10.0  # rail thickness: a robot's body stays this far inside the edge


@dataclass(frozen=True)
class GuideConfig:
    url: str = "sim"
    travel_mm: float = 300.0
    height_at_zero_mm: float = 380.0  # camera above the platform when the guide is at 0
    sweep_min_mm: float = 0.0
    sweep_max_mm: float = 300.0
    speed_mm_s: float = 23.0  # also GRBL's top speed, $112 = speed_mm_s * 60
    home_on_connect: bool = False
    # What `rig guide setup` writes into GRBL ($102 steps/mm Z = motor steps × microsteps / lead).
    screw_lead_mm: float = 5.0  # travel per screw turn (SFU1605: 5 mm)
    motor_steps_per_rev: int = 200  # full steps (1.8° motor)
    microsteps: int = 16  # the stepper driver's DIP switches
    acceleration_mm_s2: float = 100.0  # $122
    homing: bool = True  # a limit switch is wired for homing ($22)
    homing_direction: str = "up"  # where the switch is: "up" (+Z, GRBL's default) or "down" ($23)
    soft_limits: bool = True  # refuse targets outside 0..travel after homing ($20)
    hard_limits: bool = False  # the switch also halts motion when hit ($21); only if wired
    invert_direction: bool = False  # the motor turns so that +Z moves the camera down ($3)

    @property
    def steps_per_mm(self) -> float:
        return self.motor_steps_per_rev * self.microsteps / self.screw_lead_mm


@dataclass(frozen=True)
class LightsConfig:
    url: str = "sim"
    white_port: int = 1
    uv_port: int = 2
    every_n_frames: int = 1  # switch after this many frames
    latency_ms: float = 4.0  # from the switch request until the LEDs change (mean)
    jitter_ms: float = 1.0  # standard deviation of that latency
    control: str = "phase_locked"  # "phase_locked" | "frame_locked" (see rig.sweep.lights)


@dataclass(frozen=True)
class RobotConfig:
    name: str
    kind: str  # "epuck2" | "khepera4"
    url: str = "sim"
    speed_mm_s: float = 60.0
    axle_mm: float | None = None
    deadman_s: float = 0.5
    has_tilt: bool = False


@dataclass(frozen=True)
class TiltConfig:
    url: str = "sim"
    max_tilt_deg: float = 15.0
    rate_dps: float = 30.0
    sweep_max_deg: float = 15.0
    # The firmware's shared secret (mode 600), resolved against the config's folder;
    # never in the URL. See firmware/pi_zero/PROTOCOL.md.
    secret_file: str | None = None


@dataclass(frozen=True)
class SimConfig:
    seed: int = 1
    background: str = "green"  # "green" | "black" | "rack"
    noise_sigma: float = 2.0
    fog: float = 0.0  # 0..1
    glare_spots: int = 0
    motion_blur: bool = False
    uv_cast_rgb: tuple[int, int, int] = (70, 20, 110)
    robot_slip: float = 0.0  # fractional wheel-speed error, per wheel
    wheel_slip: float = 0.0  # std of each wheel's random slip (rig.sim.slip); 0 = off
    light_jitter_ms: float = 0.0  # an extra one-sided delay tail (exponential, this mean)
    # the simulated LEDs' true request-to-light latency and its jitter (Gaussian σ):
    # None = the configured [lights] latency_ms / jitter_ms, so calibration can be
    # tested against a truth it was not told
    led_latency_ms: float | None = None
    led_jitter_ms: float | None = None
    readout_ms: float | None = None  # the sensor's true readout; None = [camera] readout_ms
    hide_ink_fraction: float = 0.0  # fraction of 2 s blocks in which the ink is covered


@dataclass(frozen=True)
class CoverageConfig:
    """The bins of dataset coverage (rig.coverage, docs/coverage.md)."""

    cells_x: int = 16  # field-of-view cells across the image
    cells_y: int = 0  # down the image; 0 = square-ish cells from the aspect ratio
    height_bands: int = 3  # camera-height bands over guide.sweep_min_mm..sweep_max_mm
    tilt_bins: int = 3  # tilt-magnitude bins over 0..tilt.sweep_max_deg
    k: int = 3  # kept pairs a bin needs to be full
    path_cell_mm: float = 40.0  # cells of the reachable area for path coverage
    dedup_px: float = 8.0  # the `rig annotate --dedup-px` the sweep's estimate expects

    def rows(self, width: int, height: int) -> int:
        return self.cells_y or max(1, round(self.cells_x * height / width))


PLANNERS = ("coverage", "boustrophedon")


@dataclass(frozen=True)
class SweepConfig:
    planner: str = "coverage"  # "coverage": toward the emptiest bins; "boustrophedon": open loop
    lane_mm: float = 0.0  # coverage lane spacing; 0 = derived from the dish size
    z_period_s: float = 40.0
    tilt_period_s: float = 23.0
    flush_every_s: float = 1.0
    reconnect_s: float = 10.0  # how long an outage may last before the sweep gives up


@dataclass(frozen=True)
class HealthConfig:
    """How old each device's latest state may be before the device counts as
    unhealthy (rig.sweep.health decides; the sweep pauses and reconnects)."""

    robot_s: float = 0.3
    guide_s: float = 0.5
    tilt_s: float = 0.5
    camera_periods: float = 3.0  # frame periods (1 / camera.fps)
    reconnect_after_s: float = 1.0  # a stale but open link may recover alone first


@dataclass(frozen=True)
class RigConfig:
    path: str
    catalog: Catalog
    camera: CameraConfig
    arena: ArenaConfig
    guide: GuideConfig
    lights: LightsConfig
    robots: tuple[RobotConfig, ...]
    tilt: TiltConfig | None
    sim: SimConfig
    sweep: SweepConfig
    health: HealthConfig = field(default_factory=HealthConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    raw_toml: str = field(default="", repr=False)

    def secret_values(self) -> tuple[str, ...]:
        """Contents of the secret files the config names, so that they can be redacted
        wherever they might be echoed; unreadable files have nothing to redact."""
        out = []
        if self.tilt is not None and self.tilt.secret_file:
            with contextlib.suppress(OSError, UnicodeDecodeError):
                out.append(Path(self.tilt.secret_file).read_text(encoding="utf-8").strip())
        return tuple(v for v in out if v)

    def redacted_toml(self) -> str:
        """The config's text with passwords, tokens and secret-file contents replaced
        by `***`: what a session stores as rig.config."""
        from rig.redact import redact

        return redact(self.raw_toml, self.secret_values())

    def robot(self, name: str) -> RobotConfig:
        for r in self.robots:
            if r.name == name:
                return r
        raise ConfigError(
            self.path,
            "robots",
            f"no robot named {name!r} (have: {', '.join(r.name for r in self.robots)})",
        )


ROBOT_KINDS = ("epuck2", "khepera4")
LIGHT_CONTROLS = ("phase_locked", "frame_locked")
BACKGROUNDS = ("green", "black", "rack")


# GRBL 1.1 on a 16 MHz UNO: config.h MAX_STEP_RATE_HZ; a faster $102 × $112 gets error:12.
GRBL_MAX_STEP_RATE_HZ = 30_000
HOMING_DIRECTIONS = ("up", "down")


def _guide_grbl(path: Path, g: _Section, gd: GuideConfig) -> dict[str, Any]:
    """The [guide] keys `rig guide setup` turns into GRBL `$` settings."""
    homing = g.flag("homing", gd.homing)
    return {
        "screw_lead_mm": g.num("screw_lead_mm", gd.screw_lead_mm, lo=0.1, hi=100, unit=" mm"),
        "motor_steps_per_rev": g.integer(
            "motor_steps_per_rev", gd.motor_steps_per_rev, lo=1, hi=10000
        ),
        "microsteps": g.integer("microsteps", gd.microsteps, lo=1, hi=512),
        "acceleration_mm_s2": g.num(
            "acceleration_mm_s2", gd.acceleration_mm_s2, lo=0.1, hi=10000, unit=" mm/s^2"
        ),
        "homing": homing,
        "homing_direction": g.text("homing_direction", gd.homing_direction, HOMING_DIRECTIONS),
        # Soft limits need homing (GRBL refuses $20=1 with $22=0: error:10), so they
        # follow homing unless given.
        "soft_limits": g.flag("soft_limits", homing),
        "hard_limits": g.flag("hard_limits", gd.hard_limits),
        "invert_direction": g.flag("invert_direction", gd.invert_direction),
    }


def _check_guide(path: Path, guide: GuideConfig) -> None:
    if guide.soft_limits and not guide.homing:
        raise ConfigError(
            path,
            "guide.soft_limits",
            "needs guide.homing = true (GRBL only knows where its travel is after homing); "
            "set soft_limits = false or wire a homing switch",
        )
    if guide.home_on_connect and not guide.homing:
        raise ConfigError(
            path, "guide.home_on_connect", "needs guide.homing = true (a homing switch)"
        )
    rate_hz = guide.steps_per_mm * guide.speed_mm_s
    if rate_hz > GRBL_MAX_STEP_RATE_HZ:
        raise ConfigError(
            path,
            "guide.speed_mm_s",
            f"{guide.speed_mm_s:g} mm/s at {guide.steps_per_mm:g} steps/mm "
            f"(motor_steps_per_rev × microsteps / screw_lead_mm) is {rate_hz:.0f} steps/s; "
            f"GRBL on an Arduino UNO steps at most {GRBL_MAX_STEP_RATE_HZ} per second: "
            "lower speed_mm_s or microsteps",
        )


def load_config(path: str | Path) -> RigConfig:
    path = Path(path)
    data = _load_toml(path)
    top = _Section(path, "", data)

    rig = top.sub("rig", required=True)
    catalog_rel = rig.text("catalog")
    rig.text("name", "rig")
    rig.done()
    catalog_path = (
        (path.parent / catalog_rel).resolve()
        if not Path(catalog_rel).is_absolute()
        else Path(catalog_rel)
    )
    try:
        catalog = load_catalog(catalog_path)
    except ConfigError as e:
        if e.key == "" and "file not found" in str(e):
            raise ConfigError(path, "rig.catalog", f"catalog {catalog_path} not found") from None
        raise

    c = top.sub("camera")
    d = CameraConfig()
    if c.has("hfov_deg") and (c.has("fx") or c.has("fy")):
        raise ConfigError(
            path,
            "camera.fx",
            "give either hfov_deg or the intrinsics fx, fy, cx, cy (pixels), not both",
        )
    if c.has("fy") and not c.has("fx"):
        raise ConfigError(path, "camera.fx", "is required with camera.fy (pixels)")
    camera = CameraConfig(
        url=c.text("url", d.url),
        width=c.integer("width", d.width, lo=16, hi=8192),
        height=c.integer("height", d.height, lo=16, hi=8192),
        fps=c.num("fps", d.fps, lo=0.1, hi=1000, unit=" frames/s"),
        hfov_deg=c.num("hfov_deg", d.hfov_deg, lo=5, hi=170, unit=" degrees"),
        fx=c.num("fx", None, lo=1, unit=" px"),
        fy=c.num("fy", None, lo=1, unit=" px"),
        cx=c.num("cx", None, unit=" px"),
        cy=c.num("cy", None, unit=" px"),
        exposure_ms=c.num("exposure_ms", d.exposure_ms, lo=0.01, hi=1000, unit=" ms"),
        readout_ms=c.num("readout_ms", d.readout_ms, lo=0, hi=1000, unit=" ms"),
        zed_left_eye=c.flag("zed_left_eye", d.zed_left_eye),
        jpeg_quality=c.integer("jpeg_quality", d.jpeg_quality, lo=10, hi=100),
    )
    c.done()
    period_ms = 1000.0 / camera.fps
    if camera.exposure_ms + camera.readout_ms > period_ms * 1.0001 + 1e-9:
        # every camera, real ones too: with no dark gap between frames no switch is clean
        raise ConfigError(
            path,
            "camera.exposure_ms",
            f"exposure {camera.exposure_ms:g} ms + readout {camera.readout_ms:g} ms exceeds the "
            f"frame period {period_ms:.2f} ms at {camera.fps:g} fps, leaving no dark gap to "
            f"switch the lights in; shorten exposure_ms to at most "
            f"{max(0.0, period_ms - camera.readout_ms - 2.0):.1f} ms or lower fps to at most "
            f"{1000.0 / (camera.exposure_ms + camera.readout_ms + 2.0):.1f}",
        )

    a = top.sub("arena")
    ad = ArenaConfig()
    arena = ArenaConfig(
        width_mm=a.num("width_mm", ad.width_mm, lo=50, hi=5000, unit=" mm"),
        depth_mm=a.num("depth_mm", ad.depth_mm, lo=50, hi=5000, unit=" mm"),
        guard_mm=a.num("guard_mm", ad.guard_mm, lo=0, hi=500, unit=" mm"),
    )
    a.done()

    g = top.sub("guide")
    gd = GuideConfig()
    travel = g.num("travel_mm", gd.travel_mm, lo=1, hi=2000, unit=" mm")
    guide = GuideConfig(
        url=g.text("url", gd.url),
        travel_mm=travel,
        height_at_zero_mm=g.num(
            "height_at_zero_mm", gd.height_at_zero_mm, lo=10, hi=5000, unit=" mm"
        ),
        sweep_min_mm=g.num("sweep_min_mm", gd.sweep_min_mm, lo=0, hi=travel, unit=" mm"),
        sweep_max_mm=g.num(
            "sweep_max_mm", min(gd.sweep_max_mm, travel), lo=0, hi=travel, unit=" mm"
        ),
        speed_mm_s=g.num("speed_mm_s", gd.speed_mm_s, lo=0.1, hi=500, unit=" mm/s"),
        home_on_connect=g.flag("home_on_connect", gd.home_on_connect),
        **_guide_grbl(path, g, gd),
    )
    g.done()
    if guide.sweep_min_mm > guide.sweep_max_mm:
        raise ConfigError(path, "guide.sweep_min_mm", "must not exceed guide.sweep_max_mm")
    _check_guide(path, guide)

    li = top.sub("lights")
    ld = LightsConfig()
    lights = LightsConfig(
        url=li.text("url", ld.url),
        white_port=li.integer("white_port", ld.white_port, lo=1, hi=32),
        uv_port=li.integer("uv_port", ld.uv_port, lo=1, hi=32),
        every_n_frames=li.integer("every_n_frames", ld.every_n_frames, lo=1, hi=10000),
        latency_ms=li.num("latency_ms", ld.latency_ms, lo=0, hi=1000, unit=" ms"),
        jitter_ms=li.num("jitter_ms", ld.jitter_ms, lo=0, hi=1000, unit=" ms"),
        control=li.text("control", ld.control, LIGHT_CONTROLS),
    )
    li.done()
    if lights.white_port == lights.uv_port:
        raise ConfigError(path, "lights.uv_port", "must differ from lights.white_port")

    robots_tbl = top.sub("robots", required=True)
    robots: list[RobotConfig] = []
    for name in list(robots_tbl.table):
        r = robots_tbl.sub(name)
        kind = r.text("kind", choices=ROBOT_KINDS)
        robots.append(
            RobotConfig(
                name=name,
                kind=kind,
                url=r.text("url", "sim"),
                speed_mm_s=r.num(
                    "speed_mm_s",
                    60.0,
                    lo=1,
                    hi=MAX_SPEED_MM_S[kind],
                    unit=f" mm/s ({kind} top speed)",
                ),
                axle_mm=r.num("axle_mm", None, lo=10, hi=500, unit=" mm"),
                deadman_s=r.num("deadman_s", 0.5, lo=0.05, hi=30, unit=" s"),
                has_tilt=r.flag("has_tilt", False),
            )
        )
        r.done()
    robots_tbl.done()
    if not robots:
        raise ConfigError(path, "robots", "expected at least one [robots.NAME] table")
    for rc in robots:
        try:
            sweep_area(arena.width_mm, arena.depth_mm, arena.guard_mm, BODY_RADIUS_MM[rc.kind])
        except ValueError as e:
            raise ConfigError(
                path,
                "arena",
                f"too small for robot {rc.name}: {e}; make width_mm/depth_mm larger or "
                "guard_mm smaller",
            ) from None
        if rc.has_tilt and rc.kind != "khepera4":
            raise ConfigError(
                path, f"robots.{rc.name}.has_tilt", "only a khepera4 carries the tilt platform"
            )

    tilt: TiltConfig | None = None
    if top.has("tilt"):
        t = top.sub("tilt")
        td = TiltConfig()
        max_tilt = t.num("max_tilt_deg", td.max_tilt_deg, lo=0, hi=15, unit=" degrees")
        secret_rel = t.text("secret_file", None)
        tilt_url = t.text("url", td.url)
        from rig.redact import has_secret

        if has_secret(tilt_url):
            raise ConfigError(
                path,
                "tilt.url",
                "must not carry a secret; put it in a file (mode 600) named by tilt.secret_file",
            )
        tilt = TiltConfig(
            url=tilt_url,
            # "~/..." is the user's home, as in rig tilt deploy --secret-file; else beside
            secret_file=str(path.parent / Path(secret_rel).expanduser()) if secret_rel else None,
            max_tilt_deg=max_tilt,
            rate_dps=t.num("rate_dps", td.rate_dps, lo=0.1, hi=360, unit=" degrees/s"),
            sweep_max_deg=t.num(
                "sweep_max_deg", min(td.sweep_max_deg, max_tilt), lo=0, hi=max_tilt, unit=" degrees"
            ),
        )
        t.done()

    s = top.sub("sim")
    sd = SimConfig()
    sim = SimConfig(
        seed=s.integer("seed", sd.seed, lo=0),
        background=s.text("background", sd.background, BACKGROUNDS),
        noise_sigma=s.num("noise_sigma", sd.noise_sigma, lo=0, hi=100),
        fog=s.num("fog", sd.fog, lo=0, hi=1),
        glare_spots=s.integer("glare_spots", sd.glare_spots, lo=0, hi=20),
        motion_blur=s.flag("motion_blur", sd.motion_blur),
        uv_cast_rgb=s.rgb("uv_cast_rgb", sd.uv_cast_rgb),
        robot_slip=s.num("robot_slip", sd.robot_slip, lo=0, hi=0.5),
        wheel_slip=s.num("wheel_slip", sd.wheel_slip, lo=0, hi=0.5),
        light_jitter_ms=s.num("light_jitter_ms", sd.light_jitter_ms, lo=0, hi=1000, unit=" ms"),
        hide_ink_fraction=s.num("hide_ink_fraction", sd.hide_ink_fraction, lo=0, hi=1),
        led_latency_ms=s.num("led_latency_ms", None, lo=0, hi=1000, unit=" ms"),
        led_jitter_ms=s.num("led_jitter_ms", None, lo=0, hi=1000, unit=" ms"),
        readout_ms=s.num("readout_ms", None, lo=0, hi=1000, unit=" ms"),
    )
    s.done()

    w = top.sub("sweep")
    wd = SweepConfig()
    sweep = SweepConfig(
        planner=w.text("planner", wd.planner, PLANNERS),
        lane_mm=w.num("lane_mm", wd.lane_mm, lo=0, hi=1000, unit=" mm"),
        z_period_s=w.num("z_period_s", wd.z_period_s, lo=1, hi=3600, unit=" s"),
        tilt_period_s=w.num("tilt_period_s", wd.tilt_period_s, lo=1, hi=3600, unit=" s"),
        flush_every_s=w.num("flush_every_s", wd.flush_every_s, lo=0.05, hi=60, unit=" s"),
        reconnect_s=w.num("reconnect_s", wd.reconnect_s, lo=0, hi=3600, unit=" s"),
    )
    w.done()
    h = top.sub("health")
    hd = HealthConfig()
    health = HealthConfig(
        robot_s=h.num("robot_s", hd.robot_s, lo=0.02, hi=60, unit=" s"),
        guide_s=h.num("guide_s", hd.guide_s, lo=0.02, hi=60, unit=" s"),
        tilt_s=h.num("tilt_s", hd.tilt_s, lo=0.02, hi=60, unit=" s"),
        camera_periods=h.num("camera_periods", hd.camera_periods, lo=1, hi=1000),
        reconnect_after_s=h.num("reconnect_after_s", hd.reconnect_after_s, lo=0, hi=60, unit=" s"),
    )
    h.done()

    cv = top.sub("coverage")
    cd = CoverageConfig()
    coverage = CoverageConfig(
        cells_x=cv.integer("cells_x", cd.cells_x, lo=1, hi=512),
        cells_y=cv.integer("cells_y", cd.cells_y, lo=0, hi=512),
        height_bands=cv.integer("height_bands", cd.height_bands, lo=1, hi=100),
        tilt_bins=cv.integer("tilt_bins", cd.tilt_bins, lo=1, hi=100),
        k=cv.integer("k", cd.k, lo=1, hi=100000),
        path_cell_mm=cv.num("path_cell_mm", cd.path_cell_mm, lo=1, hi=1000, unit=" mm"),
        dedup_px=cv.num("dedup_px", cd.dedup_px, lo=0, hi=1000, unit=" px"),
    )
    cv.done()
    top.done()

    return RigConfig(
        path=str(path),
        catalog=catalog,
        camera=camera,
        arena=arena,
        guide=guide,
        lights=lights,
        robots=tuple(robots),
        tilt=tilt,
        sim=sim,
        sweep=sweep,
        health=health,
        coverage=coverage,
        raw_toml=_read_text(path),
    )
