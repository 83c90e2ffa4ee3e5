"""`rig emulate`: emulated devices on loopback for a no-hardware rig."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import click

from rig.cli.params import PositiveFinite
from rig.cli.safety import stopping_on_signals
from rig.config import ConfigError, load_config


@click.command()
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="rig.toml to emulate.",
)
@click.option(
    "--write",
    "write_path",
    type=click.Path(dir_okay=False),
    help="Write a copy of the config with every URL pointing at the emulators.",
)
@click.option(
    "--seconds",
    type=PositiveFinite(unit=" s"),
    help="Stop after this long (default: until Ctrl-C).",
)
@click.option(
    "--separate",
    is_flag=True,
    help="Run each robot and the guide emulator in a process of its own (its pid is "
    "printed), to kill, freeze (SIGSTOP) or restart one from outside.",
)
@click.option(
    "--dish",
    help="The dish in the twin world, riding on the robot that carries it "
    "(default: the catalog's first). Sweep with the same --dish.",
)
@click.option(
    "--truth",
    "truth_path",
    type=click.Path(dir_okay=False),
    help="Append each camera frame's truth (dish box, pose, camera height, tilt, light) "
    "to this JSON-lines file (docs/emulate.md).",
)
@stopping_on_signals  # `kill` too stops the emulators cleanly (no orphaned firmware)
def emulate(
    config_path: str,
    write_path: str | None,
    seconds: float | None,
    separate: bool,
    dish: str | None,
    truth_path: str | None,
) -> None:
    """Start emulators for every device of a config and print their URLs.

    The emulators speak the real protocols on real transports (TCP, ptys, the
    tilt firmware itself on TCP, the fake USB backend), so `rig sweep`, `rig
    doctor` and the jog commands run their real drivers against them.

    They share one twin world: the wheel speeds sent to the dish's robot move
    the dish, the GRBL carriage sets the camera height, the tilt firmware's
    fake servos tilt the platform, the hub's port power lights it, and the
    camera (twin://) renders it in real time at its fps. --truth records what
    the camera saw, frame by frame (docs/emulate.md):

    \b
      rig emulate --config examples/sim.toml --write /tmp/emulated.toml --dish sauce-dish &
      # once it says "emulating":
      rig sweep --config /tmp/emulated.toml --dish sauce-dish --seconds 10 --out e.mcap
      kill %1     # or Ctrl-C in its own terminal: every emulator stops
    """
    from rig.emulate import EmulatedRig, rewrite_urls

    try:
        cfg = load_config(config_path)
        if dish is not None:
            cfg.catalog.get(dish)
    except ConfigError as e:
        raise click.ClickException(str(e)) from None
    with tempfile.TemporaryDirectory(prefix="rig-emulate-") as td:
        click.echo("starting emulators ...", err=True)
        try:
            truth = Path(truth_path) if truth_path else None
            rig = EmulatedRig(cfg, Path(td), separate=separate, dish=dish, truth=truth)
            urls = rig.start()
        except Exception as e:
            raise click.ClickException(f"starting the emulators failed: {e}") from None
        try:
            width = max(len(k) for k in urls)
            for key, url in urls.items():
                click.echo(f'{key:<{width}} = "{url}"')
            for key, pid in rig.pids.items():
                click.echo(f"{key.removesuffix('.url')} emulator pid {pid}", err=True)
            if write_path:
                text = rewrite_urls(cfg.raw_toml, urls, catalog=cfg.catalog.path)
                Path(write_path).write_text(text)
                click.echo(f"config written to {write_path}")
            click.echo("emulating; Ctrl-C stops", err=True)
            t0 = time.monotonic()
            while seconds is None or time.monotonic() - t0 < seconds:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            rig.close()
