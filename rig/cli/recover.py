"""`rig recover`: make a crashed session whole again."""

from __future__ import annotations

import click


@click.command()
@click.argument("session", type=click.Path(exists=True, dir_okay=False))
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
def recover(session: str, out: str, force: bool) -> None:
    """Copy every record of SESSION that survived a crash or damage into OUT, a
    complete MCAP file that Foxglove and seeking readers open. SESSION is not
    modified; an existing OUT is replaced only with --force, and only once the new
    file is whole.

    Damaged chunks (a CRC that does not match) are skipped and listed, by file
    offset, here and in OUT's `rig.recovered` metadata record.

    `rig annotate` reads crashed sessions as they are; recover them to view
    them in Foxglove or to share them."""
    from rig.session.reader import SessionError
    from rig.session.recover import recover as do_recover

    try:
        r = do_recover(session, out, overwrite=force)
    except SessionError as e:
        raise click.ClickException(str(e)) from None
    for d in r.damaged:
        click.echo(f"skipped damaged {d}", err=True)
    if r.orphan_messages:
        click.echo(
            f"skipped {r.orphan_messages} messages whose channel was in a damaged chunk", err=True
        )
    if r.complete:
        state = "already complete"
    elif r.damaged or r.orphan_messages:
        state = "damaged, partly recovered" + (" and cut off" if r.truncated else "")
    else:
        state = f"cut off ({r.problem})"
    click.echo(f"{session}: {state}; wrote {r.messages} messages on {r.channels} channels to {out}")
