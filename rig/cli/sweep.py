"""`rig sweep`: record a session."""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path
from typing import Any

import click

from rig.cli.params import PositiveFinite
from rig.config import ConfigError, load_config

# --until-coverage with neither --seconds nor --frames: the cap, in rig seconds (virtual
# with --sim). A dish the camera never finds, or bins the rig cannot reach, never raise
# the coverage: without a cap such a sweep would drive until someone stops it. 30 min
# is several times what the closed loop takes to 95 % on the example dishes.
COVERAGE_CAP_S = 1800.0
# the sweep stopped at its cap short of --until-coverage (1: failed or unsafe stop)
EXIT_COVERAGE_SHORT = 3


class _ProgressLine:
    """One status line, redrawn at most 5 times a second on a terminal,
    or a plain line every 10 % when output goes to a file."""

    def __init__(
        self, total_frames: int | None, total_s: float | None, until: float | None = None
    ) -> None:
        self.until = until
        self.total_frames = total_frames
        self.total_s = total_s
        self.tty = sys.stderr.isatty()
        self.last = 0.0
        self.last_decile = -1
        self.t0 = time.monotonic()

    def __call__(self, p: Any) -> None:
        now = time.monotonic()
        if self.total_frames:
            frac = p.frames / self.total_frames
        elif self.total_s:
            frac = p.t_elapsed / self.total_s
        else:
            frac = 0.0
        ds = p.figures.dataset if p.figures is not None else 0.0
        if self.until is not None:
            frac = max(frac, min(1.0, ds / self.until))
        frac = min(1.0, frac)
        fps = p.frames / max(1e-6, now - self.t0)
        line = (
            f"frames {p.frames}"
            + (f"/{self.total_frames}" if self.total_frames else "")
            + f"  pairs {p.pairs} (unique {p.unique})  dataset coverage {100 * ds:5.1f} %"
            + f"  path coverage {100 * p.coverage:5.1f} %  mixed {p.by_light['mixed']}"
            + f"  t {p.t_elapsed:6.1f}s  {fps:5.1f} frames/s (wall)"
        )
        if self.tty:
            if now - self.last >= 0.2 or frac >= 1.0:
                self.last = now
                bar = "#" * int(24 * frac)
                with contextlib.suppress(OSError, ValueError, RuntimeError):
                    click.echo(f"\r[{bar:<24}] {line}", nl=False, err=True)
        else:
            decile = int(frac * 10)
            if decile != self.last_decile:
                self.last_decile = decile
                with contextlib.suppress(OSError, ValueError, RuntimeError):
                    click.echo(line, err=True)

    def done(self) -> None:
        if self.tty:
            with contextlib.suppress(OSError, ValueError, RuntimeError):
                click.echo("", err=True)


def _coverage_lines(res: Any, until: float | None) -> bool:
    """The sweep's estimate of the coverage figures, and what is missing when a cap
    ended a sweep that was to reach a dataset coverage: True then."""
    from rig.coverage import summary_line

    f = res.figures
    click.echo(f"estimated at sweep time: {summary_line(f)}")
    if until is None:
        return False
    if res.stopped_by == "coverage" or f.dataset >= until:
        click.echo(f"reached dataset coverage {100 * f.dataset:.1f} % (asked {100 * until:.0f} %)")
        return False
    missing = "; still missing: " + "; ".join(f.missing) if f.missing else ""
    click.echo(f"dataset coverage {100 * f.dataset:.1f} % is short of {100 * until:.0f} %{missing}")
    return res.stopped_by == "limit"


def _start_live(host: str, port: int, every_n_frames: int) -> Any:
    from rig.sweep.live import LiveError, LiveView

    viewer = LiveView(port=port, host=host, every_n_frames=every_n_frames)
    try:
        bound = viewer.start()
    except LiveError as e:
        raise click.ClickException(str(e)) from None
    click.echo(
        f"live view: ws://{host}:{bound} (Foxglove: Open connection → Foxglove WebSocket)",
        err=True,
    )
    return viewer


