"""Guide and lights figures: GRBL round trips against the emulator over a real pty,
and light switches through pyusb with the fake hub backend.

    .venv/bin/python benchmarks/bench_guide_lights.py [--n 2000]

Prints median and p99 of:
- GRBL line round trip through the driver: `command("G90")`, from the caller's
  write to the caller waking on the `ok` (reader thread, parser, condition);
- GRBL `?` round trip on the bare serial transport (codec only, no driver threads);
- light switch: `Lights.set()` alternating white/UV (two control transfers each:
  the lit port off, the other on), on a USB2 hub and on a USB3 pair (four);
- one bare control transfer through pyusb's usb.core into the fake backend.

These are software figures: the pty and the fake backend answer in microseconds.
A real UNO adds the USB-serial bridge latency and 115200-baud wire time (≈ 0.35 ms
per 4-byte line each way); a real hub adds the bus (about a millisecond per
transfer on USB2, more with host jitter) and then VBUS rise/fall time, which no
request acknowledges.
"""

from __future__ import annotations

import argparse
import statistics
import time

from rig.clock import SystemClock
from rig.config import LightsConfig
from rig.devices import Light
from rig.guide import codec
from rig.guide.driver import GrblGuide
from rig.guide.emulator import GrblEmulator
from rig.lighting import hubproto as hp
from rig.lighting import open_lights
from rig.lighting.fakehub import default_hubs, make_backend
from rig.lighting.usbhub import transfer
from rig.transport import open_transport


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


def show(name: str, xs: list[float]) -> None:
    ms = [x * 1000 for x in xs]
    print(
        f"{name:<44} median {statistics.median(ms):7.3f} ms   p99 {pct(ms, 0.99):7.3f} ms"
        f"   (n={len(ms)})"
    )


def bench_grbl_driver(n: int) -> list[float]:
    with GrblEmulator({22: 0, 20: 0}) as emu:
        guide = GrblGuide(
            open_transport(emu.url), travel_mm=300, speed_mm_s=23, clock=SystemClock()
        ).connect()
        try:
            for _ in range(20):
                guide.command("G90")
            out = []
            for _ in range(n):
                t0 = time.perf_counter()
                guide.command("G90")
                out.append(time.perf_counter() - t0)
            return out
        finally:
            guide.close()


def bench_grbl_status_raw(n: int) -> list[float]:
    with GrblEmulator({22: 0, 20: 0}) as emu:
        t = open_transport(emu.url)
        parser = codec.GrblParser()
        try:
            deadline = time.monotonic() + 2
            while not any(isinstance(e, codec.Banner) for e in parser.feed(t.read(256, 2.0))):
                if time.monotonic() > deadline:
                    raise RuntimeError("no banner from the emulator")
            out = []
            for _ in range(n):
                t0 = time.perf_counter()
                t.write(codec.STATUS_QUERY)
                while not any(isinstance(e, codec.Status) for e in parser.feed(t.read(256, 1.0))):
                    pass
                out.append(time.perf_counter() - t0)
            return out
        finally:
            t.close()


def bench_lights(n: int, url: str) -> list[float]:
    backend = make_backend(default_hubs())
    lights = open_lights(LightsConfig(url=url), SystemClock(), backend=backend)
    try:
        out = []
        for i in range(n):
            light = Light.WHITE if i % 2 == 0 else Light.UV
            t0 = time.perf_counter()
            lights.set(light)
            out.append(time.perf_counter() - t0)
        return out
    finally:
        lights.close()


def bench_bare_transfer(n: int) -> list[float]:
    import usb.core

    backend = make_backend(default_hubs())
    dev = usb.core.find(backend=backend, bus=1, port_numbers=(1,))
    out = []
    for i in range(n):
        req = hp.set_port_power(1, i % 2 == 0)
        t0 = time.perf_counter()
        transfer(dev, req, "bench")
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="samples per figure")
    args = ap.parse_args()
    show("GRBL line round trip (driver, pty)", bench_grbl_driver(args.n))
    show("GRBL '?' round trip (bare transport, pty)", bench_grbl_status_raw(args.n))
    show("light switch, USB2 hub (2 transfers)", bench_lights(args.n, "fakehub://1-1"))
    show("light switch, USB3 pair (4 transfers)", bench_lights(args.n, "fakehub://1-3"))
    show("one control transfer (pyusb -> fake backend)", bench_bare_transfer(args.n))


if __name__ == "__main__":
    main()
