"""`rig doctor`: open every configured device, say OK or why not, and time a
round trip on each. Devices are opened one at a time and always closed (and so
stopped, levelled, switched off) before the next. A failing device comes with
the one next step, a working one with the warnings it deserves
(`rig.doctor_advice`); `check_forms` checks the URLs without opening anything."""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from rig import doctor_advice as advice
from rig.clock import SystemClock
from rig.config import RigConfig
from rig.devices import Light
from rig.rig import open_device
from rig.transport.url import redact

DEVICE_KEYS = ("robots", "guide", "lights", "camera", "tilt")


@dataclass(frozen=True)
class Check:
    device: str
    url: str
    ok: bool
    detail: str
    median_ms: float | None = None
    p99_ms: float | None = None
    next_step: str = ""  # a failure: the one thing to do about it
    warnings: tuple[str, ...] = ()  # a device that works but is not right yet
    simulated: bool = False


def _timed(fn: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def _stats(samples: list[float]) -> tuple[float | None, float | None]:
    if not samples:
        return None, None
    s = sorted(samples)
    return 1e3 * statistics.median(s), 1e3 * s[min(len(s) - 1, int(0.99 * len(s)))]


Probe = tuple[str, list[float], list[str]]  # detail, round trips (s), warnings


def _probe_robot(dev: Any, url: str) -> Probe:
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        dev.stop()  # keeps the dead-man fed, moves nothing
        time.sleep(0.05)
    st = dev.state()
    link = getattr(dev, "link", None)
    rtts = list(link.stats().round_trips_s) if link is not None else []
    battery = f", battery {st.battery_v:.2f} V" if st.battery_v is not None else ""
    return f"odometry {st.left_mm:.1f}/{st.right_mm:.1f} mm{battery}", rtts, []


def _probe_guide(dev: Any, url: str) -> Probe:
    st = dev.state()
    # a line round trip: GRBL answers `ok` to a zero dwell as soon as the planner is empty
    times = _timed(lambda: dev.command("G4 P0"), 10) if hasattr(dev, "command") else []
    return f"z {st.z_mm:.2f} mm, {st.status}", times, []


def _probe_lights(dev: Any, url: str) -> Probe:
    times = _timed(lambda: dev.set(Light.OFF), 10)
    ports = getattr(dev, "port_power", lambda: None)()
    return f"off; port power {ports}" if ports is not None else "off", times, []


def _probe_camera(dev: Any, url: str) -> Probe:
    frames = []
    t0 = time.monotonic()
    for _ in range(10):
        frames.append(dev.read())
    el = time.monotonic() - t0
    h, w = frames[-1].image.shape[:2]
    intervals = [b.t - a.t for a, b in itertools.pairwise(frames)]
    fps = 1 / statistics.median(intervals) if intervals and statistics.median(intervals) > 0 else 0
    controls = getattr(dev, "controls", None)  # live cameras say what V4L2 accepted
    warnings = advice.camera_warnings(url, controls) if isinstance(controls, dict) else []
    return f"{w}x{h}, {fps:.1f} fps by timestamps, 10 frames in {el:.2f} s", [], warnings


def _probe_tilt(dev: Any, url: str) -> Probe:
    hello = getattr(dev, "hello", None)
    if callable(hello):
        hello = hello()
    times = _timed(lambda: dev.request("ping"), 10) if hasattr(dev, "request") else []
    st = dev.state()
    fw = (
        f"firmware {hello.get('firmware', hello.get('version', '?'))}, "
        if isinstance(hello, dict)
        else ""
    )
    meas = f"{st.measured_tilt_deg:.2f}°" if st.measured_tilt_deg is not None else "unmeasured"
    raw = dev.request("get_state") if hasattr(dev, "request") else None
    warnings = (
        advice.tilt_warnings(url, hello if isinstance(hello, dict) else None, raw)
        if isinstance(raw, dict)
        else []
    )
    return f"{fw}measured tilt {meas}", times, warnings


PlanItem = tuple[str, str, str, str, Any, Callable[[Any, str], Probe]]


def _plan(cfg: RigConfig, only: Sequence[str] = ()) -> list[PlanItem]:
    """(name, key, url, kind, device config, probe) for the devices `only` selects:
    empty = all; "robots", "guide", "lights", "camera", "tilt", or a robot's name."""
    plan: list[PlanItem] = []
    for r in cfg.robots:
        plan.append((f"robot {r.name} ({r.kind})", r.name, r.url, r.kind, r, _probe_robot))
    plan.append(("guide", "guide", cfg.guide.url, "guide", cfg.guide, _probe_guide))
    plan.append(("lights", "lights", cfg.lights.url, "lights", cfg.lights, _probe_lights))
    plan.append(("camera", "camera", cfg.camera.url, "camera", cfg.camera, _probe_camera))
    if cfg.tilt is not None:
        plan.append(("tilt platform", "tilt", cfg.tilt.url, "tilt", cfg.tilt, _probe_tilt))
    if not only:
        return plan
    robots = {r.name for r in cfg.robots}
    return [
        p for p in plan if p[1] in only or ("robots" in only and p[1] in robots and p[3] != "tilt")
    ]


def known_devices(cfg: RigConfig) -> list[str]:
    """What `--only` takes for this config."""
    names = [*DEVICE_KEYS, *(r.name for r in cfg.robots)]
    return [n for n in names if n != "tilt" or cfg.tilt is not None]


def run_doctor(cfg: RigConfig, only: Sequence[str] = ()) -> Iterator[Check]:
    clock = SystemClock()
    for name, _key, raw_url, kind, dev_cfg, probe in _plan(cfg, only):
        url = redact(raw_url)  # a password in a URL is refused; never print it
        if url == "sim":
            yield Check(name, url, True, "simulated (nothing to open)", simulated=True)
            continue
        dev = None
        try:
            dev = open_device(kind, dev_cfg, clock)
            detail, samples, warnings = probe(dev, url)
            if kind == "guide" and isinstance(getattr(dev, "settings", None), dict):
                warnings += advice.guide_warnings(dev.settings, dev_cfg, cfg.path)
            med, p99 = _stats(samples)
            yield Check(name, url, True, detail, med, p99, warnings=tuple(warnings))
        except Exception as e:
            msg = f"{type(e).__name__}: {e}"
            yield Check(name, url, False, msg, next_step=advice.next_step(kind, url, msg, cfg.path))
        finally:
            if dev is not None:
                try:
                    dev.close()
                except Exception as e:
                    msg = f"closing failed: {e}"
                    step = advice.next_step(kind, url, msg, cfg.path)
                    yield Check(name, url, False, msg, next_step=step)


def check_forms(cfg: RigConfig, only: Sequence[str] = ()) -> Iterator[Check]:
    """Every device URL checked for its form only (scheme, path, options a driver
    takes), the same way the drivers check them, with no device and no network."""
    for name, _key, raw_url, kind, _dev_cfg, _probe in _plan(cfg, only):
        url = redact(raw_url)
        if url == "sim":
            yield Check(name, url, True, "simulated", simulated=True)
            continue
        try:
            what = url_form(kind, raw_url)
        except Exception as e:
            msg = f"{type(e).__name__}: {e}"
            yield Check(name, url, False, msg, next_step=f"fix the URL: {advice.section(kind)}")
        else:
            yield Check(name, url, True, f"URL form OK ({what}); not opened")


def url_form(kind: str, url: str) -> str:
    """What kind of link a device URL names; raises ValueError/DeviceError if a
    driver would refuse its form."""
    from urllib.parse import urlsplit

    from rig.transport import check_url, scheme_of

    parts = urlsplit(url)
    scheme = parts.scheme
    if kind == "lights":
        from rig.lighting.usbhub import parse_selector

        if scheme not in ("usbhub", "fakehub") or parts.path not in ("", "/"):
            raise ValueError("expected usbhub://LOCATION or usbhub://VID:PID, or fakehub://")
        parse_selector(parts.netloc or "1-1")
        return f"USB hub {parts.netloc or '1-1'}"
    if kind == "camera":
        return _camera_form(parts.scheme, parts.netloc, parts.path, parts.query)
    if scheme == "emulator" and kind in ("guide", "tilt"):
        return "in-process emulator"
    default_port = 8765 if kind == "tilt" else None
    check_url(url, default_port=default_port)
    return {"serial": "serial port", "tcp": "TCP", "ssh": "SSH", "mem": "in-memory"}.get(
        scheme_of(url), scheme
    )


def _camera_form(scheme: str, netloc: str, path: str, query: str) -> str:
    from urllib.parse import parse_qs

    from rig.camera.frame import STAMPS

    options = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    known = {"opencv": {"api", "stamp", "fourcc"}, "file": {"pace", "loop", "start"}}.get(scheme)
    if known is None or not (path or (scheme == "opencv" and netloc.isdigit())):
        raise ValueError("expected opencv://INDEX, opencv:///dev/videoN or file:///PATH")
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"unknown option {unknown[0]!r} (known: {', '.join(sorted(known))})")
    if options.get("stamp", "eof") not in STAMPS:
        raise ValueError(f"stamp={options['stamp']!r}, expected one of {', '.join(STAMPS)}")
    return "OpenCV capture" if scheme == "opencv" else "file playback"


def ready_command(cfg: RigConfig, checks: Sequence[Check]) -> str:
    """The sweep a rig whose every check passed is ready for; every device simulated
    means `--sim`. Empty if some devices are simulated and others not (a real sweep
    needs every URL)."""
    from rig.robots.select import NoRobotForDish, choose_robot

    sims = {c.simulated for c in checks}
    if len(sims) != 1:
        return ""
    dish = ""
    for d in cfg.catalog.dishes:
        try:
            choose_robot(d, cfg.robots)
        except NoRobotForDish:
            continue
        dish = d.name
        break
    sim = " --sim" if sims == {True} else ""
    return (
        f"rig sweep{sim} --config {cfg.path} --dish {dish or 'NAME'} --seconds 30 --out first.mcap"
    )