def _close_live(viewer: Any) -> None:
    if viewer is not None:
        viewer.close()


@click.command()
@click.option(
    "--config", "config_path", required=True, type=click.Path(dir_okay=False), help="rig.toml"
)
@click.option("--dish", required=True, help="Dish name from the catalog the config points to.")
@click.option(
    "--out", required=True, type=click.Path(dir_okay=False), help="Session file to write (.mcap)."
)
@click.option("--frames", type=click.IntRange(min=1), help="Stop after this many frames.")
@click.option(
    "--seconds",
    type=PositiveFinite(unit=" s"),
    help="Stop after this long (virtual seconds with --sim).",
)
@click.option(
    "--until-coverage",
    type=click.FloatRange(min=0.0, max=1.0, min_open=True),
    help="Stop when the dataset coverage (docs/coverage.md), as the sweep estimates it, "
    "reaches this fraction (e.g. 0.95); --seconds/--frames then cap the sweep, "
    f"{COVERAGE_CAP_S:g} s of rig time when neither is given. Stopped by the cap short of "
    f"it: prints what is missing and exits {EXIT_COVERAGE_SHORT}.",
)
@click.option(
    "--sim", is_flag=True, help="Use the simulated twin rig instead of the devices' URLs."
)
@click.option(
    "--robot",
    "robot_name",
    help="Robot from the config (default: chosen by the dish's weight and size).",
)
@click.option(
    "--tilt/--no-tilt",
    default=None,
    help="Tilt the dish (needs the Khepera with the platform). Default: when available.",
)
@click.option("--seed", type=int, help="Override [sim].seed.")
@click.option("--force", is_flag=True, help="Overwrite an existing session file.")
@click.option(
    "--live",
    is_flag=True,
    help="Serve the running sweep to Foxglove (Open connection → Foxglove WebSocket); needs "
    "the [live] extra. Never slows the capture: what the viewer cannot take is dropped.",
)
@click.option(
    "--live-port",
    type=click.IntRange(0, 65535),
    default=8765,
    show_default=True,
    help="Port of the live view (0: any free port).",
)
@click.option(
    "--live-host",
    default="127.0.0.1",
    show_default=True,
    help="Address the live view listens on (0.0.0.0: reachable from the lab network).",
)
def sweep(
    config_path: str,
    dish: str,
    out: str,
    frames: int | None,
    seconds: float | None,
    until_coverage: float | None,
    sim: bool,
    robot_name: str | None,
    tilt: bool | None,
    seed: int | None,
    force: bool,
    live: bool,
    live_port: int,
    live_host: str,
) -> None:
    """Sweep a dish across the platform and record every frame to a session.

    With `[sweep] planner = "coverage"` (the default) the robot, the camera
    height and (with the tilt platform) the tilt go toward the emptiest bins of
    dataset coverage (docs/coverage.md); with "boustrophedon" the robot follows
    open-loop lanes inside the guard rails while height and tilt vary
    continuously. The lights alternate white/UV every N frames. Ctrl-C, SIGTERM
    and SIGHUP stop the robot, level the tilt, switch the lights off and leave a
    valid session (exit 128 + the signal's number). With real devices a
    guardian process does the same if this one is killed or crashes, and writes
    what it did to OUT.guardian.jsonl (`rig recover` imports it). A device whose
    state grows older than its [health] limit pauses the sweep until it is
    reconnected (up to [sweep] reconnect_s). Exit 1 when the sweep failed or any
    safe-stop step could not be confirmed, 3 when its cap stopped a sweep
    --until-coverage short of the coverage asked. See docs/safety.md.

    \b
    Example:
      rig sweep --sim --config examples/sim.toml --dish sauce-dish --frames 600 --out s.mcap
      rig sweep --sim --config examples/sim.toml --dish soup-bowl --until-coverage 0.95 \\
        --seconds 600 --out s.mcap
    """
    t_start = time.monotonic()
    import dataclasses

    from rig.outdir import OutputDirError, check_output_file
    from rig.rig import open_real_rig, open_sim_rig
    from rig.robots.select import NoRobotForDish, choose_robot
    from rig.sweep import check_geometry, timing_warnings
    from rig.sweep.checks import reported_timing

    try:
        cfg = load_config(config_path)
        if seed is not None:
            cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, seed=seed))
        d = cfg.catalog.get(dish)
        robot = cfg.robot(robot_name) if robot_name else choose_robot(d, cfg.robots, tilt)
        from rig.robots.select import fits

        why = fits(d, robot.kind)
        if why:
            raise click.UsageError(f"robot {robot.name} cannot carry {d.name}: {why}")
        if tilt and not robot.has_tilt:
            raise click.UsageError(
                f"robot {robot.name} has no tilt platform (set has_tilt in the config)"
            )
        use_tilt = robot.has_tilt if tilt is None else tilt
        check_geometry(cfg, d, robot, use_tilt)
    except (ConfigError, NoRobotForDish) as e:
        raise click.ClickException(str(e)) from None
    if frames is None and seconds is None:
        if until_coverage is None:
            frames = 600
        else:
            seconds = COVERAGE_CAP_S
            click.echo(
                f"--until-coverage without --seconds or --frames: capped at {seconds:g} s "
                "of rig time",
                err=True,
            )
    outp = Path(out)
    if outp.exists() and not force:
        raise click.ClickException(f"{out} exists; pass --force to overwrite it")
    try:
        check_output_file(outp)  # before anything moves, not after the robot drove
    except OutputDirError as e:
        raise click.ClickException(str(e)) from None
    for warning in timing_warnings(cfg):
        click.echo(f"warning: {warning}", err=True)

    from rig.cli.safety import SignalStop

    viewer = _start_live(live_host, live_port, cfg.lights.every_n_frames) if live else None

    with SignalStop() as sig:
        guardian = _start_guardian(cfg, robot, outp) if not sim else None
        try:
            rig = (
                open_sim_rig(cfg, d, robot, use_tilt)
                if sim
                else open_real_rig(cfg, robot, use_tilt)
            )
        except KeyboardInterrupt:
            _end_guardian(guardian, [])
            _close_live(viewer)
            _say(f"stopped by {sig.name or 'Ctrl-C'} while opening the rig; nothing recorded")
            sys.exit(sig.exit_status or 130)
        except ConfigError as e:
            _end_guardian(guardian, [])
            _close_live(viewer)
            raise click.ClickException(str(e)) from None
        except Exception as e:
            _end_guardian(guardian, [])
            _close_live(viewer)
            raise click.ClickException(f"opening the rig failed: {e}") from None
        sig.deferred = True  # from here a signal only asks the loop to stop
        reported = reported_timing(rig.camera)  # what a real camera says it does
        for warning in timing_warnings(cfg, **reported) if reported else []:
            _say(f"warning: {warning}")
        _run(
            rig,
            cfg,
            d,
            robot,
            outp,
            frames,
            seconds,
            sim,
            sig,
            guardian,
            viewer,
            t_start,
            until_coverage,
        )


