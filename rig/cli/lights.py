"""`rig lights white|uv|off|status`: the light hub by hand.

The hub is `[lights]` of `--config rig.toml`, or `--url usbhub://1-2.3` (or
`usbhub://VID:PID`) with `--white-port`/`--uv-port`. `--fake` runs the same
driver on the fake pyusb backend (no hardware; each run starts a fresh fake, so
it prints the control transfers it sent). `white`/`uv` leave the light on when
the command exits, unless `--seconds S` is given; `off` switches both off.
"""

from __future__ import annotations

from typing import Any

import click

from rig.cli.safety import stopping_on_signals


def _lights_config(
    url: str | None, config: str | None, white: int | None, uv: int | None, fake: bool
) -> Any:
    from dataclasses import replace

    from rig.config import ConfigError, LightsConfig, load_config

    if url is not None and config is not None:
        raise click.UsageError("give either --url URL or --config FILE")
    if config is not None:
        try:
            cfg = load_config(config).lights
        except ConfigError as e:
            raise click.ClickException(str(e)) from None
        if cfg.url == "sim" and not fake:
            raise click.ClickException(
                f"{config}: [lights] url is 'sim'; give the hub's URL, or --fake"
            )
    elif url is not None:
        cfg = LightsConfig(url=url)
    elif fake:
        cfg = LightsConfig(url="fakehub://1-1")
    else:
        raise click.UsageError("give --url URL, --config FILE, or --fake")
    if fake and not cfg.url.startswith("fakehub://"):
        scheme, sep, rest = cfg.url.partition("://")
        cfg = replace(cfg, url=f"fakehub://{rest if sep and scheme == 'usbhub' else ''}")
    changes: dict[str, Any] = {}
    if white is not None:
        changes["white_port"] = white
    if uv is not None:
        changes["uv_port"] = uv
    cfg = replace(cfg, **changes)
    if cfg.white_port == cfg.uv_port:
        raise click.UsageError(f"white and UV are both on port {cfg.white_port}")
    return cfg


def _open(cfg: Any, switch_off: bool) -> Any:
    from rig.clock import SystemClock
    from rig.devices import DeviceError
    from rig.lighting import open_lights

    try:
        return open_lights(cfg, SystemClock(), switch_off=switch_off)
    except DeviceError as e:
        raise click.ClickException(f"cannot open the lights: {e}") from None


def _show_transfers(dev: Any) -> None:
    backend = getattr(dev, "backend", None)
    if backend is None or not hasattr(backend, "transfers"):
        return
    click.echo("  control transfers (fake backend):")
    for t in backend.transfers:
        data = f" -> {t.data.hex()}" if t.bmRequestType & 0x80 else ""
        click.echo(
            f"    {t.location:>5}  bmRequestType=0x{t.bmRequestType:02X} "
            f"bRequest=0x{t.bRequest:02X} wValue=0x{t.wValue:04X} wIndex={t.wIndex}{data}"
        )


_target = [
    click.option("--url", help="usbhub://1-2.3 or usbhub://VID:PID (fakehub://... with --fake)"),
    click.option("--config", type=click.Path(dir_okay=False), help="rig.toml ([lights] table)"),
    click.option("--white-port", type=click.IntRange(1, 32), help="hub port of the white LEDs [1]"),
    click.option("--uv-port", type=click.IntRange(1, 32), help="hub port of the UV LEDs [2]"),
    click.option("--fake", is_flag=True, help="use the fake USB backend (no hardware)"),
]


def _with_target(f: Any) -> Any:
    for deco in reversed(_target):
        f = deco(f)
    return f


@stopping_on_signals
def _switch(
    light_name: str,
    url: str | None,
    config: str | None,
    white_port: int | None,
    uv_port: int | None,
    fake: bool,
    seconds: float | None,
) -> None:
    import time

    from rig.devices import DeviceError, Light

    cfg = _lights_config(url, config, white_port, uv_port, fake)
    dev = _open(cfg, switch_off=False)
    light = Light(light_name)
    try:
        sw = dev.set(light)
        click.echo(f"lights {cfg.url}: {light.value} at t={sw.t:.6f} (hub {dev.hub.location})")
        if seconds is not None and light != Light.OFF:
            try:
                time.sleep(seconds)
            finally:
                dev.set(Light.OFF)
                click.echo(f"lights {cfg.url}: off after {seconds:g} s")
        _show_transfers(dev)
    except KeyboardInterrupt:
        dev.close()  # switches off
        raise click.ClickException("interrupted: lights switched off") from None
    except DeviceError as e:
        dev.close()
        raise click.ClickException(str(e)) from None
    dev.release()  # leave the light as set


@click.group(help="Switch the white/UV lights on the USB hub by hand.")
def lights() -> None:
    pass


for _name, _help in (
    ("white", "White light on, UV off."),
    ("uv", "UV light on, white off."),
    ("off", "Both off."),
):

    def _make(name: str) -> Any:
        @_with_target
        @click.option(
            "--seconds",
            type=click.FloatRange(min=0, max=3600),
            help="switch off again after this long",
        )
        def cmd(
            url: str | None,
            config: str | None,
            white_port: int | None,
            uv_port: int | None,
            fake: bool,
            seconds: float | None,
        ) -> None:
            _switch(name, url, config, white_port, uv_port, fake, seconds)

        return cmd

    lights.command(name=_name, help=_help)(_make(_name))


@lights.command(help="Read back the power state of the white and UV ports from the hub.")
@_with_target
def status(
    url: str | None, config: str | None, white_port: int | None, uv_port: int | None, fake: bool
) -> None:
    from rig.devices import DeviceError

    cfg = _lights_config(url, config, white_port, uv_port, fake)
    dev = _open(cfg, switch_off=False)
    try:
        hub = dev.hub
        click.echo(f"lights {cfg.url}: hub {hub.location}, {hub.ports} ports")
        for name, port in (("white", cfg.white_port), ("uv", cfg.uv_port)):
            st = hub.port_status(port)
            raw = ", ".join(f"wPortStatus=0x{s.status:04X}" for s in st)
            on = any(s.powered for s in st)
            click.echo(f"  {name:5} port {port}: {'on' if on else 'off'} ({raw})")
        if hasattr(getattr(dev, "backend", None), "transfers"):
            click.echo(
                "  note: a fake hub is created afresh by every command, with every port "
                "powered (as the kernel leaves a new hub); nothing carries over from an "
                "earlier `rig lights` command"
            )
        _show_transfers(dev)
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    finally:
        dev.release()
