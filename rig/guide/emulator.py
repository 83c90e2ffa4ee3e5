"""A GRBL 1.1 board on a pty, for tests, benchmarks and `rig emulate`.

    emu = GrblEmulator().start()
    guide = GrblGuide(open_transport(emu.url), ...)   # emu.url = serial:///dev/pts/N?baud=115200
    ...
    emu.close()

or from a shell: `python -m rig.guide.emulator [--travel 300] [--no-homing]`, which
prints the URL and serves until Ctrl-C.

Like an Arduino UNO, the emulated board resets when the port is opened (DTR):
the emulator notices a client opening the pty slave (the master stops reporting
POLLHUP) and powers the machine up, banner after a short "bootloader" delay. The
machine itself is `rig.guide.machine.GrblMachine`; this module only moves bytes
and time. Test hooks: `mute()` (stop answering, like a wrong port), `inject()`
(raw bytes, e.g. line noise), `vanish()` (the USB cable is pulled: the pty goes
away under the driver), `hard_limit()`.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
from collections.abc import Callable

from rig.guide.machine import GrblMachine


class GrblEmulator:
    def __init__(
        self,
        settings: dict[int, float] | None = None,
        *,
        start_z_mm: float | None = None,
        physical_travel_mm: float | None = None,
        boot_s: float = 0.05,
        tick_s: float = 0.002,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.machine = GrblMachine(
            settings,
            start_z_mm=start_z_mm,
            physical_travel_mm=physical_travel_mm,
            boot_s=boot_s,
            now=now(),
        )
        self._now = now
        self._tick_s = tick_s
        self._lock = threading.Lock()  # guards the machine between our thread and hooks
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master_fd = -1
        self.path = ""
        self._connected = False
        self._muted = False
        self.opens = 0  # how many times a client opened the port (each one a reset)
        self.received = bytearray()  # everything the driver sent, for assertions
        # told (t, z) of the carriage's physical height above its lowest point as it
        # moves (every `report_s`, and where it stops): the camera height in the
        # emulated rig's twin world (rig.twin)
        self.on_position: Callable[[float, float], None] | None = None
        self.report_s = 0.01
        self._reported: tuple[float, float] | None = None

    @property
    def url(self) -> str:
        return f"serial://{self.path}?baud=115200"

    def start(self) -> GrblEmulator:
        # Imported here so `import rig.guide` stays free of tty/termios work.
        from rig.transport.fd import open_pty

        # No slave fd of our own: the master then reports POLLHUP while no client
        # has the port open, which is how we see "the port was opened" (DTR reset).
        pty = open_pty(keep_slave_open=False)
        self._pty = pty
        self._master_fd = pty.master.fileno()
        os.set_blocking(self._master_fd, False)
        self.path = pty.slave_path
        self._thread = threading.Thread(target=self._serve, name=f"grbl-emu {self.path}")
        self._thread.daemon = True
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        if self._master_fd >= 0:
            self._pty.close()
            self._master_fd = -1

    vanish = close  # the cable is pulled: the pty disappears under the driver

    def __enter__(self) -> GrblEmulator:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- test hooks --------------------------------------------------------------------------

    def mute(self, muted: bool = True) -> None:
        """Swallow everything and answer nothing (a dead board, a wrong port)."""
        self._muted = muted

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the client, e.g. line noise."""
        with self._lock:
            self._write(data)

    def hard_limit(self) -> None:
        with self._lock:
            self.machine.tick(self._now())
            self.machine.hard_limit()
            self._write(self.machine.take_output())

    def set_setting(self, number: int, value: float) -> None:
        with self._lock:
            self.machine.settings[number] = value

    # --- the loop ----------------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        if not data or not self._connected or self._muted:
            return
        view = memoryview(data)
        deadline = time.monotonic() + 1.0
        while view and time.monotonic() < deadline:
            try:
                n = os.write(self._master_fd, view)
            except BlockingIOError:
                select.select([], [self._master_fd], [], 0.01)
                continue
            except OSError:
                return  # the client went away mid-write
            view = view[n:]

    def _serve(self) -> None:
        poller = select.poll()
        poller.register(self._master_fd, select.POLLIN)
        while not self._stop.is_set():
            try:
                events = poller.poll(self._tick_s * 1000)
            except (OSError, ValueError):
                return
            hup = any(ev & select.POLLHUP for _, ev in events)
            readable = any(ev & select.POLLIN for _, ev in events)
            data = b""
            if readable:
                with contextlib.suppress(BlockingIOError, OSError):
                    data = os.read(self._master_fd, 4096)
            with self._lock:
                now = self._now()
                if hup and not data:
                    if self._connected:
                        self._connected = False
                    self.machine.tick(now)
                    self.machine.take_output()
                    self._report(now)
                    time.sleep(self._tick_s)  # POLLHUP polls return at once
                    continue
                if not self._connected:
                    self._connected = True
                    self.opens += 1
                    self.machine.power_up(now)
                if data:
                    self.received += data
                    if not self._muted:
                        self.machine.receive(data, now)
                else:
                    self.machine.tick(now)
                self._write(self.machine.take_output())
                self._report(now)

    def _report(self, now: float) -> None:
        if self.on_position is None:
            return
        m = self.machine
        z = m.p + m.physical_travel_mm
        last = self._reported
        due = last is None or (z != last[1] and (now - last[0] >= self.report_s or m.v == 0.0))
        if due:
            self._reported = (now, z)
            self.on_position(now, z)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m rig.guide.emulator",
        description="Serve an emulated GRBL 1.1 Z axis on a pty and print its serial:// URL.",
    )
    ap.add_argument("--travel", type=float, default=300.0, help="$132 Z max travel, mm")
    ap.add_argument("--rate", type=float, default=1380.0, help="$112 Z max rate, mm/min")
    ap.add_argument("--accel", type=float, default=100.0, help="$122 Z acceleration, mm/s^2")
    ap.add_argument("--no-homing", action="store_true", help="$22=0 (and $20=0): no alarm lock")
    ap.add_argument("--hard-limits", action="store_true", help="$21=1")
    ap.add_argument("--boot", type=float, default=0.05, help="bootloader delay after open, s")
    args = ap.parse_args(argv)
    settings = {132: args.travel, 112: args.rate, 122: args.accel, 21: float(args.hard_limits)}
    if args.no_homing:
        settings.update({22: 0.0, 20: 0.0})
    emu = GrblEmulator(settings, boot_s=args.boot).start()
    print(emu.url, flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
