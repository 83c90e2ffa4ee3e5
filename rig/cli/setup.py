"""`rig setup udev`: access to the rig's USB and serial devices without root."""

from __future__ import annotations

import grp
import os
import re
import shutil
import subprocess
from pathlib import Path

import click


@click.group(help="One-time setup of the PC that drives the rig.")
def setup() -> None:
    pass


@setup.command(
    help="Print udev rules for the configured lights hub (by VID:PID), the guide's Arduino "
    "serial port and Bluetooth rfcomm ports, with the commands that load them; --install "
    "writes them and reloads udev (needs root: sudo)."
)
@click.option(
    "--config", "config_path", required=True, type=click.Path(dir_okay=False), help="rig.toml"
)
@click.option("--install", is_flag=True, help="write the rules file and reload udev")
@click.option(
    "--rules-file",
    default=None,
    type=click.Path(dir_okay=False, path_type=Path),
    help="where --install writes [/etc/udev/rules.d/70-rig.rules]",
)
@click.option("--group", default=None, help="group given the devices [dialout]")
def udev(config_path: str, install: bool, rules_file: Path | None, group: str | None) -> None:
    from rig.config import ConfigError, load_config
    from rig.udev import GROUP, RELOAD, RULES_FILE, udev_rules

    try:
        cfg = load_config(config_path)
    except ConfigError as e:
        raise click.ClickException(str(e)) from None
    group = group or GROUP
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]{0,31}", group):
        # it goes into GROUP="..." of a file udev runs as root: a name, nothing else
        raise click.ClickException(f"--group {group!r}: not a group name (letters, digits, _.-)")
    rules = udev_rules(cfg, group=group)
    target = rules_file or Path(RULES_FILE)
    if not install:
        click.echo(rules.text, nl=False)
        click.echo(
            f"# to install: rig setup udev --config {config_path} | sudo tee {target}\n"
            f"#   then: sudo {' && sudo '.join(RELOAD)}   (or: sudo rig setup udev "
            f"--config {config_path} --install)",
            err=True,
        )
        _group_advice(group)
        return
    try:
        target.write_text(rules.text)
    except OSError as e:
        raise click.ClickException(
            f"cannot write {target}: {e.strerror or e}; run it as root "
            f"(sudo $(which rig) setup udev --config {config_path} --install), or: "
            f"rig setup udev --config {config_path} | sudo tee {target}"
        ) from None
    click.echo(f"wrote {target}: {', '.join(rules.devices)}")
    _reload(RELOAD)
    _group_advice(group)


def _reload(commands: tuple[str, ...]) -> None:
    if shutil.which("udevadm") is None:
        click.echo(f"udevadm not found; load the rules with: sudo {' && sudo '.join(commands)}")
        return
    for cmd in commands:
        p = subprocess.run(cmd.split(), capture_output=True, text=True, check=False)
        if p.returncode != 0:
            click.echo(f"`{cmd}` failed ({p.stderr.strip() or p.returncode}); run: sudo {cmd}")
            return
        click.echo(f"ran: {cmd}")
    click.echo("unplug and replug the hub and the Arduino if they were connected already")


def _group_advice(group: str) -> None:
    try:
        gid = grp.getgrnam(group).gr_gid
    except KeyError:
        click.echo(f"note: there is no group {group!r} here: sudo groupadd {group}", err=True)
        return
    if gid not in os.getgroups() and os.getuid() != 0:
        click.echo(
            f"note: you are not in group {group!r}: sudo usermod -aG {group} $USER, then log "
            "out and in again",
            err=True,
        )
