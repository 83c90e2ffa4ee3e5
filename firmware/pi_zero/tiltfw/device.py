"""The platform's behaviour, sans I/O: commands, control, watchdog, safety, ticks.

The server feeds it parsed requests tagged with a connection number and calls
`tick()` at the control rate; the device drives the servo output and the IMU.
Everything that protects the hardware lives here, so it holds whatever a
client sends:
- limits: |tilt| <= max, |heave| <= max, finite numbers (checked by the
  parser), reachable poses, and the slew rate clamped to the device maximum;
- one controlling client: the first connection to send a control command
  (set_tilt, level, relax, calibrate_level) holds control until it disconnects
  or goes quiet; others get `busy` for control commands but may read;
- watchdog: if the controller sends no successful request for `watchdog_s`,
  the platform ramps to level and control is released;
- level on start and, via `begin_shutdown`, on the way out.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Callable, Union

from tiltfw import PROTOCOL_VERSION, __version__
from tiltfw import watchdog as wd
from tiltfw.config import FirmwareConfig
from tiltfw.fusion import CalibrationError, LevelCalibrator
from tiltfw.kinematics import Pose, Unreachable, normalized
from tiltfw.motion import Motion
from tiltfw.persist import save_offsets
from tiltfw.protocol import (
    CONTROL_COMMANDS,
    MAX_LINE_BYTES,
    ErrorCode,
    ProtocolError,
    Request,
    RequestId,
)
from tiltfw.sensing import TiltSensor
from tiltfw.servos import ServoOutput

log = logging.getLogger(__name__)

DEFERRED = object()  # handle() result: the reply comes later, from tick()

Reply = tuple[int, RequestId, Union[dict[str, Any], ProtocolError]]


@dataclass
class _Calibration:
    conn: int
    request_id: RequestId
    phase: str  # "levelling" -> "settling" -> "averaging"
    since: float
    calibrator: LevelCalibrator


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None else round(x, nd)


def _pose_dict(p: Pose) -> dict[str, Any]:
    return {
        "tilt_deg": _r(p.tilt_deg),
        "direction_deg": _r(p.direction_deg),
        "heave_mm": _r(p.heave_mm),
    }


class Device:
    def __init__(
        self,
        cfg: FirmwareConfig,
        servos: ServoOutput,
        sensor: TiltSensor,
        build: str = "source",
    ) -> None:
        self.cfg = cfg
        self._servos = servos
        self._sensor = sensor
        self._build = build
        lim = cfg.limits
        self._motion = Motion(cfg.geometry, cfg.servos, lim.default_rate_dps, lim.heave_rate_mm_s)
        self.watchdog = wd.Watchdog(cfg.watchdog_s)
        self._controller: int | None = None
        self._peers: dict[int, str] = {}
        self._energised = False
        self._sent: tuple[float, float, float] | None = None
        self._cal: _Calibration | None = None
        self._shutting_down = False
        self._last_tick: float | None = None
        self._handlers: dict[str, Callable[[int, Request, float], Any]] = {
            "hello": self._hello,
            "ping": self._ping,
            "get_state": self._get_state,
            "set_tilt": self._set_tilt,
            "level": self._level,
            "relax": self._relax,
            "calibrate_level": self._calibrate_level,
        }

    # --- lifecycle -------------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Level on start: the last pulse of a crashed run may still be going out."""
        self._energised = True
        self._last_tick = now
        self._output()
        self._sensor.update(now)

    def begin_shutdown(self, now: float) -> list[Reply]:
        self._shutting_down = True
        out: list[Reply] = []
        if self._cal is not None:
            out.append(self._cancel_calibration("the firmware is shutting down"))
        self._motion.level(self.cfg.limits.default_rate_dps)
        return out

    @property
    def shutdown_complete(self) -> bool:
        return not self._motion.moving

    def close(self) -> None:
        try:
            if self._energised:
                self._servos.set_pulses(self._motion.pulses_for(Pose()))
        finally:
            self._servos.close()

    # --- connections -----------------------------------------------------------------------

    @property
    def controller(self) -> int | None:
        """The connection holding control, if any."""
        return self._controller

    def connect(self, conn: int, peer: str) -> None:
        self._peers[conn] = peer

    def disconnect(self, conn: int, now: float) -> None:
        self._peers.pop(conn, None)
        if self._cal is not None and self._cal.conn == conn:
            self._cal = None
        if conn == self._controller:
            log.info("controller %s disconnected: levelling", conn)
            self._release()
            self.watchdog.disarm()

    def handle(self, conn: int, req: Request, now: float) -> Any:
        """Run one request; returns the result dict or DEFERRED, raises ProtocolError."""
        if req.cmd in CONTROL_COMMANDS:
            self._check_may_control(conn)
        result = self._handlers[req.cmd](conn, req, now)
        if conn == self._controller:
            self.watchdog.feed(now)
        return result

    def tick(self, now: float) -> list[Reply]:
        dt = 0.0 if self._last_tick is None else now - self._last_tick
        self._last_tick = now
        out: list[Reply] = []
        if self._controller is not None and self._cal is None and self.watchdog.expired(now):
            log.warning(
                "watchdog: no valid message from %s for %.2f s: levelling, control released",
                self._peers.get(self._controller, self._controller),
                now - (self.watchdog.last_valid or now),
            )
            self.watchdog.trip(now)
            self._release()
        self._motion.step(dt)
        self._output()
        raw = self._sensor.update(now)
        if self._cal is not None:
            out += self._advance_calibration(now, raw)
        return out

    # --- control arbitration ------------------------------------------------------------

    def _check_may_control(self, conn: int) -> None:
        if self._shutting_down:
            raise ProtocolError(
                ErrorCode.SHUTTING_DOWN, "the firmware is shutting down (levelling)"
            )
        if self._controller is not None and self._controller != conn:
            who = self._peers.get(self._controller, "another client")
            raise ProtocolError(
                ErrorCode.BUSY,
                f"another client ({who}) controls the platform; this connection may still use "
                f"hello, get_state and ping. Control is released when that client disconnects "
                f"or sends nothing valid for {self.cfg.watchdog_s:g} s.",
            )
        if self._cal is not None:
            raise ProtocolError(
                ErrorCode.CALIBRATING, "calibrate_level is in progress; wait for its reply"
            )

    def _take_control(self, conn: int, now: float) -> None:
        if self._controller != conn:
            log.info("control taken by %s", self._peers.get(conn, conn))
            self._controller = conn
        self.watchdog.arm(now)

    def _release(self) -> None:
        self._controller = None
        self._motion.level(self.cfg.limits.default_rate_dps)

    def _control_label(self, conn: int) -> str:
        if self._controller is None:
            return "none"
        return "you" if self._controller == conn else "other"

    # --- output ------------------------------------------------------------------------------

    def _output(self) -> None:
        if not self._energised:
            return
        pulses = self._motion.pulses
        if pulses != self._sent:
            self._servos.set_pulses(pulses)
            self._sent = pulses

    def _energise(self) -> None:
        if not self._energised:
            self._energised = True
            self._sent = None

    # --- command handlers ------------------------------------------------------------------

    def _rate(self, req: Request) -> tuple[float, bool]:
        lim = self.cfg.limits
        rate = req.args.get("rate_dps", lim.default_rate_dps)
        if rate <= 0:
            raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"rate_dps must be > 0, got {rate:g}")
        return min(rate, lim.max_rate_dps), rate > lim.max_rate_dps

    def _hello(self, conn: int, req: Request, now: float) -> dict[str, Any]:
        lim = self.cfg.limits
        ident = self._sensor.identity
        return {
            "firmware": "tiltfw",
            "version": __version__,
            "build": self._build,
            "protocol": PROTOCOL_VERSION,
            "servos": self._servos.name,
            "imu": None if ident is None else {"part": ident.part, "who_am_i": ident.who_am_i},
            "imu_warning": None if ident is None else ident.warning,
            "imu_error": self._sensor.error,
            "limits": {
                "max_tilt_deg": lim.max_tilt_deg,
                "max_rate_dps": lim.max_rate_dps,
                "default_rate_dps": lim.default_rate_dps,
                "max_heave_mm": lim.max_heave_mm,
                "heave_rate_mm_s": lim.heave_rate_mm_s,
            },
            "watchdog_s": self.cfg.watchdog_s,
            "control_hz": self.cfg.control_hz,
            "max_line_bytes": MAX_LINE_BYTES,
            "control": self._control_label(conn),
        }

    def _ping(self, conn: int, req: Request, now: float) -> dict[str, Any]:
        return {"pong": True, "t": _r(now, 6)}

    def _get_state(self, conn: int, req: Request, now: float) -> dict[str, Any]:
        s = self._sensor
        measured = None
        if s.measured is not None:
            measured = {"tilt_deg": _r(s.measured[0]), "direction_deg": _r(s.measured[1])}
        wdog = self.watchdog
        since = None if wdog.last_valid is None or wdog.state != wd.OK else now - wdog.last_valid
        ident = s.identity
        return {
            "t": _r(now, 6),
            "commanded": _pose_dict(self._motion.commanded),
            "target": _pose_dict(self._motion.target),
            "rate_dps": self._motion.rate_dps,
            "moving": self._motion.moving,
            "measured": measured,
            "pulses_us": [_r(p, 1) for p in self._motion.pulses] if self._energised else None,
            "servos": "on" if self._energised else "relaxed",
            "watchdog": {
                "state": wdog.state,
                "timeout_s": wdog.timeout_s,
                "since_valid_s": _r(since, 3),
                "trips": wdog.trips,
            },
            "control": self._control_label(conn),
            "imu": {
                "ok": s.imu is not None and s.error is None,
                "part": None if ident is None else ident.part,
                "calibrated": s.calibrated,
                "error": s.error,
                "accel_g": None if s.corrected is None else [_r(a, 5) for a in s.corrected.accel_g],
                "gyro_dps": None
                if s.corrected is None
                else [_r(g, 3) for g in s.corrected.gyro_dps],
            },
            "calibrating": self._cal is not None,
            "fault": self._motion.fault,
            "shutting_down": self._shutting_down,
        }

    def _set_tilt(self, conn: int, req: Request, now: float) -> dict[str, Any]:
        lim = self.cfg.limits
        tilt, direction = req.args["tilt_deg"], req.args["direction_deg"]
        heave = req.args.get("heave_mm", 0.0)
        if abs(tilt) > lim.max_tilt_deg:
            raise ProtocolError(
                ErrorCode.OUT_OF_RANGE, f"|tilt_deg| must be <= {lim.max_tilt_deg:g}, got {tilt:g}"
            )
        if abs(heave) > lim.max_heave_mm:
            raise ProtocolError(
                ErrorCode.OUT_OF_RANGE, f"|heave_mm| must be <= {lim.max_heave_mm:g}, got {heave:g}"
            )
        rate, clamped = self._rate(req)
        pose = normalized(tilt, direction, heave)
        try:
            self._motion.pulses_for(pose)
        except Unreachable as e:
            raise ProtocolError(
                ErrorCode.UNREACHABLE, f"pose {_pose_dict(pose)} is unreachable: {e}"
            ) from None
        self._take_control(conn, now)
        self._energise()
        pulses = self._motion.set_target(pose, rate)
        return {
            "target": _pose_dict(pose),
            "rate_dps": rate,
            "rate_clamped": clamped,
            "eta_s": _r(self._motion.eta_s(), 3),
            "pulses_us": [_r(p, 1) for p in pulses],
        }

    def _level(self, conn: int, req: Request, now: float) -> dict[str, Any]:
        rate, clamped = self._rate(req)
        self._take_control(conn, now)
        self._energise()
        self._motion.level(rate)
        return {"rate_dps": rate, "rate_clamped": clamped, "eta_s": _r(self._motion.eta_s(), 3)}

    def _relax(self, conn: int, req: Request, now: float) -> dict[str, Any]:
        self._take_control(conn, now)
        self._servos.relax()
        self._energised = False
        self._sent = None
        self._motion.reset_to_level()
        return {"servos": "relaxed"}

    def _calibrate_level(self, conn: int, req: Request, now: float) -> Any:
        if self._sensor.imu is None or self._sensor.error is not None:
            raise ProtocolError(ErrorCode.NO_IMU, f"no working IMU: {self._sensor.error}")
        self._take_control(conn, now)
        self._energise()
        self._motion.level(self.cfg.limits.default_rate_dps)
        self._cal = _Calibration(conn, req.id, "levelling", now, LevelCalibrator())
        return DEFERRED

    # --- level calibration -------------------------------------------------------------------

    def _advance_calibration(self, now: float, raw: Any) -> list[Reply]:
        cal = self._cal
        assert cal is not None
        icfg = self.cfg.imu
        if cal.phase == "levelling" and not self._motion.moving:
            cal.phase, cal.since = "settling", now  # servos still travelling the last bit
        elif cal.phase == "settling" and now - cal.since >= icfg.calibrate_settle_s:
            cal.phase, cal.since = "averaging", now
        elif cal.phase == "averaging":
            if raw is not None:
                cal.calibrator.add(raw)
            if now - cal.since >= icfg.calibrate_average_s:
                self._cal = None
                self.watchdog.feed(now)  # the wait for this reply was not silence
                try:
                    offsets = cal.calibrator.result()
                except CalibrationError as e:
                    return [
                        (
                            cal.conn,
                            cal.request_id,
                            ProtocolError(ErrorCode.CALIBRATION_FAILED, str(e)),
                        )
                    ]
                self._sensor.set_offsets(offsets)
                saved = None
                if icfg.calibration_file:
                    try:
                        save_offsets(icfg.calibration_file, offsets)
                        saved = icfg.calibration_file
                    except OSError as e:
                        log.error("could not save the IMU calibration: %s", e)
                log.info("level calibration: %s (saved to %s)", offsets, saved)
                result = {
                    "accel_offset_g": [_r(a, 5) for a in offsets.accel_g],
                    "gyro_bias_dps": [_r(g, 4) for g in offsets.gyro_dps],
                    "samples": len(cal.calibrator),
                    "saved_to": saved,
                }
                return [(cal.conn, cal.request_id, result)]
        return []

    def _cancel_calibration(self, why: str) -> Reply:
        cal = self._cal
        assert cal is not None
        self._cal = None
        return (cal.conn, cal.request_id, ProtocolError(ErrorCode.CALIBRATION_FAILED, why))
