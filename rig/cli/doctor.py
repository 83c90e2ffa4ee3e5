"""`rig doctor`: is every device of a config reachable, and how fast?"""

from __future__ import annotations

import sys

import click

from rig.config import ConfigError, load_config


@click.command()
@click.option(
    "--config", "config_path", required=True, type=click.Path(dir_okay=False), help="rig.toml"
)
def doctor(config_path: str) -> None:
    """Open every device in the config, one at a time; report OK or the reason it
    failed, and the median/p99 round-trip latency of a harmless command. Each
    device is closed again (stopped, levelled, switched off) before the next."""
    from rig.doctor import run_doctor

    try:
        cfg = load_config(config_path)
    except ConfigError as e:
        raise click.ClickException(str(e)) from None
    failed = 0
    for c in run_doctor(cfg):
        lat = ""
        if c.median_ms is not None:
            lat = f"  round trip {c.median_ms:.2f} ms median, {c.p99_ms:.2f} ms p99"
        status = click.style("OK  ", fg="green") if c.ok else click.style("FAIL", fg="red")
        click.echo(f"{status} {c.device:<24} {c.url}\n     {c.detail}{lat}")
        failed += not c.ok
    if failed:
        click.echo(f"{failed} device(s) failed", err=True)
        sys.exit(1)