def _run(
    rig: Any,
    cfg: Any,
    d: Any,
    robot: Any,
    outp: Path,
    frames: int | None,
    seconds: float | None,
    sim: bool,
    sig: Any,
    guardian: Any,
    viewer: Any,
    t_start: float,
    until_coverage: float | None,
) -> None:
    from rig.sweep import SweepFailed, run_sweep

    out = str(outp)
    _say(
        f"sweeping {d.name} on {robot.name} ({robot.kind}{', tilting' if rig.tilt else ''})"
        f"{' in simulation' if sim else ''} → {out}"
        + (f" (guardian pid {guardian.pid})" if guardian is not None else "")
    )
    bar = _ProgressLine(frames, seconds, until_coverage)
    failure: str | None = None
    short = False  # stopped at the cap short of --until-coverage
    res = None
    try:
        res = run_sweep(
            rig,
            cfg,
            d,
            robot,
            outp,
            frames=frames,
            seconds=seconds,
            sim=sim,
            progress=bar,
            stop=sig.event,
            stop_reason=lambda: f"signal {sig.name}",
            live=viewer,
            until_coverage=until_coverage,
        )
    except SweepFailed as e:
        failure, res = str(e), e.result
    except Exception as e:
        failure = str(e)
    finally:
        problems = rig.close()
        if res is not None:  # the sweep's safe stop, then the close's: each once
            problems = list(dict.fromkeys(res.safe_stop_problems + problems))
        rescued = _end_guardian(guardian, problems)
        _close_live(viewer)
    bar.done()
    if res is not None:
        p = res.progress
        _say(
            f"{f'stopped by {sig.name}: ' if sig.signum is not None else ''}"
            f"recorded {p.frames} frames "
            f"({p.by_light['white']} white, {p.by_light['uv']} uv, {p.by_light['mixed']} mixed, "
            f"{p.by_light['dark']} dark), {p.pairs} pairs ({p.unique} unique) "
            f"in {p.t_elapsed:.1f} s of rig time, {p.dropped} frames dropped by the camera",
            err=False,
        )
        short = _coverage_lines(res, until_coverage)
        for warning in res.light_warnings:
            _say(f"warning: lights: {warning}")
    for prob in problems:
        _say(f"error: safe stop step failed or unconfirmed: {prob}")
    if failure is not None:
        _say(f"error: sweep failed: {failure}")
    if viewer is not None:
        _say(viewer.stats.line())
    if problems and rescued:
        _say("the guardian then stopped the rig: every step confirmed by it")
    elif problems:
        _say("THE RIG MAY NOT BE SAFE: check the steps above by hand")
    elif failure is not None or sig.signum is not None:
        _say("the rig was stopped: every safe-stop step confirmed")
    _say(f"session: {out}", err=False)
    _say(f"wall time: {time.monotonic() - t_start:.1f} s", err=False)
    if sig.signum is not None:
        sys.exit(sig.exit_status)
    if failure is not None or problems:
        sys.exit(1)
    if short:
        sys.exit(EXIT_COVERAGE_SHORT)


