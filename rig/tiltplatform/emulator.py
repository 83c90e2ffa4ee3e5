"""Run the real tilt firmware on this PC, against its closed-loop fake hardware.

`python -m tiltfw --fake-hardware` is started as a subprocess from
`firmware/pi_zero/`, so `rig emulate`, the tests and the benchmarks exercise the
same code the Pi runs, over real TCP. This needs a source checkout: the
firmware is not part of the installed `rig` package (it is deployed to the Pi
as its own bundle), so the directory is located relative to this file, or
given explicitly.
"""

from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

from rig.devices import DeviceError, DeviceTimeout


def firmware_dir() -> Path:
    """firmware/pi_zero of the checkout this package was imported from."""
    candidate = Path(__file__).resolve().parents[2] / "firmware" / "pi_zero"
    if not (candidate / "tiltfw" / "__main__.py").is_file():
        raise DeviceError(
            f"tilt firmware not found at {candidate}: the emulator and `rig tilt deploy` "
            "need a source checkout of rig (firmware/pi_zero is not installed with the package)"
        )
    return candidate


class TiltEmulator:
    """A firmware process on loopback. Use as a context manager, or start()/stop().

    with TiltEmulator(watchdog_s=0.3) as emu:
        client = TiltClient(emu.url, clock)
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        watchdog_s: float | None = None,
        extra_args: Sequence[str] = (),
        firmware: Path | None = None,
        python: str = sys.executable,
        startup_timeout_s: float = 10.0,
        log_path: Path | None = None,
        on_plant: Callable[[float, float, float, float], None] | None = None,
    ) -> None:
        """`on_plant(t, tilt_deg, direction_deg, heave_mm)` is told the fake platform's
        true pose as it moves (the firmware's `--fake-report-pose`), on a thread of
        its own: what tilts the dish in the emulated rig's twin world (rig.twin)."""
        self._host = host
        self._port = port
        self._watchdog_s = watchdog_s
        self._extra = list(extra_args)
        self._firmware = firmware
        self._python = python
        self._startup_timeout_s = startup_timeout_s
        self._log_path = log_path
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        self._drain: threading.Thread | None = None
        self.url = ""
        self.ready: dict[str, object] = {}
        self._on_plant = on_plant

    def command(self) -> list[str]:
        cmd = [self._python, "-m", "tiltfw", "--fake-hardware", "--exit-on-stdin-eof"]
        cmd += ["--host", self._host]
        cmd += ["--port", str(self._port)]
        if self._watchdog_s is not None:
            cmd += ["--watchdog-s", str(self._watchdog_s)]
        if self._on_plant is not None:
            cmd += ["--fake-report-pose"]
        return cmd + self._extra

    def start(self) -> str:
        """Start the firmware and wait until it listens; returns its tcp:// URL."""
        if self._proc is not None:
            return self.url
        cwd = self._firmware or firmware_dir()
        # Firmware logs go to a file (or nowhere): an unread stderr pipe would
        # eventually block the firmware's event loop.
        stderr: IO[bytes] | int = subprocess.DEVNULL
        if self._log_path is not None:
            self._log = self._log_path.open("ab")
            stderr = self._log
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONDONTWRITEBYTECODE="1")
        env.pop("PYTHONPATH", None)  # the firmware must stand on its own
        # stdin is a pipe only we hold open: if this process dies without stop() (a
        # kill, a crash), the firmware reads EOF, levels and exits instead of living on.
        self._proc = subprocess.Popen(
            self.command(),
            cwd=cwd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=stderr,
            env=env,
        )
        try:
            line, rest = self._read_ready_line()
        except BaseException:
            self.stop()
            raise
        self.ready = json.loads(line)
        self.url = str(self.ready["url"])
        assert self._proc.stdout is not None
        self._drain = threading.Thread(
            target=_drain,
            args=(self._proc.stdout, rest, self._on_plant),
            name="tiltfw-stdout",
            daemon=True,
        )
        self._drain.start()
        return self.url

    def _read_ready_line(self) -> tuple[bytes, bytes]:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        deadline = time.monotonic() + self._startup_timeout_s
        buf = b""
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while b"\n" not in buf:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DeviceTimeout(
                        f"tilt emulator did not start listening within {self._startup_timeout_s} s"
                    )
                if not sel.select(left):
                    continue
                chunk = os.read(proc.stdout.fileno(), 4096)
                if not chunk:
                    code = proc.wait(timeout=5)
                    raise DeviceError(
                        f"tilt emulator exited with status {code} before listening "
                        f"(command: {' '.join(self.command())})"
                    )
                buf += chunk
        line, _, rest = buf.partition(b"\n")
        return line, rest

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM (the firmware levels, then exits); SIGKILL if it hangs."""
        proc, self._proc = self._proc, None
        code = None
        if proc is not None:
            if proc.poll() is None:
                proc.terminate()
            try:
                code = proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait(timeout=timeout_s)
            for pipe in (proc.stdin, proc.stdout):
                if pipe is not None:
                    pipe.close()
        if self._log is not None:
            self._log.close()
            self._log = None
        return code

    def __enter__(self) -> TiltEmulator:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def _drain(
    stream: IO[bytes],
    rest: bytes,
    on_plant: Callable[[float, float, float, float], None] | None,
) -> None:
    """Reads the firmware's stdout to its end (an unread pipe would block it),
    handing the fake platform's pose reports to `on_plant`."""
    fd = stream.fileno()
    buf = rest
    try:
        while True:
            *lines, buf = buf.split(b"\n")
            for line in lines:
                if on_plant is not None:
                    _plant(line, on_plant)
            chunk = os.read(fd, 65536)
            if not chunk:
                return
            buf += chunk
    except (OSError, ValueError):
        pass


def _plant(line: bytes, on_plant: Callable[[float, float, float, float], None]) -> None:
    try:
        msg = json.loads(line)
        if msg.get("event") != "plant":
            return
        pose = (float(msg["t"]), float(msg["tilt_deg"]), float(msg["direction_deg"]))
        heave = float(msg.get("heave_mm", 0.0))
    except (ValueError, KeyError, TypeError, AttributeError):
        return
    on_plant(*pose, heave)
