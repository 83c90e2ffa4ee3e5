"""The guarded side: start the guardian before any motion, disarm it after a
confirmed safe stop, or let it go (close the pipe) so it stops the rig itself."""

from __future__ import annotations

import contextlib
import select
import subprocess
import sys
import time

from rig.guardian.spec import GuardSpec


class GuardianError(RuntimeError):
    """The guardian could not be started; nothing was moved."""


class Guardian:
    def __init__(self, proc: subprocess.Popen[bytes], spec: GuardSpec) -> None:
        self.proc = proc
        self.spec = spec
        self._done = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    @classmethod
    def start(cls, spec: GuardSpec, timeout_s: float = 15.0) -> Guardian:
        """Spawn it and wait until it is armed. Its own session (setsid): a closed
        terminal or a Ctrl-C meant for the foreground job never reaches it. The pipe
        is close-on-exec, so no other child of ours holds it open by accident."""
        proc = subprocess.Popen(
            [sys.executable, "-m", "rig.guardian"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            start_new_session=True,
        )
        assert proc.stdin is not None and proc.stdout is not None
        try:
            proc.stdin.write(spec.to_json().encode() + b"\n")
            proc.stdin.flush()
            ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
            line = proc.stdout.readline() if ready else b""
        except OSError as e:
            proc.kill()
            raise GuardianError(f"the guardian did not start: {e}") from None
        if line.strip() != b"ready":
            proc.kill()
            proc.wait()
            raise GuardianError(
                f"the guardian did not start within {timeout_s:g} s (exit {proc.poll()})"
            )
        return cls(proc, spec)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def disarm(self) -> None:
        """The rig was stopped and every step confirmed: the guardian exits idle."""
        self._finish(b"disarm\n", wait_s=5.0)

    def release(self) -> int | None:
        """Hand the stop to the guardian now (ours failed or was not confirmed) and
        wait for it; its exit status, 0 when it confirmed every step."""
        return self._finish(b"", wait_s=self.spec.give_up_s + 5.0)

    def _finish(self, last: bytes, wait_s: float) -> int | None:
        if self._done:
            return self.proc.poll()
        self._done = True
        assert self.proc.stdin is not None
        with contextlib.suppress(OSError):
            if last:
                self.proc.stdin.write(last)
                self.proc.stdin.flush()
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        deadline = time.monotonic() + wait_s
        while self.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.poll()

    def __enter__(self) -> Guardian:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


class guarded:  # lower case: it reads like a function, `with guarded(spec):`
    """Run a body under a guardian, started here (GuardianError if it cannot be,
    before anything moved): disarmed when the body returns (it ended with its own
    confirmed stop), released to stop the rig itself when the body raises or
    exits otherwise. With nothing to guard (only simulated devices) it is None."""

    def __init__(self, spec: GuardSpec) -> None:
        self.guardian = None if spec.empty else Guardian.start(spec)

    def __enter__(self) -> Guardian | None:
        return self.guardian

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if self.guardian is None:
            return
        if exc_type is None:
            self.guardian.disarm()
        else:
            self.guardian.release()
