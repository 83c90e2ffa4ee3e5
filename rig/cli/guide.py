"""`rig guide home|move Z|status|setup`: the camera guide by hand (GRBL, or an emulator).

The guide is `[guide]` of `--config rig.toml`, or `--url` alone (with `--travel`
and `--speed`). `--url emulator://` runs an emulated GRBL board in-process.

Opening the serial port resets an Arduino UNO (DTR), and GRBL then forgets where
it homed: with homing enabled it starts locked, and its position counter starts
at 0 wherever the carriage stands. So `move` homes first by default; `--no-home`
only unlocks, and z is then only right if the carriage was where GRBL assumes.

`setup` writes the `$` settings the config's mechanics imply (`rig.guide.setup`):
a diff against the board's `$$`, a confirmation, the writes, `$$` again.
"""

from __future__ import annotations

from typing import Any

import click

from rig.cli.safety import stopping_on_signals


def _guide_config(
    url: str | None,
    config: str | None,
    travel: float | None,
    speed: float | None,
    home: bool | None,
) -> Any:
    from dataclasses import replace

    from rig.config import ConfigError, GuideConfig, load_config

    if (url is None) == (config is None):
        raise click.UsageError("give either --url URL or --config FILE")
    if config is not None:
        try:
            g = load_config(config).guide
        except ConfigError as e:
            raise click.ClickException(str(e)) from None
        if g.url == "sim":
            raise click.ClickException(
                f"{config}: [guide] url is 'sim'; these commands drive a real guide or an "
                "emulator: put its URL in the config or pass --url"
            )
    else:
        g = GuideConfig(url=url or "")
    changes: dict[str, Any] = {}
    if travel is not None:
        changes["travel_mm"] = travel
    if speed is not None:
        changes["speed_mm_s"] = speed
    if home is not None:
        changes["home_on_connect"] = home
    return replace(g, **changes)


def _open(cfg: Any) -> Any:
    from rig.clock import SystemClock
    from rig.devices import DeviceError
    from rig.guide import open_guide

    try:
        return open_guide(cfg, SystemClock())
    except DeviceError as e:
        raise click.ClickException(f"cannot open the guide: {e}") from None


def _close(dev: Any) -> None:
    from rig.devices import DeviceError

    try:
        dev.close()
    except DeviceError as e:
        raise click.ClickException(str(e)) from None


def _position_caveat(dev: Any, homed: bool) -> str | None:
    """Opening the port reset GRBL, so unless it homed just now its z is counted
    from wherever the carriage happened to stand: say so next to every z shown."""
    if homed:
        return None
    if not dev.settings.get(22):
        return (
            "homing is off ($22=0): opening the port reset the Arduino and GRBL counts z "
            "from where the carriage stood then; z is right only if it started at the "
            "bottom (z=0)"
        )
    return (
        "not homed (only unlocked): GRBL counts z from where the carriage stood when the "
        "port was opened; run `rig guide home` or move with --home"
    )


_target = [
    click.option("--url", help="serial:///dev/ttyACM0?baud=115200, tcp://HOST:PORT, emulator://"),
    click.option("--config", type=click.Path(dir_okay=False), help="rig.toml ([guide] table)"),
    click.option("--travel", type=click.FloatRange(min=1), help="travel in mm [config, or 300]"),
    click.option("--speed", type=click.FloatRange(min=0.1), help="mm/s [config, or 23]"),
]


def _with_target(f: Any) -> Any:
    for deco in reversed(_target):
        f = deco(f)
    return f


def _report(dev: Any) -> str:
    s = dev.state()
    return f"z={s.z_mm:.3f} mm ({s.status})"


def _guarded(f: Any) -> Any:
    """Under a guardian that feed-holds the guide if this process dies mid-move."""
    import functools

    @functools.wraps(f)
    def wrapper(*args: Any, **kw: Any) -> Any:
        from rig.guardian import GuardianError, GuardSpec, guarded

        cfg = _guide_config(kw["url"], kw["config"], kw["travel"], kw["speed"], home=False)
        # an emulator:// guide lives in this process and dies with it
        url = None if cfg.url.startswith("emulator://") else cfg.url
        try:
            guard = guarded(GuardSpec(guide_url=url, label=f"rig guide {f.__name__}"))
        except GuardianError as e:
            raise click.ClickException(f"{e}; refusing to move the guide without it") from None
        with guard:
            return f(*args, **kw)

    return wrapper


@click.group(help="Drive the camera's linear guide (GRBL 1.1) by hand.")
def guide() -> None:
    pass


@guide.command(help="Run GRBL's homing cycle ($H).")
@_with_target
@stopping_on_signals
@_guarded
def home(url: str | None, config: str | None, travel: float | None, speed: float | None) -> None:
    from rig.devices import DeviceError

    cfg = _guide_config(url, config, travel, speed, home=False)
    dev = _open(cfg)
    try:
        click.echo(f"guide {cfg.url}: homing")
        dev.home()
        click.echo(f"guide {cfg.url}: homed, {_report(dev)}")
    except KeyboardInterrupt:
        click.echo("interrupted: stopping")
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    finally:
        _close(dev)


