"""`rig tilt set|level|status|calibrate|deploy`: the tilt platform by hand."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from rig.cli.safety import stopping_on_signals

URL_HELP = "tcp://HOST[:PORT] of the tilt firmware, or emulator:// to run it here"


def url_option(f: Any) -> Any:
    f = click.option(
        "--timeout",
        "timeout_s",
        type=float,
        default=5.0,
        show_default=True,
        help="seconds to wait for the firmware to answer",
    )(f)
    f = click.option(
        "--secret-file",
        envvar="RIG_TILT_SECRET_FILE",
        type=click.Path(dir_okay=False),
        expose_value=False,
        callback=_remember_secret_file,
        help="file (mode 600) holding the firmware's shared secret, needed to take control "
        "of a firmware deployed with one (rig tilt deploy --secret-file)",
    )(f)
    return click.option("--url", envvar="RIG_TILT_URL", required=True, help=URL_HELP)(f)


def _remember_secret_file(ctx: click.Context, _param: Any, value: str | None) -> None:
    ctx.meta["rig.tilt.secret_file"] = value


@click.group(help="Drive, inspect and deploy the three-servo tilt platform.")
def tilt() -> None:
    pass


@contextmanager
def _client(url: str, timeout_s: float) -> Iterator[Any]:
    from rig.clock import SystemClock
    from rig.devices import DeviceError
    from rig.tiltplatform import open_client

    secret_file = click.get_current_context().meta.get("rig.tilt.secret_file")
    try:
        client = open_client(
            url, SystemClock(), connect_timeout_s=timeout_s, secret_file=secret_file
        )
    except DeviceError as e:
        raise click.ClickException(f"cannot reach the tilt platform: {e}") from None
    try:
        yield client
    except BaseException as failure:
        try:
            client.close()  # levels; the first error is the one to report
        except DeviceError as e:
            click.echo(f"warning: {e}", err=True)
        if isinstance(failure, DeviceError):
            raise click.ClickException(str(failure)) from None
        raise
    try:
        client.close()
    except DeviceError as e:
        raise click.ClickException(str(e)) from None


def _describe(hello: dict[str, Any] | None, raw: dict[str, Any]) -> str:
    def pose(p: dict[str, Any]) -> str:
        return f"{p['tilt_deg']:6.2f}° towards {p['direction_deg']:6.1f}°"

    meas = raw.get("measured")
    if meas is None:
        measured = "n/a (no working IMU)"
    elif meas["direction_deg"] is None:
        measured = f"{meas['tilt_deg']:6.2f}° (direction undefined when this flat)"
    else:
        measured = pose(meas)
    imu = raw["imu"]
    wd = raw["watchdog"]
    lines = []
    if hello:
        lines.append(
            f"firmware:  tiltfw {hello['version']} (build {hello['build']}, protocol "
            f"{hello['protocol']}), servos {hello['servos']}"
        )
        if hello.get("imu_warning"):
            lines.append(f"warning:   {hello['imu_warning']}")
    pulses = raw["pulses_us"]
    lines += [
        f"commanded: {pose(raw['commanded'])}   target {pose(raw['target'])}"
        f"{'   (moving)' if raw['moving'] else ''}",
        f"measured:  {measured}",
        f"servos:    {raw['servos']}"
        + (f", pulses {' '.join(f'{p:.1f}' for p in pulses)} µs" if pulses else ""),
        f"imu:       {imu['part'] or 'none'}, "
        + ("calibrated" if imu["calibrated"] else "not calibrated (rig tilt calibrate)")
        + (f", error: {imu['error']}" if imu["error"] else ""),
        f"watchdog:  {wd['state']} ({wd['timeout_s']:g} s, {wd['trips']} trips), "
        f"control: {raw['control']}",
    ]
    if raw.get("fault"):
        lines.append(f"fault:     {raw['fault']}")
    return "\n".join(lines)


@tilt.command("status")
@url_option
@click.option("--json", "as_json", is_flag=True, help="print hello and get_state as JSON")
def status(url: str, timeout_s: float, as_json: bool) -> None:
    """Show the firmware, the commanded and measured tilt; never takes control."""
    with _client(url, timeout_s) as c:
        raw = c.request("get_state")
        if as_json:
            click.echo(json.dumps({"hello": c.hello, "state": raw}, indent=2))
        else:
            click.echo(_describe(c.hello, raw))
        # Reading must not level a platform someone else is driving.
        c.close(level=False)


@tilt.command("set", context_settings={"ignore_unknown_options": True})
@click.argument("tilt_deg", type=float)
@click.argument("direction_deg", type=float)
@url_option
@click.option("--rate", "rate_dps", type=float, help="slew rate, °/s (firmware default 30)")
@click.option(
    "--hold",
    "hold_s",
    type=float,
    default=None,
    help="hold this many seconds, then level; default: until Ctrl-C",
)
@stopping_on_signals
def set_tilt(
    tilt_deg: float,
    direction_deg: float,
    url: str,
    timeout_s: float,
    rate_dps: float | None,
    hold_s: float | None,
) -> None:
    """Tilt by TILT_DEG (0..15) sloping down towards azimuth DIRECTION_DEG.

    The firmware levels when its client goes away (watchdog), so this command
    stays connected and holds the tilt until Ctrl-C (or --hold), then levels.
    """
    from rig.devices import LimitError

    with _client(url, timeout_s) as c:
        try:
            c.set_tilt(tilt_deg, direction_deg, rate_dps)
        except LimitError as e:
            raise click.BadParameter(str(e)) from None
        raw = c.wait_until_settled(timeout_s=30.0, min_age_s=0.05)
        click.echo(_describe(None, raw))
        if hold_s is None:
            click.echo("holding; Ctrl-C to level and exit", err=True)
        try:  # the client's heartbeat thread keeps the firmware's watchdog fed meanwhile
            if hold_s is None:
                while True:
                    time.sleep(0.5)
            time.sleep(max(0.0, hold_s))
        except KeyboardInterrupt:
            pass
        c.level()
        c.wait_until_settled(timeout_s=30.0, min_age_s=0.05)
        click.echo("levelled", err=True)


@tilt.command("level")
@url_option
@click.option("--rate", "rate_dps", type=float, help="slew rate, °/s (firmware default 30)")
@stopping_on_signals
def level(url: str, timeout_s: float, rate_dps: float | None) -> None:
    """Ramp to level and wait until there."""
    with _client(url, timeout_s) as c:
        c.request("level", **({"rate_dps": rate_dps} if rate_dps else {}))
        click.echo(_describe(None, c.wait_until_settled(timeout_s=30.0, min_age_s=0.05)))


@tilt.command("calibrate")
@url_option
@stopping_on_signals
def calibrate(url: str, timeout_s: float) -> None:
    """Level, then take the IMU's reading at rest as "level" (stop the robot first)."""
    with _client(url, timeout_s) as c:
        r = c.calibrate_level()
        click.echo(
            f"accelerometer offset {r['accel_offset_g']} g, gyro bias {r['gyro_bias_dps']} °/s "
            f"from {r['samples']} samples"
            + (f"; saved to {r['saved_to']}" if r["saved_to"] else "")
        )


