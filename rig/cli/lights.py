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
            hidden=name == "off",  # accepted, but nothing to switch off again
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


@lights.command(help="Measure the light latency, its jitter and the camera's readout.")
@click.option(
    "--config", "config_path", required=True, type=click.Path(dir_okay=False), help="rig.toml"
)
@click.option("--sim", is_flag=True, help="Calibrate the simulated rig (its LEDs' own latency).")
@click.option(
    "--write",
    "write_path",
    type=click.Path(dir_okay=False),
    help="Write a copy of the config with the measured figures.",
)
@click.option(
    "--switches",
    type=click.IntRange(6, 10000),
    default=100,
    show_default=True,
    help="How many switches to time.",
)
@click.option("--dish", help="Dish in view with --sim (default: the catalog's first).")
@stopping_on_signals
def calibrate(
    config_path: str, sim: bool, write_path: str | None, switches: int, dish: str | None
) -> None:
    """Switch the lights at known times, find in each frame the switch splits the row
    where the light changes (the rolling shutter turns rows into times), and print
    the request→LED latency (mean, jitter) and the readout with their uncertainty.

    Keep the scene still and the lights the only thing changing. Takes about
    `switches` × 6 frames (20 s at 30 fps by default), more when the configured
    latency is long (each switch waits for the last one's change to be seen).

    \b
    Example:
      rig lights calibrate --config rig.toml --write rig-calibrated.toml
      rig lights calibrate --sim --config examples/sim.toml
    """
    from pathlib import Path

    from rig.config import ConfigError, load_config
    from rig.devices import DeviceError
    from rig.lighting.calibrate import CalibrationError, fit, measure, refer_to_measured_readout

    try:
        cfg = load_config(config_path)
    except ConfigError as e:
        raise click.ClickException(str(e)) from None
    camera, lights_dev, clock, close = _calibration_devices(cfg, sim, dish)
    try:
        samples, sent = measure(
            camera,
            lights_dev,
            clock,
            switches=switches,
            settle_s=max(0.5, 2 * cfg.lights.latency_ms / 1e3 + 0.1),
        )
        last = camera.read()
        cal = fit(samples, cfg.camera.height, cfg.camera.exposure_ms / 1e3, sent)
        cal = refer_to_measured_readout(
            cal, last, cfg.camera.exposure_ms / 1e3, getattr(camera, "stamp", None)
        )
    except (CalibrationError, DeviceError) as e:
        raise click.ClickException(f"calibration failed: {e}") from None
    finally:
        close()
    click.echo(f"calibrated {cfg.path}{' (simulated rig)' if sim else ''}:")
    for line in cal.lines():
        click.echo(f"  {line}")
    li = cfg.lights
    click.echo(
        f"  configured: latency {li.latency_ms:g} ms, jitter {li.jitter_ms:g} ms, "
        f"readout {cfg.camera.readout_ms:g} ms"
    )
    if write_path:
        from rig.emulate import rewrite_urls
        from rig.lighting.calibrate import write_figures

        values: dict[str, dict[str, float]] = {
            "lights": {"latency_ms": cal.latency_s * 1e3, "jitter_ms": cal.jitter_s * 1e3},
            "camera": {"readout_ms": cal.readout_s * 1e3},
        }
        if sim:
            # the simulated LEDs keep the truth they had, whatever the figures say
            s = cfg.sim
            values["sim"] = {
                "led_latency_ms": li.latency_ms if s.led_latency_ms is None else s.led_latency_ms,
                "led_jitter_ms": li.jitter_ms if s.led_jitter_ms is None else s.led_jitter_ms,
                "readout_ms": cfg.camera.readout_ms if s.readout_ms is None else s.readout_ms,
            }
        text = write_figures(cfg.raw_toml, values)
        text = rewrite_urls(text, {}, catalog=cfg.catalog.path)
        Path(write_path).write_text(text)
        click.echo(f"config with these figures written to {write_path}")


def _calibration_devices(cfg: Any, sim: bool, dish_name: str | None) -> Any:
    """(camera, lights, clock, close) for calibration; close switches the lights off."""
    from rig.config import ConfigError
    from rig.devices import DeviceError

    if sim:
        from rig.rig import open_sim_rig
        from rig.robots.select import choose_robot

        try:
            d = cfg.catalog.get(dish_name) if dish_name else cfg.catalog.dishes[0]
            robot = choose_robot(d, cfg.robots)
        except (ConfigError, ValueError) as e:
            raise click.ClickException(str(e)) from None
        rig = open_sim_rig(cfg, d, robot, use_tilt=False)
        return rig.camera, rig.lights, rig.clock, rig.close
    from rig.camera import open_camera
    from rig.clock import SystemClock
    from rig.lighting import open_lights

    for key, url in (("lights.url", cfg.lights.url), ("camera.url", cfg.camera.url)):
        if url == "sim":
            raise click.ClickException(f"{cfg.path}: [{key}] is 'sim': give --sim, or the URL")
    clock = SystemClock()
    try:
        lights_dev = open_lights(cfg.lights, clock)
    except DeviceError as e:
        raise click.ClickException(f"cannot open the lights: {e}") from None
    try:
        camera = open_camera(cfg.camera, clock)
    except DeviceError as e:
        lights_dev.close()
        raise click.ClickException(f"cannot open the camera: {e}") from None
    if hasattr(camera, "watch_lights"):  # an emulated camera sees the emulated LEDs
        camera.watch_lights(lights_dev)

    def close() -> None:
        try:
            lights_dev.close()
        finally:
            camera.close()

    return camera, lights_dev, clock, close