@guide.command(help="Move to Z mm (0 = lowest camera) with one G1 move and wait until there.")
@click.argument("z", type=float)
@_with_target
@click.option(
    "--home/--no-home",
    default=None,
    help="home first [config's home_on_connect; with --url: home if GRBL has homing on]",
)
@stopping_on_signals
@_guarded
def move(
    z: float,
    url: str | None,
    config: str | None,
    travel: float | None,
    speed: float | None,
    home: bool | None,
) -> None:
    from rig.devices import DeviceError, LimitError

    cfg = _guide_config(url, config, travel, speed, home)
    # --url alone: home when GRBL can ($22=1); an explicit --home or the config's
    # home_on_connect must home, or fail saying why.
    want_home = True if home is None and url is not None else cfg.home_on_connect
    required = home is not None or url is None
    if not 0 <= z <= cfg.travel_mm:
        raise click.ClickException(f"guide {cfg.url}: z={z:g} mm outside 0..{cfg.travel_mm:g} mm")
    from dataclasses import replace

    dev = _open(replace(cfg, home_on_connect=False))  # home below, once $22 is known
    try:
        homed = False
        if want_home and dev.settings.get(22):
            click.echo(f"guide {cfg.url}: homing")
            dev.home()
            homed = True
        elif want_home and required:
            raise click.ClickException(
                f"guide {cfg.url}: cannot home: homing is disabled in GRBL ($22=0); enable it "
                "(needs a limit switch) or move with --no-home"
            )
        start = dev.state().z_mm
        caveat = _position_caveat(dev, homed=homed)
        if caveat:
            click.echo(f"warning: {caveat}", err=True)
        click.echo(f"guide {cfg.url}: {_report(dev)} -> z={z:.3f} mm at {cfg.speed_mm_s:g} mm/s")
        dev.line_to(z)
        dev.wait_idle(abs(z - start) / cfg.speed_mm_s * 1.5 + 10.0)
        click.echo(f"guide {cfg.url}: {_report(dev)}")
    except KeyboardInterrupt:
        click.echo("interrupted: holding")
    except (DeviceError, LimitError) as e:
        raise click.ClickException(str(e)) from None
    finally:
        _close(dev)


@guide.command(help="Show position, state and the GRBL settings that matter.")
@_with_target
def status(url: str | None, config: str | None, travel: float | None, speed: float | None) -> None:
    from rig.devices import DeviceError

    cfg = _guide_config(url, config, travel, speed, home=False)
    dev = _open(cfg)
    try:
        s = dev.settings
        click.echo(f"guide {cfg.url}: GRBL {dev.version}, {_report(dev)}")
        click.echo(
            f"  Z: travel $132={s.get(132, float('nan')):g} mm, max rate "
            f"$112={s.get(112, float('nan')):g} mm/min, accel $122={s.get(122, float('nan')):g} "
            f"mm/s2, {s.get(102, float('nan')):g} steps/mm"
        )
        flags = {20: "soft limits", 21: "hard limits", 22: "homing"}
        click.echo("  " + ", ".join(f"{n} {'on' if s.get(k) else 'off'}" for k, n in flags.items()))
        for m in dev.messages:
            click.echo(f"  [MSG:{m}]")
        caveat = _position_caveat(dev, homed=False)
        if caveat:
            click.echo(f"  note: {caveat}")
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    finally:
        _close(dev)


@guide.command(
    help="Write the GRBL settings the config implies ($102 steps/mm, $112, $122, $132, "
    "$3, $20-$23): shows the diff against the board's $$, writes only what changed after "
    "confirmation, then reads $$ again to verify."
)
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="rig.toml ([guide] table)",
)
@click.option("--yes", is_flag=True, help="write without asking")
def setup(config_path: str, yes: bool) -> None:
    cfg = _guide_config(None, config_path, None, None, home=False)
    dev = _open_settings_only(cfg)
    try:
        _setup(dev, cfg, config_path, yes)
    finally:
        _close(dev)


def _open_settings_only(cfg: Any) -> Any:
    from rig.clock import SystemClock
    from rig.devices import DeviceError
    from rig.guide import open_guide

    try:
        return open_guide(cfg, SystemClock(), settings_only=True)
    except DeviceError as e:
        raise click.ClickException(f"cannot open the guide: {e}") from None


def _setup(dev: Any, cfg: Any, config_path: str, yes: bool) -> None:
    from rig.devices import DeviceError
    from rig.guide import setup as gs

    current = dev.settings
    changes = gs.diff(gs.plan(cfg, current), current)
    click.echo(f"guide {cfg.url}: GRBL {dev.version}, settings from {config_path} [guide]")
    if not changes:
        click.echo("GRBL already matches the config: nothing to write")
        return
    for c in changes:
        old = "(missing)" if c.old is None else gs.format_value(c.number, c.old)
        click.echo(
            f"  ${c.number:<4} {old:>10} -> {gs.format_value(c.number, c.new):<10} "
            f"{c.what} ({c.why})"
        )
    if not yes:
        click.confirm(f"write {len(changes)} setting(s) to GRBL's EEPROM?", abort=True)
    try:
        gs.write(dev, changes)
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    click.echo(
        f"wrote and verified {len(changes)} setting(s): " + " ".join(c.line for c in changes)
    )
    if cfg.homing:
        click.echo(
            f"next: rig guide home --config {config_path}  (with homing on, GRBL starts "
            "locked after every reset until it homes)"
        )
    else:
        click.echo(f"next: rig guide move 10 --config {config_path} --no-home")
