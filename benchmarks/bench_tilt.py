"""Tilt platform figures: closed-loop accuracy, watchdog reaction, client latency, deploy.

    .venv/bin/python benchmarks/bench_tilt.py [--quick] [--no-deploy]

1. Commanded vs measured tilt over a sweep of 0-15° x 0-360°, through the real
   firmware code (kinematics → pulses → fake servos → forward kinematics → fake
   MPU9250 registers → driver → level calibration → fusion) on a virtual clock,
   so the whole grid takes seconds; then a spot check of the same over TCP with
   the firmware running as a separate process (emulator) in real time.
2. Watchdog reaction: a raw client commands a tilt and goes silent; an observer
   polls every 5 ms for the trip; default 1 s watchdog.
3. Client call latency (set_tilt / state, the capture loop's side) and request RTT.
4. Deploy time against a loopback OpenSSH server (tests/sshd_server.py), if sshd exists.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware" / "pi_zero"


def pointing_error_deg(t1: float, p1: float, t2: float, p2: float) -> float:
    def normal(t: float, p: float) -> tuple[float, float, float]:
        t, p = math.radians(t), math.radians(p)
        return (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))

    a, b = normal(t1, p1), normal(t2, p2)
    return math.degrees(math.acos(min(1.0, sum(x * y for x, y in zip(a, b, strict=True)))))


def summarize(name: str, values: list[float], unit: str = "°") -> str:
    return (
        f"{name:<28} max {max(values):6.3f}{unit}  mean {statistics.fmean(values):6.3f}{unit}"
        f"  (n={len(values)})"
    )


# --- 1a. closed loop on a virtual clock -------------------------------------------------------


def closed_loop_grid(
    tilts: list[float], directions: list[float], seed: int
) -> dict[str, list[float]]:
    sys.path.insert(0, str(FIRMWARE))
    from tiltfw.config import FirmwareConfig
    from tiltfw.device import Device
    from tiltfw.hardware import FakeOptions, open_fake
    from tiltfw.protocol import Request

    clock = [100.0]

    def sleep(s: float) -> None:
        clock[0] += s

    cfg = FirmwareConfig()
    hw = open_fake(cfg, FakeOptions(seed=seed), now=lambda: clock[0], sleep=sleep)
    dev = Device(cfg, hw.servos, hw.sensor)
    dev.start(clock[0])
    dev.connect(1, "bench")

    def run(seconds: float) -> None:
        for _ in range(round(seconds / 0.02)):
            clock[0] += 0.02
            dev.tick(clock[0])
            dev.handle(1, Request(0, "ping", {}), clock[0])  # feeds the watchdog

    dev.handle(1, Request(1, "calibrate_level", {}), clock[0])
    run(1.5)
    out: dict[str, list[float]] = {"tilt": [], "pointing": [], "direction": []}
    for tilt in tilts:
        for direction in directions:
            dev.handle(
                1, Request(2, "set_tilt", {"tilt_deg": tilt, "direction_deg": direction}), clock[0]
            )
            run(2.0)  # ≤ 0.5 s slew at 30°/s, then ~3 filter time constants
            m = dev.handle(1, Request(3, "get_state", {}), clock[0])["measured"]
            out["tilt"].append(abs(m["tilt_deg"] - tilt))
            if tilt > 0:
                out["pointing"].append(
                    pointing_error_deg(tilt, direction, m["tilt_deg"], m["direction_deg"])
                )
            if tilt >= 2.0:
                out["direction"].append(abs((m["direction_deg"] - direction + 180) % 360 - 180))
    return out


# --- 1b. spot check over TCP ------------------------------------------------------------------


def over_tcp(poses: list[tuple[float, float]]) -> dict[str, list[float]]:
    from rig.clock import SystemClock
    from rig.tiltplatform import TiltClient, TiltEmulator

    out: dict[str, list[float]] = {"tilt": [], "pointing": []}
    with TiltEmulator() as emu:
        c = TiltClient(emu.url, SystemClock()).connect()
        try:
            c.calibrate_level()
            for tilt, direction in poses:
                c.set_tilt(tilt, direction, rate_dps=60.0)
                c.wait_until_settled(5.0, min_age_s=0.05)
                time.sleep(1.5)
                s = c.state()
                assert s.measured_tilt_deg is not None and s.measured_direction_deg is not None
                out["tilt"].append(abs(s.measured_tilt_deg - tilt))
                out["pointing"].append(
                    pointing_error_deg(
                        tilt, direction, s.measured_tilt_deg, s.measured_direction_deg
                    )
                )
        finally:
            c.close()
    return out


# --- 2. watchdog ------------------------------------------------------------------------------


def _raw(url: str) -> tuple[socket.socket, Any]:
    host, port = url.removeprefix("tcp://").rsplit(":", 1)
    s = socket.create_connection((host, int(port)))
    return s, s.makefile("rwb")


def _call(f: Any, obj: dict[str, Any]) -> dict[str, Any]:
    f.write((json.dumps(obj) + "\n").encode())
    f.flush()
    reply: dict[str, Any] = json.loads(f.readline())
    return reply


def watchdog(runs: int) -> tuple[list[float], list[float]]:
    from rig.tiltplatform import TiltEmulator

    trip, level = [], []
    with TiltEmulator() as emu:  # firmware default: 1 s
        for _ in range(runs):
            ctrl, cf = _raw(emu.url)
            obs, of = _raw(emu.url)
            _call(
                cf,
                {"id": 1, "cmd": "set_tilt", "tilt_deg": 10, "direction_deg": 45, "rate_dps": 60},
            )
            last_valid = time.monotonic()
            tripped_at = None
            while True:
                st = _call(of, {"id": 2, "cmd": "get_state"})["result"]
                now = time.monotonic()
                if tripped_at is None and st["watchdog"]["state"] == "tripped":
                    tripped_at = now
                    trip.append(now - last_valid)
                if tripped_at is not None and st["commanded"]["tilt_deg"] == 0.0:
                    level.append(now - last_valid)
                    break
                time.sleep(0.005)
            ctrl.close()
            obs.close()
            time.sleep(0.1)
    return trip, level


# --- 3. client latency ------------------------------------------------------------------------


def latency(n: int) -> dict[str, list[float]]:
    from rig.clock import SystemClock
    from rig.tiltplatform import TiltClient, TiltEmulator

    out: dict[str, list[float]] = {"set_tilt": [], "state": [], "rtt": []}
    with TiltEmulator() as emu:
        c = TiltClient(emu.url, SystemClock()).connect()
        try:
            for i in range(n):
                t0 = time.perf_counter()
                c.set_tilt(5.0 + (i % 10), float(i % 360))
                t1 = time.perf_counter()
                c.state()
                t2 = time.perf_counter()
                c.request("ping")
                t3 = time.perf_counter()
                out["set_tilt"].append((t1 - t0) * 1e6)
                out["state"].append((t2 - t1) * 1e6)
                out["rtt"].append((t3 - t2) * 1e3)
        finally:
            c.close()
    return out


# --- 4. deploy --------------------------------------------------------------------------------


def deploy_times(runs: int) -> list[tuple[float, dict[str, float]]] | str:
    sys.path.insert(0, str(ROOT / "tests"))
    from sshd_server import SshdUnavailable, start_sshd

    from rig.tiltplatform.deploy import DeployOptions, deploy

    with tempfile.TemporaryDirectory() as tmp:
        try:
            sshd = start_sshd(Path(tmp) / "sshd")
        except SshdUnavailable as e:
            return f"skipped: {e}"
        pi = Path(tmp) / "pi"
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        restart = (
            "cd {install_dir} && (if [ -f fw.pid ]; then kill $(cat fw.pid) 2>/dev/null; "
            "sleep 0.3; fi; nohup {python} {bundle} --fake-hardware --host 127.0.0.1 "
            "--port {port} --config {config} "
            "> fw.log 2>&1 < /dev/null & echo $! > fw.pid)"
        )
        opts = DeployOptions(
            port=sshd.port,
            key_file=sshd.client_key,
            known_hosts=sshd.known_hosts,
            install_dir=str(pi),
            firmware_port=port,
            restart_cmd=restart,
            python=sshd.python,
        )
        out = []
        try:
            for _ in range(runs):
                r = deploy(f"{sshd.user}@{sshd.host}", opts)
                out.append((r.seconds, r.steps_s))
        finally:
            pid = pi / "fw.pid"
            if pid.exists():
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid.read_text()), signal.SIGTERM)
            sshd.stop()
        return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="coarser grid, fewer repetitions")
    ap.add_argument("--no-deploy", action="store_true")
    args = ap.parse_args()

    step_t, step_d = (5.0, 45.0) if args.quick else (1.5, 15.0)
    tilts = [round(i * step_t, 3) for i in range(int(15.0 / step_t) + 1)]
    directions = [i * step_d for i in range(int(360 / step_d))]
    t0 = time.monotonic()
    grid = closed_loop_grid(tilts, directions, seed=1)
    print(
        f"1. commanded vs measured, virtual clock: tilts {tilts[0]}..{tilts[-1]}° step {step_t}°, "
        f"directions 0..{directions[-1]:.0f}° step {step_d:.0f}° "
        f"({time.monotonic() - t0:.1f} s wall)"
    )
    print("   " + summarize("|measured − commanded| tilt", grid["tilt"]))
    print("   " + summarize("pointing (normal vs normal)", grid["pointing"]))
    print("   " + summarize("direction error (tilt ≥ 2°)", grid["direction"]))

    poses = [(15.0, 0.0), (15.0, 135.0), (10.0, 250.0), (5.0, 45.0), (2.0, 300.0)]
    if not args.quick:
        poses += [(12.5, 90.0), (7.5, 180.0), (15.0, 315.0)]
    t0 = time.monotonic()
    tcp = over_tcp(poses)
    print(
        f"   over TCP, firmware process in real time, {len(poses)} poses "
        f"({time.monotonic() - t0:.1f} s):"
    )
    print("   " + summarize("|measured − commanded| tilt", tcp["tilt"]))
    print("   " + summarize("pointing (normal vs normal)", tcp["pointing"]))

    trip, level = watchdog(2 if args.quick else 5)
    print("2. watchdog (timeout 1.0 s): from the last valid message to ...")
    print("   " + summarize("... trip seen by an observer", trip, " s"))
    print("   " + summarize("... commanded level (10°)", level, " s"))

    lat = latency(200 if args.quick else 1000)
    print("3. client (capture-loop side, never waits on the network):")
    print("   " + summarize("set_tilt() call", lat["set_tilt"], " µs"))
    print("   " + summarize("state() call", lat["state"], " µs"))
    print("   " + summarize("request('ping') round trip", lat["rtt"], " ms"))

    if args.no_deploy:
        return
    d = deploy_times(2 if args.quick else 3)
    if isinstance(d, str):
        print(f"4. deploy: {d}")
        return
    totals = [s for s, _ in d]
    print(
        "4. deploy against a loopback OpenSSH server "
        "(bundle, connect, SFTP + rename, restart, hello):"
    )
    print("   " + summarize("total", totals, " s"))
    for step in d[-1][1]:
        print("   " + summarize(f"  {step}", [steps[step] for _, steps in d], " s"))


if __name__ == "__main__":
    main()