@tilt.command("deploy")
@click.argument("target", metavar="USER@HOST")
@click.option("--port", type=int, default=22, show_default=True, help="SSH port")
@click.option(
    "--key",
    "key_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="SSH private key (default: the SSH agent's and ~/.ssh's keys)",
)
@click.option(
    "--known-hosts",
    type=click.Path(dir_okay=False, path_type=Path),
    help="known_hosts file (default ~/.ssh/known_hosts)",
)
@click.option(
    "--trust-new-host",
    is_flag=True,
    help="accept an unknown host key and record it in the known_hosts file",
)
@click.option(
    "--install-dir", default="tiltfw", show_default=True, help="on the Pi; relative to home"
)
@click.option(
    "--firmware-port",
    type=int,
    default=8765,
    show_default=True,
    help="TCP port the firmware listens on (the port of rig.toml's [tilt] url)",
)
@click.option("--python", default="/usr/bin/python3", show_default=True, help="the Pi's Python")
@click.option(
    "--config",
    "config_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="upload this tiltfw.json (default: keep the Pi's, or upload the stock one)",
)
@click.option(
    "--restart-cmd",
    default=None,
    help="shell command run on the Pi after the upload (default: install the unit, "
    "systemctl restart); placeholders {install_dir} {bundle} {unit} {config} "
    "{calibration} {python} {port}",
)
@click.option(
    "--hello-timeout",
    type=float,
    default=20.0,
    show_default=True,
    help="seconds to wait for the restarted firmware to answer",
)
@click.option(
    "--secret-file",
    type=click.Path(dir_okay=False, path_type=Path),
    help="provision this shared secret (created, 32 random bytes, mode 600, if missing): "
    "the firmware then gives control only to clients that hold it; name the same file "
    "in rig.toml's [tilt] secret_file",
)
def deploy_cmd(
    target: str,
    port: int,
    key_file: Path | None,
    known_hosts: Path | None,
    trust_new_host: bool,
    install_dir: str,
    firmware_port: int,
    python: str,
    config_file: Path | None,
    restart_cmd: str | None,
    hello_timeout: float,
    secret_file: Path | None,
) -> None:
    """Upload the firmware to USER@HOST over SFTP, restart it, check it answers."""
    from rig.devices import DeviceError
    from rig.tiltplatform.deploy import DEFAULT_RESTART, DeployOptions, deploy

    opts = DeployOptions(
        port=port,
        key_file=key_file,
        known_hosts=known_hosts,
        trust_new_host=trust_new_host,
        install_dir=install_dir,
        firmware_port=firmware_port,
        python=python,
        config_file=config_file,
        restart_cmd=restart_cmd or DEFAULT_RESTART,
        hello_timeout_s=hello_timeout,
        secret_file=secret_file,
    )
    try:
        report = deploy(target, opts, log=lambda m: click.echo(m, err=True))
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    steps = ", ".join(f"{k} {v:.2f} s" for k, v in report.steps_s.items())
    click.echo(
        f"deployed tiltfw {report.version} build {report.build} in {report.seconds:.2f} s ({steps})"
    )
