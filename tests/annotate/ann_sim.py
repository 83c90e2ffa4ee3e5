"""Helpers to record and annotate small simulated sessions in tests."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner
from simrig import sim_config

from rig.annotate.pipeline import Options, annotate
from rig.session import SessionReader, SessionWriter

ROOT = Path(__file__).resolve().parents[2]


def write_config(
    dest: Path,
    width: int = 640,
    height: int = 360,
    sim: dict[str, object] | None = None,
    guide: dict[str, object] | None = None,
) -> Path:
    """examples/sim.toml at another size, with [sim] and [guide] keys overridden. The
    annotation material keeps the open-loop path its figures were measured on (the
    closed-loop planner stands the robot still more, making other pairs)."""
    sections = {"sim": sim or {}, "guide": guide or {}, "sweep": {"planner": "boustrophedon"}}
    return sim_config(dest, width, height, sections)


def record(config: Path, dish: str, frames: int, out: Path, seed: int | None = None) -> Path:
    from rig.cli import main

    args = [
        "sweep",
        "--sim",
        "--config",
        str(config),
        "--dish",
        dish,
        "--frames",
        str(frames),
        "--out",
        str(out),
        "--force",
    ]
    if seed is not None:
        args += ["--seed", str(seed)]
    r = CliRunner().invoke(main, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return out


def run(paths: list[Path], out: Path, **kw: object) -> dict:
    opts = Options(
        out=out, workers=kw.pop("workers", 0), executor=kw.pop("executor", "inline"), **kw
    )  # type: ignore[arg-type]
    return annotate(paths, opts)


def rewrite(src: Path, dst: Path, change) -> Path:
    """Copy a session record by record; change(topic, data) returns data, or None to drop it."""
    r = SessionReader(src)
    meta = r.metadata()
    with SessionWriter(dst) as w:
        for name, values in meta.items():
            w.metadata(name, values)
        for rec in r.records():
            d = change(rec.topic, dict(rec.data))
            if d is not None:
                w.write(rec.topic, rec.t, d)
    return dst
