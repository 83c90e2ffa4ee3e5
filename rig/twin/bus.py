"""The twin world's server and its clients: JSON lines over TCP on loopback.

`rig emulate` serves its LiveWorld here. Emulators in other processes
(`rig emulate --separate`) publish to it with `TwinPublisher`; the emulated
camera, in whatever process opens `twin://HOST:PORT`, asks it with `TwinLink`.

    {"op": "wheels", "robot": NAME, "t": T, "left_mm_s": L, "right_mm_s": R}   no reply
    {"op": "guide", "t": T, "z_mm": Z}                                          no reply
    {"op": "tilt", "t": T, "tilt_deg": A, "direction_deg": D, "heave_mm": H}    no reply
    {"op": "hello"}      → {"config": PATH, "dish": NAME, "robot": NAME}
    {"op": "state", "t": T} → the WorldState at T (or now, if T is in the past)
    {"op": "stats"}      → per camera: frames rendered, frame times missed, render time
    {"op": "camera", SensorSpec fields...} → {"ready": true} once the sensor can render;
        this connection is then a camera's, and the driver sends only
    {"op": "stream"}     start streaming (at its first read, as OpenCV's V4L2 backend
        starts the stream at its first grab): frames, each a JSON line
        {"seq", "t", "width", "height"} then width × height × 3 bytes of BGR
    {"op": "light", "t": T, "light": "white"|"uv"|"off"}   the hub's ports changed

Times are CLOCK_MONOTONIC seconds, shared by every process of the machine.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import socketserver
import threading
from collections.abc import Callable
from typing import IO, Any

from rig.devices import DeviceError, Light
from rig.twin.sensor import Sensor, SensorSpec
from rig.twin.world import LiveWorld, WorldState

log = logging.getLogger(__name__)

TICK_S = 0.5  # the world is integrated at least this often, so a late query stays cheap


_CAMERA_OPS = ("camera", "stream", "light")


class _Handler(socketserver.StreamRequestHandler):
    server: _Server
    sensor: Sensor | None = None

    def handle(self) -> None:
        self._wlock = threading.Lock()
        try:
            for raw in self.rfile:
                try:
                    msg = json.loads(raw)
                    reply = (
                        self._camera(msg)
                        if self.sensor is not None
                        or msg.get("op")
                        in (
                            "camera",
                            "light",
                        )
                        else self.server.twin.dispatch(msg)
                    )
                except (ValueError, KeyError, TypeError, AttributeError) as e:
                    reply = {"error": f"{type(e).__name__}: {e}"}
                if reply is not None:
                    self._send(reply, b"")
        except OSError:
            pass
        finally:
            if self.sensor is not None:
                self.sensor.close()
                self.server.twin.sensors.remove(self.sensor)

    def _send(self, header: dict[str, Any], payload: bytes) -> None:
        with self._wlock:
            self.wfile.write((json.dumps(header) + "\n").encode() + payload)

    def _camera(self, msg: dict[str, Any]) -> dict[str, Any] | None:
        op = msg["op"]
        if op == "camera" and self.sensor is None:
            self.sensor = self.server.twin.sensor(SensorSpec.from_dict(msg), self._send)
            return {"ready": True}
        if op == "stream" and self.sensor is not None:
            self.sensor.start()
            return None
        if op == "light" and self.sensor is not None:
            self.sensor.light(float(msg["t"]), Light(msg["light"]))
            return None
        raise ValueError(f"op {op!r} out of place on a camera connection")


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    twin: TwinServer


class TwinServer:
    def __init__(
        self,
        world: LiveWorld,
        host: str = "127.0.0.1",
        port: int = 0,
        truth: IO[str] | None = None,
    ) -> None:
        self.world = world
        self.truth = truth
        self._truth_lock = threading.Lock()
        self.sensors: list[Sensor] = []
        self.cameras = 0
        self._server = _Server((host, port), _Handler)
        self._server.twin = self
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"twin://{host!s}:{port}"

    def start(self) -> TwinServer:
        for target, name in (
            (self._server.serve_forever, "twin-server"),
            (self._tick, "twin-tick"),
        ):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def _tick(self) -> None:
        while not self._stop.wait(TICK_S):
            self.world.state()

    def sensor(self, spec: SensorSpec, send: Callable[[dict[str, Any], bytes], None]) -> Sensor:
        self.cameras += 1
        sensor = Sensor(self.world, spec, send, self.truth, self._truth_lock, self.cameras)
        self.sensors.append(sensor)
        return sensor

    def dispatch(self, msg: dict[str, Any]) -> dict[str, Any] | None:
        op, w = msg["op"], self.world
        if op == "wheels":
            w.wheels(str(msg["robot"]), float(msg["t"]), msg["left_mm_s"], msg["right_mm_s"])
            return None
        if op == "guide":
            w.guide(float(msg["t"]), float(msg["z_mm"]))
            return None
        if op == "tilt":
            w.tilt(
                float(msg["t"]),
                float(msg["tilt_deg"]),
                float(msg["direction_deg"]),
                float(msg.get("heave_mm", 0.0)),
            )
            return None
        if op == "hello":
            return {"config": w.cfg.path, "dish": w.dish.name, "robot": w.robot.name}
        if op == "stats":
            return {
                "cameras": [
                    {"rendered": c.rendered, "missed": c.missed, "render_s": c.render_s}
                    for c in self.sensors
                ],
                "updates": dict(w.updates),
            }
        if op == "state":
            t = msg.get("t")
            return w.state(None if t is None else float(t)).as_dict()
        raise ValueError(f"unknown op {op!r}")

    def close(self) -> None:
        self._stop.set()
        for sensor in list(self.sensors):
            sensor.close()
        self._server.shutdown()
        self._server.server_close()
        for th in self._threads:
            th.join(timeout=2)


def parse_url(url: str) -> tuple[str, int]:
    rest = url.removeprefix("twin://").split("?", 1)[0].rstrip("/")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        raise DeviceError(f"{url}: expected twin://HOST:PORT")
    return host, int(port)


class TwinPublisher:
    """A TwinSink in another process: each report is one line to the server. A
    report that cannot be sent (the server is gone) is dropped after one reconnect:
    an emulator must never stall on its twin."""

    def __init__(self, url: str) -> None:
        self.addr = parse_url(url)
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self.dropped = 0

    def _send(self, msg: dict[str, Any]) -> None:
        line = (json.dumps(msg) + "\n").encode()
        with self._lock:
            for _ in range(2):
                try:
                    if self._sock is None:
                        self._sock = socket.create_connection(self.addr, timeout=1.0)
                    self._sock.sendall(line)
                    return
                except OSError:
                    if self._sock is not None:
                        self._sock.close()
                    self._sock = None
            self.dropped += 1

    def wheels(self, robot: str, t: float, left_mm_s: float, right_mm_s: float) -> None:
        self._send(
            {
                "op": "wheels",
                "robot": robot,
                "t": t,
                "left_mm_s": left_mm_s,
                "right_mm_s": right_mm_s,
            }
        )

    def guide(self, t: float, z_mm: float) -> None:
        self._send({"op": "guide", "t": t, "z_mm": z_mm})

    def tilt(self, t: float, tilt_deg: float, direction_deg: float, heave_mm: float) -> None:
        self._send(
            {
                "op": "tilt",
                "t": t,
                "tilt_deg": tilt_deg,
                "direction_deg": direction_deg,
                "heave_mm": heave_mm,
            }
        )

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


class TwinLink:
    """A driver's connection to the server (the camera's, rig.twin.camera)."""

    def __init__(self, url: str, timeout_s: float = 2.0) -> None:
        self.url = url
        try:
            self._sock = socket.create_connection(parse_url(url), timeout=timeout_s)
        except OSError as e:
            raise DeviceError(
                f"camera {url}: no twin world there ({e.strerror or e}); is `rig emulate` running?"
            ) from None
        self._rfile = self._sock.makefile("rb")
        self._wlock = threading.Lock()

    def send(self, msg: dict[str, Any]) -> None:
        line = (json.dumps(msg) + "\n").encode()
        try:
            with self._wlock:
                self._sock.sendall(line)
        except OSError as e:
            raise DeviceError(f"camera {self.url}: the twin world went away: {e}") from None

    def receive(self) -> tuple[dict[str, Any], bytes]:
        """The next header line and the payload it announces (a frame's bytes)."""
        try:
            line = self._rfile.readline()
            if not line:
                raise DeviceError(f"camera {self.url}: the twin world closed the connection")
            header: dict[str, Any] = json.loads(line)
            if "error" in header:
                raise DeviceError(f"camera {self.url}: twin world: {header['error']}")
            n = int(header.get("width", 0)) * int(header.get("height", 0)) * 3
            payload = self._rfile.read(n) if n else b""
        except (OSError, ValueError) as e:
            raise DeviceError(f"camera {self.url}: the twin world stopped answering: {e}") from None
        if len(payload) != n:
            raise DeviceError(f"camera {self.url}: the twin world closed the connection mid-frame")
        return header, payload

    def ask(self, msg: dict[str, Any]) -> dict[str, Any]:
        self.send(msg)
        return self.receive()[0]

    def hello(self) -> dict[str, Any]:
        return self.ask({"op": "hello"})

    def state(self, t: float | None = None) -> WorldState:
        return WorldState.from_dict(self.ask({"op": "state", "t": t}))

    def settimeout(self, timeout_s: float | None) -> None:
        self._sock.settimeout(timeout_s)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self._rfile.close()
            self._sock.close()
