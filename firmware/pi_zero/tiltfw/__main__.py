"""`python -m tiltfw [--config tiltfw.json] [--fake-hardware] [--host H] [--port N]`

On the Pi, systemd runs this (see tiltfw.service). On a PC, `--fake-hardware`
serves the same protocol against the closed-loop fakes. When it is ready to
accept connections it prints one JSON line to stdout,
{"event": "listening", "url": "tcp://HOST:PORT", ...}, so a launcher using
`--port 0` learns the port; logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import pkgutil
import signal
import sys
import time
from dataclasses import replace

from tiltfw import __version__
from tiltfw.auth import SecretError, load_secret
from tiltfw.config import ConfigError, FirmwareConfig, load_config
from tiltfw.device import Device
from tiltfw.fakes import FakePlant
from tiltfw.hardware import FakeOptions, Hardware, open_fake, open_real
from tiltfw.kinematics import Pose
from tiltfw.server import Server

log = logging.getLogger("tiltfw")


def build_id() -> str:
    """`rig tilt deploy` stamps the bundle with a BUILD file so it can check that the
    process answering hello is the one it just uploaded; a source tree has none."""
    try:
        data = pkgutil.get_data("tiltfw", "BUILD")
    except OSError:
        data = None
    return data.decode("ascii").strip() if data else "source"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tiltfw", description="Tilt platform firmware")
    p.add_argument("--config", help="JSON config with geometry, calibration and wiring")
    p.add_argument(
        "--fake-hardware", action="store_true", help="closed-loop fakes instead of servos/IMU"
    )
    p.add_argument(
        "--host",
        help="listen address (config server.host, default 127.0.0.1; 0.0.0.0 for every "
        "interface, with a secret: see PROTOCOL.md)",
    )
    p.add_argument(
        "--secret-file",
        help="file holding the shared secret that control requires (config server.secret_file)",
    )
    p.add_argument(
        "--port", type=int, help="TCP port, 0 = any free one (config server.port, default 8765)"
    )
    p.add_argument(
        "--idle-s", type=float, help="close non-controlling silent connections after this"
    )
    p.add_argument(
        "--watchdog-s", type=float, help="seconds without a valid message before levelling"
    )
    p.add_argument("--control-hz", type=float, help="control loop rate")
    p.add_argument("--calibration-file", help="where calibrate_level stores the IMU offsets")
    p.add_argument("--fake-seed", type=int, default=1, help="noise seed of the fake IMU")
    p.add_argument(
        "--fake-who-am-i",
        type=lambda s: int(s, 0),
        default=0x71,
        help="WHO_AM_I the fake IMU reports (0x73/0x70: clone warning; else: error)",
    )
    p.add_argument("--fake-ideal", action="store_true", help="fake IMU without offsets or noise")
    p.add_argument(
        "--fake-report-pose",
        action="store_true",
        help="print the fake platform's true pose to stdout as it moves, one JSON line "
        '{"event": "plant", "t": MONOTONIC_S, "tilt_deg", "direction_deg", "heave_mm"} '
        "each (for an emulated rig's camera)",
    )
    p.add_argument(
        "--exit-on-stdin-eof",
        action="store_true",
        help="for launchers (rig's emulator): level and exit when stdin reaches end of file, "
        "i.e. when the process that started this one is gone",
    )
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--version", action="version", version=f"tiltfw {__version__}")
    return p.parse_args(argv)


def configure(args: argparse.Namespace) -> FirmwareConfig:
    cfg = load_config(args.config) if args.config else FirmwareConfig()
    server = cfg.server
    if args.host is not None:
        server = replace(server, host=args.host)
    if args.port is not None:
        server = replace(server, port=args.port)
    if args.secret_file is not None:
        server = replace(server, secret_file=args.secret_file)
    if args.idle_s is not None:
        server = replace(server, idle_s=args.idle_s)
    imu = cfg.imu
    if args.calibration_file is not None:
        imu = replace(imu, calibration_file=args.calibration_file)
    cfg = replace(cfg, server=server, imu=imu)
    if args.watchdog_s is not None:
        cfg = replace(cfg, watchdog_s=args.watchdog_s)
    if args.control_hz is not None:
        cfg = replace(cfg, control_hz=args.control_hz)
    return cfg


def report_pose(plant: FakePlant) -> None:
    def out(t: float, pose: Pose) -> None:
        line = {
            "event": "plant",
            "t": t,
            "tilt_deg": pose.tilt_deg,
            "direction_deg": pose.direction_deg,
            "heave_mm": pose.heave_mm,
        }
        print(json.dumps(line), flush=True)

    plant.on_pose = out
    out(time.monotonic(), plant.pose())


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr,
        level=args.log_level.upper(),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        cfg = configure(args)
        secret = load_secret(cfg.server.secret_file) if cfg.server.secret_file else None
    except (ConfigError, SecretError) as e:
        log.error("config: %s", e)
        return 2
    hw: Hardware
    if args.fake_hardware:
        hw = open_fake(
            cfg,
            FakeOptions(seed=args.fake_seed, who_am_i=args.fake_who_am_i, ideal=args.fake_ideal),
        )
    else:
        hw = open_real(cfg)
    device = Device(cfg, hw.servos, hw.sensor, build=build_id())
    try:
        server = Server(
            device,
            cfg.server.host,
            cfg.server.port,
            cfg.server.max_clients,
            secret=secret,
            idle_s=cfg.server.idle_s,
        )
    except OSError as e:
        log.error("cannot listen on %s:%s: %s", cfg.server.host, cfg.server.port, e.strerror)
        device.close()
        return 2
    if args.exit_on_stdin_eof:
        server.stop_on_eof(sys.stdin.fileno())

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d", signum)
        server.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    ready = {
        "event": "listening",
        "url": server.url,
        "version": __version__,
        "servos": hw.servos.name,
        "auth": secret is not None,
    }
    print(json.dumps(ready), flush=True)
    if args.fake_report_pose and hw.plant is not None:
        report_pose(hw.plant)  # after the ready line, which a launcher reads first
    log.info(
        "tiltfw %s listening on %s (servos: %s, control %s)",
        __version__,
        server.url,
        hw.servos.name,
        "needs the shared secret" if secret is not None else "open to any client: no secret",
    )
    server.serve_forever()
    log.info("stopped, platform level")
    return 0


if __name__ == "__main__":
    sys.exit(main())
