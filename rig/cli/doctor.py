"""`rig doctor`: is every device of a config reachable, and how fast? And if not,
what to do next."""

from __future__ import annotations

import sys

import click


@click.command()
@click.option(
    "--config", "config_path", required=True, type=click.Path(dir_okay=False), help="rig.toml"
)
@click.option(
    "--only",
    multiple=True,
    metavar="DEVICE",
    help="check only this device: robots, a robot's name, guide, lights, camera, tilt (repeatable)",
)
@click.option(
    "--offline",
    is_flag=True,
    help="check the config and the form of every URL; open nothing",
)
def doctor(config_path: str, only: tuple[str, ...], offline: bool) -> None:
    """Open every device in the config, one at a time; report OK or the reason it
    failed with the one next step, warnings for devices that work but are not
    right yet (an uncalibrated tilt IMU, a camera exposure that is not locked), and
    the median/p99 round-trip latency of a harmless command. Each device is closed
    again (stopped, levelled, switched off) before the next. A rig that passes
    ends with the sweep command it is ready for. The steps point into
    docs/hardware-setup.md."""
    from rig.config import ConfigError, load_config
    from rig.doctor import check_forms, known_devices, ready_command, run_doctor

    try:
        cfg = load_config(config_path)
    except ConfigError as e:
        raise click.ClickException(str(e)) from None
    known = known_devices(cfg)
    for name in only:
        if name not in known:
            raise click.UsageError(f"--only {name!r}: this config has {', '.join(known)}")
    checks = []
    for c in (check_forms if offline else run_doctor)(cfg, only):
        checks.append(c)
        lat = ""
        if c.median_ms is not None:
            lat = f"  round trip {c.median_ms:.2f} ms median, {c.p99_ms:.2f} ms p99"
        status = click.style("OK  ", fg="green") if c.ok else click.style("FAIL", fg="red")
        click.echo(f"{status} {c.device:<26} {c.url}\n     {c.detail}{lat}")
        for w in c.warnings:
            click.echo(f"     {click.style('WARN', fg='yellow')} {w}")
        if not c.ok:
            click.echo(f"     next: {c.next_step}")
    failed = sum(not c.ok for c in checks)
    warned = sum(len(c.warnings) for c in checks)
    if failed:
        click.echo(f"{failed} device(s) failed", err=True)
        sys.exit(1)
    if offline:
        click.echo(f"config OK (nothing opened); next: rig doctor --config {config_path}")
    elif only:
        click.echo(f"checked: {', '.join(only)}")
    else:
        ready = ready_command(cfg, checks)
        if ready:
            note = f"  ({warned} warning(s) above)" if warned else ""
            click.echo(f"ready: {ready}{note}")
        else:
            sims = [c.device for c in checks if c.simulated]
            click.echo(
                f"not ready for a real sweep: {', '.join(sims)} still 'sim' in {config_path}; "
                "give each its URL (docs/hardware-setup.md)"
            )
