"""The live view: a Foxglove WebSocket client on loopback subscribes and receives the
sweep's images and device states, and the capture never waits for it.

The client speaks the Foxglove WebSocket protocol by hand (JSON text ops; binary
message data = opcode 0x01, u32 subscription id, u64 log time, payload), with the
`websockets` package, not with the SDK that serves it."""

from __future__ import annotations

import base64
import itertools
import json
import struct
import threading
import time

import cv2
import numpy as np
import pytest

pytest.importorskip("foxglove")
websockets_sync = pytest.importorskip("websockets.sync.client")
from websockets.exceptions import ConnectionClosed  # noqa: E402

from rig.config import load_config  # noqa: E402
from rig.rig import open_sim_rig  # noqa: E402
from rig.robots.select import choose_robot  # noqa: E402
from rig.session import SessionReader  # noqa: E402
from rig.session import channels as ch  # noqa: E402
from rig.sweep import run_sweep  # noqa: E402
from rig.sweep.live import COVERAGE, SCHEDULE, LiveView  # noqa: E402
from tests.simrig import small_config  # noqa: E402

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _sweep(tmp_path, live, frames=60):
    cfg = load_config(small_config(tmp_path))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / "s.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True, live=live)
    finally:
        rig.close()
    return out, res


class Client:
    def __init__(self, ws) -> None:
        self.ws = ws
        self.channels: dict[str, dict] = {}
        self.by_sub: dict[int, str] = {}
        self.got: dict[str, list[tuple[int, bytes]]] = {}

    def handshake(self, topics: list[str]) -> None:
        deadline = time.monotonic() + 5
        while not set(topics) <= set(self.channels) and time.monotonic() < deadline:
            m = json.loads(self.ws.recv(timeout=5))
            if m["op"] == "advertise":
                for c in m["channels"]:
                    self.channels[c["topic"]] = c
        subs = []
        for i, topic in enumerate(topics):
            self.by_sub[i + 1] = topic
            subs.append({"id": i + 1, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def receive(self, until: threading.Event, quiet_s: float = 1.0) -> None:
        while True:
            try:
                m = self.ws.recv(timeout=quiet_s)
            except TimeoutError:
                if until.is_set():
                    return
                continue
            except ConnectionClosed:
                return
            if isinstance(m, bytes) and m[0] == 0x01:
                sub, log_time = struct.unpack_from("<IQ", m, 1)
                self.got.setdefault(self.by_sub[sub], []).append((log_time, m[13:]))


def test_a_client_subscribes_and_receives_images_and_device_states(tmp_path):
    live = LiveView(port=0, every_n_frames=1)
    port = live.start()
    topics = [ch.IMAGE, ch.ROBOT, ch.GUIDE, ch.TILT, ch.FRAME, SCHEDULE, COVERAGE]
    url = f"ws://127.0.0.1:{port}"
    try:
        with websockets_sync.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=5) as ws:
            client = Client(ws)
            client.handshake(topics)
            assert client.channels[ch.IMAGE]["schemaName"] == "foxglove.CompressedImage"
            assert client.channels[ch.ROBOT]["schemaName"] == "rig.RobotState"
            time.sleep(0.3)  # the server has processed the subscription
            done = threading.Event()
            rx = threading.Thread(target=client.receive, args=(done,))
            rx.start()
            out, res = _sweep(tmp_path, live, frames=60)
            live.drain()  # everything offered is with the server
            done.set()  # the receiver returns after a second of quiet
            rx.join(timeout=30)
    finally:
        live.close()
    got = client.got
    # images: JPEGs that decode, decimated to <= 10 per second of rig time
    images = got[ch.IMAGE]
    assert 5 <= len(images) <= 21
    stamps = [t for t, _ in images]
    assert all(b - a >= 0.1e9 - 1e6 for a, b in itertools.pairwise(stamps))
    msg = json.loads(images[0][1])
    jpeg = base64.b64decode(msg["data"])
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[1] > 0
    # device states: every one the session has, at the session's log times
    session = {}
    for r in SessionReader(out).records([ch.ROBOT, ch.GUIDE, ch.TILT, ch.FRAME]):
        session.setdefault(r.topic, []).append((r.log_time_ns, r.data))
    for topic in (ch.ROBOT, ch.GUIDE, ch.TILT, ch.FRAME):
        live_msgs = [(t, json.loads(p)) for t, p in got[topic]]
        assert live_msgs == session[topic], topic
    assert len(got[SCHEDULE]) == 60
    assert json.loads(got[SCHEDULE][1][1])["scheduled"] in ("white", "uv")
    cov = json.loads(got[COVERAGE][-1][1])
    assert cov["format"] == "png" and base64.b64decode(cov["data"])[:4] == b"\x89PNG"
    # the session itself lost nothing
    assert res.progress.frames == 60
    assert SessionReader(out).topics_present()[ch.IMAGE] == 60
    assert live.stats.dropped == 0 and live.stats.errors == 0


def test_a_stalled_viewer_never_slows_the_capture_nor_loses_a_frame(tmp_path, monkeypatch):
    live = LiveView(port=0, depth=4)
    live.start()
    release = threading.Event()
    handled = []

    def stalled(item):  # the live thread is stuck sending
        handled.append(item)
        release.wait(30)

    monkeypatch.setattr(live, "_handle", stalled)
    try:
        t0 = time.perf_counter()
        out, res = _sweep(tmp_path, live, frames=60)
        elapsed_live = time.perf_counter() - t0
    finally:
        release.set()
        live.close()
    assert res.progress.frames == 60
    assert SessionReader(out).topics_present()[ch.IMAGE] == 60
    assert live.stats.dropped > 100  # nearly everything, counted
    assert len(handled) <= 1 + 4
    # and no slower than without a viewer (generous: a loaded machine)
    t0 = time.perf_counter()
    _sweep(tmp_path / "b", None, frames=60)
    elapsed_plain = time.perf_counter() - t0
    assert elapsed_live < 3 * elapsed_plain + 2.0


def test_sweep_cli_live_needs_the_extra(tmp_path, monkeypatch):
    import sys

    from click.testing import CliRunner

    from rig.cli import main

    monkeypatch.setitem(sys.modules, "foxglove", None)
    cfg = small_config(tmp_path)
    r = CliRunner().invoke(
        main,
        [
            "sweep",
            "--sim",
            "--config",
            str(cfg),
            "--dish",
            "soup-bowl",
            "--frames",
            "5",
            "--out",
            str(tmp_path / "s.mcap"),
            "--live",
        ],
    )
    assert r.exit_code == 1 and "rig[live]" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "s.mcap").exists()
