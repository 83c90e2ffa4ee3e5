"""`rig robot drive|stop`: jog a real robot (or an emulator) by hand while setting up.

A robot is named by a config entry (`NAME --config rig.toml`) or given directly
(`--kind epuck2 --url tcp://192.168.1.20`). Driving always ends with a confirmed
stop, on Ctrl-C too; a robot that does not answer exits non-zero with a message
naming it and its URL.
"""

from __future__ import annotations

import importlib
import time
from typing import Any

import click

from rig.config import ROBOT_KINDS, RobotConfig


def _resolve(
    name: str | None, config: str | None, kind: str | None, url: str | None
) -> RobotConfig:
    from rig.config import ConfigError, load_config

    if config is not None:
        if kind is not None or url is not None:
            raise click.UsageError("give either --config (and a NAME) or --kind and --url")
        try:
            cfg = load_config(config)
            if name is None:
                if len(cfg.robots) != 1:
                    names = ", ".join(r.name for r in cfg.robots)
                    raise click.UsageError(f"{config} has several robots ({names}): name one")
                robot = cfg.robots[0]
            else:
                robot = cfg.robot(name)
        except ConfigError as e:
            raise click.ClickException(str(e)) from None
    else:
        if kind is None or url is None:
            raise click.UsageError("give a NAME with --config FILE, or --kind and --url")
        robot = RobotConfig(name=name or kind, kind=kind, url=url)
    if robot.url == "sim":
        raise click.ClickException(
            f"robot {robot.name!r} has url 'sim': the jog commands drive real robots or "
            "emulators; put its URL in the config or pass --url"
        )
    return robot


def _open(robot: RobotConfig) -> Any:
    from rig.clock import SystemClock
    from rig.devices import DeviceError

    module = importlib.import_module(f"rig.robots.{robot.kind}")
    try:
        return module.open_robot(robot, SystemClock())
    except DeviceError as e:
        raise click.ClickException(f"cannot open robot: {e}") from None


def _close(dev: Any) -> None:
    from rig.devices import DeviceError

    try:
        dev.close()
    except DeviceError as e:
        raise click.ClickException(
            f"{e}. The robot may still be moving: stop it by hand!"
        ) from None


_target = [
    click.argument("name", required=False),
    click.option("--config", "config", type=click.Path(dir_okay=False), help="rig.toml"),
    click.option("--kind", type=click.Choice(ROBOT_KINDS), help="robot type, with --url"),
    click.option(
        "--url", help="serial:///dev/rfcomm0, tcp://HOST[:PORT], ssh://USER@HOST?command=..."
    ),
]


def _with_target(f: Any) -> Any:
    for deco in reversed(_target):
        f = deco(f)
    return f


@click.group(help="Jog a robot by hand (real hardware or an emulator URL).")
def robot() -> None:
    pass


@robot.command(
    help="""Drive both wheels for a while, then stop (always, Ctrl-C too).

    NAME is a robot of --config (optional if it has only one); or give --kind and
    --url instead. Speeds are mm/s, or the robot's own units with --raw; over the
    robot's limit (e-puck2 ~129 mm/s, Khepera IV ~813 mm/s) is refused, not clamped.

    \b
      rig robot drive epuck --config rig.toml --left 50 --right 50 --seconds 2
      rig robot drive --kind epuck2 --url tcp://192.168.1.20 --left 30 --right -30
    """
)
@_with_target
@click.option("--left", type=float, required=True, help="left wheel speed, mm/s (or --raw)")
@click.option("--right", type=float, required=True, help="right wheel speed, mm/s (or --raw)")
@click.option(
    "--seconds",
    type=click.FloatRange(min=0, max=600),
    default=1.0,
    show_default=True,
    help="how long to drive before the stop",
)
@click.option("--raw", is_flag=True, help="native units: e-puck2 steps/s, Khepera pulses/10 ms")
def drive(
    name: str | None,
    config: str | None,
    kind: str | None,
    url: str | None,
    left: float,
    right: float,
    seconds: float,
    raw: bool,
) -> None:
    from rig.cli.safety import stop_on_signals

    target = _resolve(name, config, kind, url)
    # stop_on_signals: a kill or a closed terminal stops the robot like Ctrl-C;
    # the guardian: a kill -9 or a crash stops it too
    with _guardian(target), stop_on_signals():
        _drive(target, left, right, seconds, raw)
    click.echo("stopped")


def _guardian(target: RobotConfig) -> Any:
    from rig.guardian import GuardianError, GuardSpec, RobotSpec, guarded

    spec = GuardSpec(
        robots=(RobotSpec(target.name, target.kind, target.url),), label="rig robot drive"
    )
    try:
        return guarded(spec)
    except GuardianError as e:
        raise click.ClickException(f"{e}; refusing to move the robot without it") from None


def _drive(target: RobotConfig, left: float, right: float, seconds: float, raw: bool) -> None:
    from rig.devices import DeviceError, LimitError

    dev = _open(target)
    unit = "units" if raw else "mm/s"
    click.echo(
        f"{target.name} ({target.kind}) at {target.url}: {left:g}, {right:g} {unit} "
        f"for {seconds:g} s"
    )

    def command() -> None:
        if raw:
            dev.set_native_speeds(round(left), round(right))
        else:
            dev.set_wheel_speeds(left, right)

    try:
        try:
            command()
        except LimitError as e:
            raise click.ClickException(str(e)) from None
        # Refresh well inside the dead-man time, or the driver would stop the robot.
        refresh = target.deadman_s / 3
        t0 = time.monotonic()
        next_print = t0
        while (now := time.monotonic()) - t0 < seconds:
            command()
            if now >= next_print:
                s = dev.state()
                click.echo(
                    f"  t={now - t0:5.2f} s  left={s.left_mm:8.1f} mm  right={s.right_mm:8.1f} mm"
                )
                next_print += 0.5
            time.sleep(min(refresh, max(0.0, seconds - (now - t0))))
        dev.stop()
        s = dev.state()
        click.echo(f"  done: left={s.left_mm:.1f} mm  right={s.right_mm:.1f} mm")
    except KeyboardInterrupt:
        click.echo("  interrupted: stopping")
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    finally:
        _close(dev)  # always a confirmed stop


@robot.command(
    help="Stop the robot and confirm it stopped (NAME of --config, or --kind and --url)."
)
@_with_target
def stop(name: str | None, config: str | None, kind: str | None, url: str | None) -> None:
    from rig.cli.safety import stop_on_signals

    target = _resolve(name, config, kind, url)
    with stop_on_signals():  # let nothing cut the stop short
        dev = _open(target)
        _close(dev)  # close() sends the stop and waits for the robot to confirm it
    click.echo(f"{target.name} at {target.url}: stopped")
