"""`rig recover`: make a crashed session whole again."""

from __future__ import annotations

import click


@click.command()
@click.argument("session", type=click.Path(exists=True, dir_okay=False))
@click.argument("out", type=click.Path(dir_okay=False))
def recover(session: str, out: str) -> None:
    """Copy every record of SESSION that survived a crash into OUT, a complete
    MCAP file that Foxglove and seeking readers open. SESSION is not modified.

    `rig annotate` reads crashed sessions as they are; recover them to view
    them in Foxglove or to share them."""
    from rig.session.reader import SessionError
    from rig.session.recover import recover as do_recover

    try:
        r = do_recover(session, out)
    except SessionError as e:
        raise click.ClickException(str(e)) from None
    state = f"cut off ({r.problem})" if r.truncated else "already complete"
    click.echo(f"{session}: {state}; wrote {r.messages} messages on {r.channels} channels to {out}")
