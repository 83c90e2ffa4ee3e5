"""How long the real controller takes to get control of a secured tilt firmware
while hostile connections fill its slots, against an empty firmware.

The firmware runs as its own process on loopback (fake hardware, a shared
secret); the "crowd" is 8 connections that stay silent, or 8 that ping every
50 ms. Each trial: connect the PC client (TiltClient with the secret: hello,
challenge-response, first state) and send a level, timed until its reply.

    .venv/bin/python benchmarks/bench_tilt_lockout.py [trials]
"""

from __future__ import annotations

import contextlib
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

from rig.clock import SystemClock
from rig.tiltplatform import TiltClient, TiltEmulator


def crowd(url: str, n: int, ping: bool, stop: threading.Event) -> list[socket.socket]:
    host, port = url.removeprefix("tcp://").rsplit(":", 1)
    socks = [socket.create_connection((host, int(port))) for _ in range(n)]

    def pinger() -> None:
        while not stop.is_set():
            for s in socks:
                with contextlib.suppress(OSError):
                    s.sendall(b'{"id":1,"cmd":"ping"}\n')
            stop.wait(0.05)

    if ping:
        threading.Thread(target=pinger, daemon=True).start()
    return socks


def trial(url: str, secret: bytes | None) -> float:
    t0 = time.perf_counter()
    c = TiltClient(url, SystemClock(), secret=secret).connect(5.0)
    c.request("level")
    took = time.perf_counter() - t0
    c.close()
    return took


def main() -> None:
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    secret = os.urandom(16).hex().encode()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "secret"
        path.write_bytes(secret)
        path.chmod(0o600)
        print(f"load {os.getloadavg()[0]:.2f}; {trials} trials each, seconds to control")
        with TiltEmulator() as emu:
            times = [trial(emu.url, None) for _ in range(trials)]
            print(f"{'no secret':10s} median {statistics.median(times):.3f}  max {max(times):.3f}")
        with TiltEmulator(extra_args=["--secret-file", str(path)]) as emu:
            for name, n, ping in (
                ("empty", 0, False),
                ("8 idle", 8, False),
                ("8 pinging", 8, True),
            ):
                stop = threading.Event()
                socks = crowd(emu.url, n, ping, stop)
                times = [trial(emu.url, secret) for _ in range(trials)]
                stop.set()
                for s in socks:
                    s.close()
                print(f"{name:10s} median {statistics.median(times):.3f}  max {max(times):.3f}")


if __name__ == "__main__":
    main()
