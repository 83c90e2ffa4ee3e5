"""What every robot emulator shares: serving links on threads, and the fault knobs
tests use (`mute`, `stall()`, `inject()`, `drop()`)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

from rig.transport import Transport, TransportError, TransportTimeout
from rig.transport.fd import PtyPair


class EmulatorLinks:
    def __init__(self) -> None:
        self.mute = False  # read and discard everything: a robot that never answers
        self._stall_until = 0.0
        self._links: list[Transport] = []
        self._threads: list[threading.Thread] = []
        self._ptys: list[PtyPair] = []
        self._closers: list[Callable[[], None]] = []
        self._closing = threading.Event()
        self._lock = threading.Lock()

    # --- fault knobs ----------------------------------------------------------------------

    def stall(self, seconds: float) -> None:
        """Stop reading and answering for `seconds` (a Wi-Fi stall, a busy robot)."""
        self._stall_until = time.monotonic() + seconds

    def stalled(self) -> bool:
        return time.monotonic() < self._stall_until

    def inject(self, data: bytes) -> None:
        """Send bytes nobody asked for (line noise, a stale reply) on every link."""
        for link in list(self._links):
            with contextlib.suppress(TransportError):
                link.write(data)

    def drop(self) -> None:
        """Cut every link now, mid-command if one is in flight."""
        with self._lock:
            links, self._links = self._links, []
        for link in links:
            link.close()

    # --- serving ---------------------------------------------------------------------------

    def _spawn(self, target: Callable[..., None], *args: object, name: str) -> None:
        th = threading.Thread(target=target, args=args, name=name, daemon=True)
        th.start()
        self._threads.append(th)

    def _serve(self, link: Transport, loop: Callable[[Transport], None], name: str) -> None:
        with self._lock:
            self._links.append(link)
        self._spawn(loop, link, name=name)

    def pump(self, link: Transport, feed: Callable[[bytes], bytes]) -> None:
        """Serve a byte-stream protocol: bytes in, `feed` them to the machine, write
        what it answers; honours the fault knobs; returns when the link goes away."""
        while self.alive(link):
            if self.stalled():
                time.sleep(0.005)
                continue
            try:
                data = link.read(4096, 0.05)
            except TransportTimeout:
                continue
            except TransportError:
                return
            if self.mute:
                continue
            out = feed(data)
            if out:
                try:
                    link.write(out)
                except TransportError:
                    return

    def alive(self, link: Transport) -> bool:
        return not self._closing.is_set() and link in self._links

    def close(self) -> None:
        self._closing.set()
        self.drop()
        for th in self._threads:
            th.join(timeout=2)
        for closer in self._closers:
            closer()
        for pty in self._ptys:
            pty.close()
