"""`rig doctor`: open every configured device, say OK or why not, and time a
round trip on each. Devices are opened one at a time and always closed (and so
stopped, levelled, switched off) before the next."""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from rig.clock import SystemClock
from rig.config import RigConfig
from rig.devices import Light
from rig.rig import open_device
from rig.transport.url import redact


@dataclass(frozen=True)
class Check:
    device: str
    url: str
    ok: bool
    detail: str
    median_ms: float | None = None
    p99_ms: float | None = None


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


def _probe_robot(dev: Any) -> tuple[str, list[float]]:
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        dev.stop()  # keeps the dead-man fed, moves nothing
        time.sleep(0.05)
    st = dev.state()
    link = getattr(dev, "link", None)
    rtts = list(link.stats().round_trips_s) if link is not None else []
    battery = f", battery {st.battery_v:.2f} V" if st.battery_v is not None else ""
    return f"odometry {st.left_mm:.1f}/{st.right_mm:.1f} mm{battery}", rtts


def _probe_guide(dev: Any) -> tuple[str, list[float]]:
    st = dev.state()
    # a line round trip: GRBL answers `ok` to a zero dwell as soon as the planner is empty
    times = _timed(lambda: dev.command("G4 P0"), 10) if hasattr(dev, "command") else []
    return f"z {st.z_mm:.2f} mm, {st.status}", times


def _probe_lights(dev: Any) -> tuple[str, list[float]]:
    times = _timed(lambda: dev.set(Light.OFF), 10)
    ports = getattr(dev, "port_power", lambda: None)()
    return f"off; port power {ports}" if ports is not None else "off", times


def _probe_camera(dev: Any) -> tuple[str, list[float]]:
    frames = []
    t0 = time.monotonic()
    for _ in range(10):
        frames.append(dev.read())
    el = time.monotonic() - t0
    h, w = frames[-1].image.shape[:2]
    intervals = [b.t - a.t for a, b in itertools.pairwise(frames)]
    fps = 1 / statistics.median(intervals) if intervals and statistics.median(intervals) > 0 else 0
    return f"{w}x{h}, {fps:.1f} fps by timestamps, 10 frames in {el:.2f} s", []


def _probe_tilt(dev: Any) -> tuple[str, list[float]]:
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
    return f"{fw}measured tilt {meas}", times


def run_doctor(cfg: RigConfig) -> Iterator[Check]:
    clock = SystemClock()
    plan: list[tuple[str, str, str, Any, Callable[[Any], tuple[str, list[float]]]]] = []
    for r in cfg.robots:
        plan.append((f"robot {r.name} ({r.kind})", r.url, r.kind, r, _probe_robot))
    plan.append(("guide", cfg.guide.url, "guide", cfg.guide, _probe_guide))
    plan.append(("lights", cfg.lights.url, "lights", cfg.lights, _probe_lights))
    plan.append(("camera", cfg.camera.url, "camera", cfg.camera, _probe_camera))
    if cfg.tilt is not None:
        plan.append(("tilt platform", cfg.tilt.url, "tilt", cfg.tilt, _probe_tilt))
    for name, raw_url, kind, dev_cfg, probe in plan:
        url = redact(raw_url)  # a password in a URL is refused; never print it
        if url == "sim":
            yield Check(name, url, True, "simulated (nothing to open)")
            continue
        dev = None
        try:
            dev = open_device(kind, dev_cfg, clock)
            detail, samples = probe(dev)
            med, p99 = _stats(samples)
            yield Check(name, url, True, detail, med, p99)
        except Exception as e:
            yield Check(name, url, False, f"{type(e).__name__}: {e}")
        finally:
            if dev is not None:
                try:
                    dev.close()
                except Exception as e:
                    yield Check(name, url, False, f"closing failed: {e}")
