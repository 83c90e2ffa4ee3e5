"""`rig export SESSION --to csv|parquet DIR`: a session's channels as tables."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import click

PARQUET_HINT = (
    "writing Parquet needs pyarrow, which is not installed; install it with "
    "`pip install 'rig[parquet]'` (or `pip install pyarrow`), or use --to csv"
)


def export_session(session: Path, fmt: str, out: Path) -> tuple[dict[str, int], bool, str]:
    """Write one file per channel and metadata.json into `out`; returns rows per table,
    whether the session was truncated, and why."""
    from rig.session.frames import TruncatedSessionWarning, as_records, read

    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401  (pandas' Parquet engine)
        except ImportError:
            raise click.ClickException(PARQUET_HINT) from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedSessionWarning)  # reported below instead
        s = read(session)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, int] = {}
    for name, df in s.tables().items():
        if fmt == "csv":
            as_records(df).to_csv(out / f"{name}.csv")
        else:
            df.to_parquet(out / f"{name}.parquet")
        rows[name] = len(df)
    info = {
        "session": str(session),
        "epoch_ns": s.epoch_ns,
        "truncated": s.truncated,
        "problem": s.problem,
        "rows": rows,
        "metadata": s.metadata,
    }
    (out / "metadata.json").write_text(json.dumps(info, indent=2) + "\n")
    return rows, s.truncated, s.problem


@click.command("export")
@click.argument("session", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--to",
    "fmt",
    type=click.Choice(["csv", "parquet"]),
    required=True,
    help="Table format (parquet needs the [parquet] extra).",
)
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
def export(session: Path, fmt: str, out: Path) -> None:
    """Write SESSION's channels (frames, robot, guide, tilt, lights, events, truth) as
    one table each into OUT, indexed by rig time `t` (s), with metadata.json beside
    them. A truncated session exports everything before the damage and says so.

    \b
    Example:
      rig export s.mcap --to csv tables/
      rig export s.mcap --to parquet tables/
    """
    from rig.outdir import os_problem
    from rig.session.reader import SessionError

    if not session.exists():
        raise click.ClickException(f"{session}: no such file")
    if out.exists() and not out.is_dir():
        raise click.ClickException(f"{out}: exists and is not a directory")
    try:
        rows, truncated, problem = export_session(session, fmt, out)
    except SessionError as e:
        raise click.ClickException(str(e)) from None
    except OSError as e:  # a folder that cannot be made or written, a full disk
        raise click.ClickException(os_problem(e, out)) from None
    ext = "csv" if fmt == "csv" else "parquet"
    click.echo(
        f"wrote {', '.join(f'{n}.{ext} ({k} rows)' for n, k in rows.items())} and "
        f"metadata.json to {out}"
    )
    if truncated:
        click.echo(
            f"warning: {session} is truncated ({problem}); exported everything before the damage",
            err=True,
        )
