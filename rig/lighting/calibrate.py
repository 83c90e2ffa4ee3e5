"""Measure the request-to-LED latency and the rolling-shutter readout from the
camera's own images.

With the scene still, the lights are switched at known times, one switch every
`spacing` frames (more than the longest latency, so each light change belongs
to one request) and at a random phase within a frame period. A switch that
lands during a frame's exposure or readout splits it: the rows above are under
the old light, the rows below under the new one, and rig.lighting.rows finds
the half-way row r½ with sub-row precision. The rolling shutter is a clock:

    r½ = (t_request + latency − t_frame − exposure/2) / ρ,   ρ = readout / rows

so r½ against x = t_request − t_frame is a line of slope 1/ρ (the readout) and
intercept (latency − exposure/2)/ρ. The spread about the line is the latency
jitter. Uncertainties are the least-squares standard errors.

For a camera whose timestamps are turned into exposure starts with the
configured readout (`?stamp=eof|sor`), the latency is re-referred to exposure
starts computed with the measured readout, which is what the sweep will use
once the figures are written into the config.
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import dataclass

import numpy as np

from rig.camera.frame import exposure_start
from rig.clock import Clock
from rig.devices import Camera, DeviceError, Frame, Light, Lights
from rig.lighting.rows import MIN_CONTRAST, RowCheck, row_means


class CalibrationError(DeviceError):
    """The images did not allow a measurement; the message says why."""


@dataclass(frozen=True)
class Sample:
    t_request: float
    t_frame: float
    row: float  # r½
    light: Light  # after the change
    slope: float = 0.0  # the ramp's d w / d row (= ρ / exposure), 0 if not fitted


@dataclass(frozen=True)
class Calibration:
    latency_s: float
    latency_err_s: float  # standard error of the mean latency
    jitter_s: float  # σ of the latency about its mean
    jitter_err_s: float
    readout_s: float
    readout_err_s: float
    samples: int  # mixed frames used
    switches: int  # switches sent
    rejected: int  # mixed frames off the line by more than 4 σ (dropped)
    rows: int
    readout_from_ramp_s: float | None = None  # rows × exposure × ramp slope: a cross-check

    def lines(self) -> list[str]:
        ms = 1e3
        return [
            f"latency  {self.latency_s * ms:8.3f} ms ± {self.latency_err_s * ms:.3f} ms "
            "(request → LEDs change, mean)",
            f"jitter   {self.jitter_s * ms:8.3f} ms ± {self.jitter_err_s * ms:.3f} ms (σ)",
            f"readout  {self.readout_s * ms:8.3f} ms ± {self.readout_err_s * ms:.3f} ms "
            f"(rolling shutter, {self.rows} rows)",
            f"from {self.samples} mixed frames of {self.switches} switches"
            + (f" ({self.rejected} off the line dropped)" if self.rejected else ""),
        ] + (
            [
                f"cross-check: the ramps' width says readout "
                f"{self.readout_from_ramp_s * ms:.3f} ms with the configured exposure"
            ]
            if self.readout_from_ramp_s
            else []
        )


def fit(samples: list[Sample], rows: int, exposure_s: float, switches: int = 0) -> Calibration:
    """The line through (t_request − t_frame, r½), robustly: fit, drop points more
    than 4 σ (MAD) off it, fit again."""
    if len(samples) < 6:
        raise CalibrationError(
            f"only {len(samples)} frames showed a light change inside them (need 6): "
            "switch more often (--switches) or check that the image changes with the lights"
        )
    x = np.array([s.t_request - s.t_frame for s in samples])
    y = np.array([s.row for s in samples])
    keep = np.ones(x.size, bool)
    for _ in range(3):
        b, a = np.polyfit(x[keep], y[keep], 1)
        res = y - (a + b * x)
        mad = float(np.median(np.abs(res[keep] - np.median(res[keep])))) * 1.4826
        new = np.abs(res) <= max(4 * mad, 0.5)
        if new.sum() < 6 or np.array_equal(new, keep):
            break
        keep = new
    xs, ys = x[keep], y[keep]
    n = xs.size
    b, a = (float(v) for v in np.polyfit(xs, ys, 1))
    if b <= 0:
        raise CalibrationError("the light changes move up the frame as the switch gets later")
    res = ys - (a + b * xs)
    s2 = float(res @ res) / max(n - 2, 1)
    sxx = float(((xs - xs.mean()) ** 2).sum())
    var_b = s2 / sxx
    var_a = s2 * (1 / n + xs.mean() ** 2 / sxx)
    cov_ab = -xs.mean() * s2 / sxx
    latency = a / b + exposure_s / 2
    var_l = var_a / b**2 + a**2 * var_b / b**4 - 2 * a * cov_ab / b**3
    jitter = math.sqrt(s2) / b
    slopes = [s.slope for s, k in zip(samples, keep, strict=True) if k and s.slope > 0]
    ramp = rows * exposure_s * float(np.median(slopes)) if len(slopes) >= 3 else None
    readout, readout_err = rows / b, rows * math.sqrt(var_b) / b**2
    if ramp is not None and readout_err > 0.02 * readout:
        # jitter comparable to the readout leaves the line's slope loose: take the
        # readout from the ramps' width instead (it needs the exposure, but no
        # jitter enters it) and the latency with that slope fixed
        readout, rho = ramp, ramp / rows
        lat = ys * rho + exposure_s / 2 - xs
        latency = float(np.mean(lat))
        var_l = float(np.var(lat, ddof=1)) / n
        jitter = float(np.std(lat, ddof=1))
        ramps = [s.slope * exposure_s * rows for s, k in zip(samples, keep, strict=True) if k]
        readout_err = float(np.std([r for r in ramps if r > 0], ddof=1)) / math.sqrt(len(slopes))
    return Calibration(
        latency_s=max(0.0, float(latency)),  # the LEDs cannot change before the request
        latency_err_s=math.sqrt(max(var_l, 0.0)),
        jitter_s=float(jitter),
        jitter_err_s=jitter / math.sqrt(2 * max(n - 2, 1)),
        readout_s=float(readout),
        readout_err_s=float(readout_err),
        samples=int(n),
        switches=switches,
        rejected=int(x.size - n),
        rows=rows,
        readout_from_ramp_s=ramp,
    )


def _reference(camera: Camera, frames: int) -> np.ndarray:
    return np.mean([row_means(camera.read().image) for _ in range(frames)], axis=0)


def _settle(camera: Camera, clock: Clock, seconds: float) -> None:
    t_end = clock.now() + seconds
    while clock.now() < t_end:
        camera.read()


def measure(
    camera: Camera,
    lights: Lights,
    clock: Clock,
    *,
    switches: int = 100,
    spacing: int = 6,
    settle_s: float = 0.5,
    seed: int = 0,
) -> tuple[list[Sample], int]:
    """Switch `switches` times and collect the light changes seen inside frames."""
    check = RowCheck()
    lights.set(Light.WHITE)
    _settle(camera, clock, settle_s)
    white = _reference(camera, 3)
    lights.set(Light.UV)
    _settle(camera, clock, settle_s)
    uv = _reference(camera, 3)
    check.reference(Light.WHITE, white)
    check.reference(Light.UV, uv)
    contrast = np.abs((uv[1] - uv[0]) - (white[1] - white[0]))
    if float(np.mean(contrast >= MIN_CONTRAST)) < 0.25:
        raise CalibrationError(
            "the frames hardly change between white and UV light (mean G−B differs by "
            f"{float(np.median(contrast)):.1f} grey levels): are both LED strings on the "
            "configured ports, and does the hub really switch VBUS?"
        )
    rng = random.Random(seed)
    current = Light.UV
    samples: list[Sample] = []
    period = 1.0 / camera.fps
    rows = camera.height
    line: Calibration | None = None
    for j in range(switches):
        frame = camera.read()
        now = clock.now()
        if line is None:
            t_req = now + rng.random() * period  # any phase, until a first line is known
        else:
            # aim near the top and the bottom alternately: a wide spread of points pins
            # the line's slope (the readout), and far enough inside that jitter rarely
            # pushes a change out of the frame (dropping those would bias the slope)
            row = rows * (0.2 if j % 2 else 0.8) + rng.uniform(-0.04, 0.04) * rows
            m = 1
            while True:
                t_change = frame.t + m * period + frame.exposure_s / 2
                t_change += row * line.readout_s / rows
                if t_change - line.latency_s >= now:
                    break
                m += 1
            t_req = t_change - line.latency_s
        clock.sleep(t_req - clock.now())
        current = Light.WHITE if current == Light.UV else Light.UV
        t_req = lights.set(current).t
        for _ in range(spacing):
            frame = camera.read()
            v = check.check(row_means(frame.image))
            e = v.edge
            # r½ may lie outside the frame when its ramp is cut: still a good point, and
            # keeping it avoids a selection bias on the jitter at the frame's edges
            if e is not None and e.precise and e.after == current:
                samples.append(Sample(t_req, frame.t, e.row, current, e.slope))
        if j >= 11 and j % 4 == 3 and len(samples) >= 6:
            try:
                line = fit(samples, rows, frame.exposure_s)
            except CalibrationError:
                line = None
    lights.set(Light.OFF)
    return samples, switches


def refer_to_measured_readout(
    cal: Calibration, frame: Frame, exposure_s: float, stamp: str | None
) -> Calibration:
    """Re-refer the latency to exposure starts computed with the measured readout."""
    t_raw = getattr(frame, "t_raw", None)
    if stamp is None or t_raw is None or getattr(frame, "t_source", "") == "fps":
        return cal
    shift = exposure_start(t_raw, exposure_s, cal.readout_s, stamp) - frame.t
    return Calibration(**{**cal.__dict__, "latency_s": cal.latency_s + shift})


def write_figures(toml_text: str, values: dict[str, dict[str, float]]) -> str:
    """`toml_text` with `key = value` set in each `[section]` (added where missing),
    comments and layout kept."""
    out: list[str] = []
    section = ""
    seen: dict[str, set[str]] = {s: set() for s in values}

    def flush_missing(sec: str) -> None:
        for key, v in values.get(sec, {}).items():
            if key not in seen[sec]:
                out.append(f"{key} = {v:.4g}\n")
                seen[sec].add(key)

    lines = toml_text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    for line in lines:
        m = re.match(r"\s*\[([^\[\]]+)\]\s*(#.*)?$", line)
        if m:
            if section in values:
                # insert before the trailing blank lines of the section
                tail: list[str] = []
                while out and not out[-1].strip():
                    tail.append(out.pop())
                flush_missing(section)
                out.extend(tail)
            section = m.group(1).strip()
        km = re.match(r"(\s*)([A-Za-z_][A-Za-z0-9_]*)(\s*=\s*)([^#\n]*?)(\s*#.*)?(\n?)$", line)
        if km and section in values and km.group(2) in values[section]:
            key = km.group(2)
            line = f"{km.group(1)}{key}{km.group(3)}{values[section][key]:.4g}{km.group(5) or ''}\n"
            seen[section].add(key)
        out.append(line)
    if section in values:
        flush_missing(section)
    for sec in values:
        if seen[sec] != set(values[sec]):
            out.append(f"\n[{sec}]\n")
            flush_missing(sec)
    return "".join(out)
