"""Robot link figures against the emulators, over real transports.

    .venv/bin/python benchmarks/bench_robot_links.py [--n 1000]

Per link it prints:
- round trip: one protocol exchange, measured synchronously on the session (e-puck2
  sercom chain `BC l r AF BB 00` → 8 bytes; Wi-Fi 21-byte packet → 0x02 + 104 bytes;
  kh4server `R` → `r,l,r`);
- command latency: `set_wheel_speeds()` on the caller's thread until the emulated
  robot's wheels take the new speed (through the driver thread);
- dead-man: from the last refresh until the emulated robot stops (default 0.5 s).
The Khepera-over-SSH line needs an sshd binary (it starts one on loopback).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rig.clock import SystemClock
from rig.robots.epuck2 import codec as ecodec
from rig.robots.epuck2.driver import connect_epuck2
from rig.robots.epuck2.emulator import Epuck2Emulator
from rig.robots.khepera4 import codec as kcodec
from rig.robots.khepera4.driver import connect_khepera4
from rig.robots.khepera4.emulator import Kh4Emulator
from rig.robots.khepera4.session import Kh4Session
from rig.transport import open_transport
from rig.transport.stream import StreamReader


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


def fmt(xs: list[float]) -> str:
    ms = [x * 1000 for x in xs]
    return f"median {statistics.median(ms):7.3f} ms   p99 {pct(ms, 0.99):7.3f} ms   (n={len(ms)})"


def rt_sercom(url: str, n: int) -> list[float]:
    t = open_transport(url)
    r = StreamReader(t)
    r.drain(0.05, 0.5)
    t.write(ecodec.RESYNC + b"V\r")
    r.drain(0.1, 1.0)
    chain = ecodec.encode_chain([ecodec.SetSpeeds(0, 0), ecodec.GetSteps(), ecodec.GetSpeeds()])
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        t.write(chain)
        r.read_exactly(8, 1.0)
        out.append(time.perf_counter() - t0)
    t.close()
    return out


def rt_wifi(url: str, n: int) -> list[float]:
    t = open_transport(url)
    parser = ecodec.WifiReplyParser()
    pkt = ecodec.encode_wifi_packet(ecodec.Actuators(), sensors=True)
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        t.write(pkt)
        got: list[Any] = []
        while not got:
            got = [e for e in parser.feed(t.read(65536, 1.0)) if not isinstance(e, ecodec.Garbage)]
        out.append(time.perf_counter() - t0)
    t.close()
    return out


def rt_kh4(url: str, n: int) -> list[float]:
    s = Kh4Session(open_transport(url))
    s.handshake()
    cmd = kcodec.encode("R")
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        s.ask(cmd)
        out.append(time.perf_counter() - t0)
    s.close()
    return out


def command_latency(robot: Any, wheels: Callable[[], int], trials: int) -> list[float]:
    out = []
    for i in range(trials):
        v = 100 + (i % 2) * 50  # alternate so every command is a change
        t0 = time.perf_counter()
        robot.set_native_speeds(v, v)
        while wheels() != v:
            time.sleep(0.0002)
        out.append(time.perf_counter() - t0)
    return out


def deadman(robot: Any, wheels: Callable[[], int], trials: int) -> list[float]:
    out = []
    for _ in range(trials):
        robot.set_native_speeds(200, 200)
        t0 = time.perf_counter()
        while wheels() != 200:
            time.sleep(0.0002)
        while wheels() != 0:
            time.sleep(0.0002)
        out.append(time.perf_counter() - t0)
    return out


def bench(label: str, rt: list[float], robot: Any, wheels: Callable[[], int], n: int) -> None:
    lat = command_latency(robot, wheels, max(20, n // 5))
    dm = deadman(robot, wheels, 5)
    robot.close()
    print(f"{label}")
    print(f"  round trip      {fmt(rt)}")
    print(f"  command latency {fmt(lat)}")
    print(f"  dead-man 0.5 s  stops after {min(dm):.3f}..{max(dm):.3f} s (n={len(dm)})")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=1000, help="round trips per link")
    args = p.parse_args()
    clock = SystemClock()

    emu = Epuck2Emulator()
    url = emu.serve_pty()
    rt = rt_sercom(url, args.n)
    bench(
        "e-puck2, binary sercom over a pty (serial://)",
        rt,
        connect_epuck2("e", url, clock),
        lambda: emu.model.left,
        args.n,
    )
    url = emu.serve_tcp()
    rt = rt_wifi(url, args.n)
    bench(
        "e-puck2, Wi-Fi packets over loopback TCP",
        rt,
        connect_epuck2("e", url, clock),
        lambda: emu.model.left,
        args.n,
    )
    emu.close()

    kemu = Kh4Emulator()
    url = kemu.serve_pty()
    rt = rt_kh4(url, args.n)
    bench(
        "Khepera IV, kh4server over a pty (serial://)",
        rt,
        connect_khepera4("k", url, clock),
        lambda: kemu.model.left,
        args.n,
    )
    kemu.close()

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from sshd_server import SshdUnavailable, start_sshd

    try:
        sshd = start_sshd(Path(tempfile.mkdtemp(prefix="rig-bench-sshd-")))
    except SshdUnavailable as e:
        print(f"Khepera IV over SSH: skipped ({e})")
        return
    try:
        # The emulator runs in the far process, out of sight: latency and dead-man
        # are read from the driver's view of the speed the robot confirmed (`d`).
        url = sshd.url(sshd.python_command("-m", "rig.robots.khepera4.emulator", "--stdio"))
        rt = rt_kh4(url, args.n)
        robot = connect_khepera4("k", url, clock)
        bench(
            "Khepera IV, kh4server over a real OpenSSH channel (ssh://, loopback)",
            rt,
            robot,
            lambda: robot.link.snapshot().sent[0],
            args.n,
        )
    finally:
        sshd.stop()


if __name__ == "__main__":
    main()