def _say(text: str, err: bool = True) -> None:
    """Print unless the terminal is gone (SIGHUP): the stop must not fail on it."""
    with contextlib.suppress(OSError, ValueError, RuntimeError):
        click.echo(text, err=err)


def _start_guardian(cfg: Any, robot: Any, out: Path) -> Any:
    """The guardian of a real sweep, armed before anything can move."""
    from rig.guardian import Guardian, GuardianError, LightsSpec, RobotSpec, log_path_for
    from rig.guardian.spec import spec_for_rig

    log = log_path_for(out)
    log.unlink(missing_ok=True)  # a stale one would be imported into this session
    spec = spec_for_rig(
        [RobotSpec(robot.name, robot.kind, robot.url)],
        cfg.guide.url,
        LightsSpec(cfg.lights.url, cfg.lights.white_port, cfg.lights.uv_port),
        log,
        label=f"rig sweep → {out}",
        give_up_s=cfg.sweep.reconnect_s,
    )
    try:
        return Guardian.start(spec)
    except GuardianError as e:
        raise click.ClickException(f"{e}; refusing to move the rig without it") from None


def _end_guardian(guardian: Any, problems: list[str]) -> bool:
    """Disarm after a confirmed stop; otherwise let the guardian try once more.
    True when the guardian then confirmed every step itself."""
    if guardian is None:
        return False
    if not problems:
        guardian.disarm()
        return False
    code = guardian.release()
    if code != 0:
        problems.append(f"the guardian's own attempt failed too (exit {code})")
    return code == 0
