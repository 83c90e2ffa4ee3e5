"""Firmware configuration: geometry, servo calibration, limits, wiring, server.

A JSON file (tiltfw.json): JSON because the Pi's Python may predate tomllib,
and because the same file is what `rig tilt deploy` uploads. Every key is
optional; unknown keys are errors so a typo in a calibration never silently
falls back to a default. The IMU's level calibration lives in a separate file
the firmware writes itself (`imu.calibration_file`), so the hand-edited config
is never rewritten.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from tiltfw.calibration import ServoCal
from tiltfw.kinematics import Geometry

HARD_MAX_TILT_DEG = 15.0  # the mechanical limit; no config can raise it
HARD_MAX_RATE_DPS = 90.0


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class Limits:
    max_tilt_deg: float = 15.0
    max_rate_dps: float = 60.0  # clamp for any rate a client asks for
    default_rate_dps: float = 30.0  # used when a request gives none, and to level
    max_heave_mm: float = 10.0
    heave_rate_mm_s: float = 20.0


@dataclass(frozen=True)
class ImuConfig:
    enabled: bool = True
    bus: int = 1
    address: int = 0x68
    time_constant_s: float = 0.5
    direction_min_tilt_deg: float = 0.5  # below this φ is noise: reported as null
    calibration_file: str | None = None
    calibrate_settle_s: float = 0.4
    calibrate_average_s: float = 0.5


@dataclass(frozen=True)
class OutputConfig:
    backend: str = "pigpio"  # "pigpio" | "pca9685" | "fake"
    gpios: tuple[int, int, int] = (17, 27, 22)
    pigpio_host: str = "localhost"
    pigpio_port: int = 8888
    pca9685_bus: int = 1
    pca9685_address: int = 0x40
    pca9685_channels: tuple[int, int, int] = (0, 1, 2)


@dataclass(frozen=True)
class ServerConfig:
    # Loopback unless the config says otherwise: a firmware started by hand exposes
    # nothing. The deployed tiltfw.json binds the network with a secret (PROTOCOL.md).
    host: str = "127.0.0.1"
    port: int = 8765
    max_clients: int = 8
    idle_s: float = 5.0  # a connection that neither controls nor sends is closed after this
    secret_file: str | None = None  # when set, control needs the secret (challenge-response)


@dataclass(frozen=True)
class FirmwareConfig:
    geometry: Geometry = field(default_factory=Geometry)
    servos: tuple[ServoCal, ServoCal, ServoCal] = (ServoCal(), ServoCal(), ServoCal())
    limits: Limits = field(default_factory=Limits)
    watchdog_s: float = 1.0
    control_hz: float = 50.0
    shutdown_timeout_s: float = 2.0
    imu: ImuConfig = field(default_factory=ImuConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    server: ServerConfig = field(default_factory=ServerConfig)

    def __post_init__(self) -> None:
        lim = self.limits
        if not 0 < lim.max_tilt_deg <= HARD_MAX_TILT_DEG:
            raise ConfigError(f"limits.max_tilt_deg must be in (0, {HARD_MAX_TILT_DEG}]")
        if not 0 < lim.default_rate_dps <= lim.max_rate_dps <= HARD_MAX_RATE_DPS:
            raise ConfigError(
                f"need 0 < limits.default_rate_dps <= limits.max_rate_dps <= {HARD_MAX_RATE_DPS}"
            )
        if lim.max_heave_mm < 0 or lim.heave_rate_mm_s <= 0:
            raise ConfigError("limits.max_heave_mm must be >= 0 and heave_rate_mm_s > 0")
        if not 0.05 <= self.watchdog_s <= 60:
            raise ConfigError("watchdog_s must be in 0.05..60 s")
        if not 5 <= self.control_hz <= 500:
            raise ConfigError("control_hz must be in 5..500")
        if not 0.5 <= self.server.idle_s <= 3600:
            raise ConfigError("server.idle_s must be in 0.5..3600 s")
        if not 1 <= self.server.max_clients <= 64:
            raise ConfigError("server.max_clients must be in 1..64")
        if self.output.backend not in ("pigpio", "pca9685", "fake"):
            raise ConfigError("output.backend must be pigpio, pca9685 or fake")


def _build(cls: Any, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected an object, got {type(data).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
    defaults = cls()
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _coerce(getattr(defaults, name), value, f"{where}.{name}")
    try:
        return replace(defaults, **kwargs)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{where}: {e}") from e


def _coerce(default: Any, value: Any, where: str) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if isinstance(default, int) and not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(default, str) or default is None:
        if value is not None and not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or len(value) != len(default):
            raise ConfigError(f"{where}: expected a list of {len(default)}, got {value!r}")
        return tuple(_coerce(d, v, f"{where}[{i}]") for i, (d, v) in enumerate(zip(default, value)))
    return _build(type(default), value, where)


def config_from_dict(data: dict[str, Any], where: str = "config") -> FirmwareConfig:
    cfg: FirmwareConfig = _build(FirmwareConfig, data, where)
    return cfg


def load_config(path: str) -> FirmwareConfig:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not valid JSON: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deep") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    return config_from_dict(data, where=path)
