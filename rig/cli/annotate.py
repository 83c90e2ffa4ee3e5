"""`rig annotate`: parse, call rig.annotate.pipeline into a staged folder, print the summary.

The dataset is built beside --out and swapped in only when the run succeeds
(rig.outdir), so a failing run never costs the previous dataset."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import click


def _progress_printer(total: int | None) -> Any:
    state = {"last": 0.0}

    def show(p: dict[str, Any]) -> None:
        import time

        now = time.monotonic()
        if not p.get("done") and now - state["last"] < 0.2:
            return
        state["last"] = now
        frames = p["frames"]
        if total:
            frac = min(1.0, frames / total)
            bar = "#" * int(frac * 30)
            head = f"[{bar:<30}] {100 * frac:3.0f}% frames {frames}/{total}"
        else:
            head = f"frames {frames}"
        click.echo(
            f"\r{p['session']}: {head}  pairs {p['pairs']}  kept {p['kept']}   ",
            nl=bool(p.get("done")),
            err=True,
        )

    return show


def _summary_lines(s: dict[str, Any]) -> list[str]:
    lines = [
        f"dataset: {s['dataset']} ({s['task']})",
        f"frames: {s['frames']}  by label {s['frames_by_label']}",
        f"pairs: seen {s['pairs_seen']}, kept {s['pairs_kept']}, dropped {s['pairs_dropped']}",
    ]
    for reason, n in sorted(s["dropped_by_reason"].items(), key=lambda x: -x[1]):
        lines.append(f"  dropped {n:6d}  {reason}")
    for reason, n in sorted(s["frames_unpaired_by_reason"].items(), key=lambda x: -x[1]):
        lines.append(f"  unpaired frames {n:6d}  {reason}")
    if s.get("frames_dropped_by_camera"):
        seqs = [q for ses in s["sessions"] for q in ses["dropped_before_seqs"]]
        shown = ", ".join(str(q) for q in seqs[:8]) + (", …" if len(seqs) > 8 else "")
        lines.append(
            f"dropped by the camera: {s['frames_dropped_by_camera']} frames (before seq "
            f"{shown}); no pair spans a drop"
        )
    motion: dict[str, int] = {}
    for ses in s["sessions"]:
        for k, n in ses["labels_motion_compensation"].items():
            motion[k] = motion.get(k, 0) + n
    if motion:
        lines.append(f"motion compensation: {motion}")
    lines.append(f"splits: {s['splits']}")
    cov = s["coverage"]
    if "bins" in cov:
        from rig.coverage import percent

        lines.append(
            f"dataset coverage {percent(cov['dataset_coverage'])} ({cov['bins_full']}/"
            f"{cov['bins']} bins with >= {cov['k']} kept pairs)  view coverage "
            f"{percent(cov['view_coverage'])}  height×tilt coverage "
            f"{percent(cov['height_tilt_coverage'])}"
        )
        if cov.get("missing") and cov["dataset_coverage"] < 1:
            lines.append("  still missing: " + "; ".join(cov["missing"]))
        if cov.get("note"):
            lines.append(f"  coverage: {cov['note']}")
    t = s["timing"]
    lines.append(
        f"time: {t['seconds']} s, {t['pairs_per_s']} pairs/s ({t['workers']} {t['executor']} "
        "workers)"
    )
    acc = s.get("accuracy")
    if acc:
        g = acc["grasp_error_px"]
        if g.get("n"):
            lines.append(
                f"vs truth: grasp error median {g['median']} px, p99 {g['p99']} px, max "
                f"{g['max']} px (n={g['n']})"
            )
        b = acc["box_iou"]
        if b.get("n"):
            lines.append(
                f"vs truth: tight box IoU p1 {b['p1']}, median {b['median']}, "
                f"{b['below_0_9']} of {b['n']} below 0.9"
            )
        kpa = acc["keypoints"]
        if kpa["visible"]:
            lines.append(
                f"vs truth: keypoint order accuracy {kpa['order_accuracy']}, within 3 px "
                f"{kpa['within_tolerance']}, recall {kpa['recall']}"
            )
        hi = acc["hidden_ink"]
        if hi["frames_with_all_ink_hidden"]:  # a session without hidden ink has no test
            lines.append(
                f"vs truth: markers found on {hi['markers_found_on_those']} of "
                f"{hi['frames_with_all_ink_hidden']} UV frames with all ink hidden"
            )
    for w in s.get("warnings", []):
        lines.append(f"warning: {w}")
    for ses in s["sessions"]:
        for w in ses["warnings"]:
            lines.append(f"warning: {ses['name']}: {w}")
    lines.append(f"summary: {Path(s['dataset']) / 'summary.json'}")
    return lines


@click.command("annotate")
@click.argument(
    "sessions", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path)
)
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Dataset folder. Built beside it and swapped in only when the run succeeds: a "
    "failing run leaves the previous dataset as it was.",
)
@click.option(
    "--box",
    type=click.Choice(["auto", "tight", "square"]),
    default="auto",
    show_default=True,
    help="tight: the dish's outline in the white frame; square: catalog box_mm at the camera "
    "height; auto: tight when it can be found.",
)
@click.option(
    "--pose/--detect",
    "pose",
    default=None,
    help="YOLO-pose (9 keypoints) or detect. Default: pose for dishes with nine markers.",
)
@click.option(
    "--split", "split", default="0.8,0.1,0.1", show_default=True, help="train,val[,test] fractions."
)
@click.option(
    "--split-by",
    type=click.Choice(["time", "cell"]),
    default="time",
    show_default=True,
    help="Keep near-identical pairs together by blocks of time or by platform cells.",
)
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the split and the report's samples.",
)
@click.option(
    "--calibrate",
    is_flag=True,
    help="Refine the ink colour and the light thresholds from the session's first frames.",
)
@click.option(
    "--dedup-px",
    type=float,
    default=8.0,
    show_default=True,
    help="Keep a pair when a marker moved this far since the last kept pair.",
)
@click.option(
    "--dedup-mm",
    type=float,
    default=None,
    help="The same threshold in mm on the platform (overrides --dedup-px).",
)
@click.option(
    "--dedup-height-mm",
    type=float,
    default=10.0,
    show_default=True,
    help="Keep when the camera height changed this much.",
)
@click.option(
    "--dedup-tilt-deg",
    type=float,
    default=2.0,
    show_default=True,
    help="Keep when the tilt changed this much.",
)
@click.option(
    "--dedup-margin-px",
    type=float,
    default=0.5,
    show_default=True,
    help="Also keep pairs that moved up to this much less than the threshold (measurement error).",
)
@click.option("--no-dedup", is_flag=True, help="Keep every labelled pair.")
@click.option(
    "--workers",
    type=int,
    default=2,
    show_default=True,
    help="Parallel workers (0: in this process).",
)
@click.option(
    "--executor",
    type=click.Choice(["process", "thread", "dask"]),
    default="process",
    show_default=True,
    help="Where the per-pair work runs: worker processes or threads here, or a Dask "
    "distributed cluster (--scheduler; the [dask] extra). A cluster's workers read the "
    "images from the session files themselves: the sessions must be at the same path on "
    "every worker (a shared filesystem).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="The Dask scheduler, with --executor dask: tcp://HOST:8786.",
)
@click.option(
    "--coco", is_flag=True, help="Also write COCO keypoints JSON (annotations/{split}.json)."
)
@click.option(
    "--light",
    "light",
    type=click.Choice(["both", "image"]),
    default="both",
    show_default=True,
    help="both: trust a frame's light label and check its image; image: ignore the labels.",
)
@click.option(
    "--catalog",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="Dish catalog, with --dish, for sessions without rig.dish metadata.",
)
@click.option("--dish", default=None, help="Dish name in --catalog.")
@click.option(
    "--keep-uncompensated",
    is_flag=True,
    help="Keep labels whose markers could not be carried to the white frame's time "
    "(no UV frame, white-frame outline or odometry nearby); they are marked "
    "interp=uncompensated in manifest.csv.",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def annotate(
    sessions: tuple[Path, ...],
    out: Path,
    box: str,
    pose: bool | None,
    split: str,
    split_by: str,
    seed: int,
    calibrate: bool,
    dedup_px: float,
    dedup_mm: float | None,
    dedup_height_mm: float,
    dedup_tilt_deg: float,
    dedup_margin_px: float,
    no_dedup: bool,
    workers: int,
    executor: str,
    scheduler: str | None,
    coco: bool,
    light: str,
    catalog: Path | None,
    dish: str | None,
    keep_uncompensated: bool,
    quiet: bool,
) -> None:
    """Turn sessions into a YOLO dataset: pair UV and white frames, find the ink
    markers, label grasp points, boxes and keypoints, drop duplicates, split, export.

    \b
    Example:
      rig annotate s.mcap --out datasets/sauce
      rig annotate a.mcap b.mcap --out datasets/bowls --pose --coco --split 0.8,0.1,0.1
    """
    t_start = time.monotonic()
    from rig.annotate.dedup import DedupConfig
    from rig.annotate.pipeline import Options
    from rig.annotate.source import frame_count
    from rig.annotate.split import parse_ratios

    try:
        ratios = parse_ratios(split)
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="--split") from None
    if (catalog is None) != (dish is None):
        raise click.UsageError("--catalog and --dish go together")
    if (executor == "dask") != (scheduler is not None):
        raise click.UsageError("--executor dask and --scheduler ADDRESS go together")
    for p in sessions:
        if not p.exists():
            raise click.BadParameter(f"{p}: no such file", param_hint="SESSION")
    opts = Options(
        out=out,
        box=box,
        pose=pose,
        split=ratios,
        split_by=split_by,
        seed=seed,
        calibrate=calibrate,
        dedup=DedupConfig(
            px=dedup_px,
            margin_px=dedup_margin_px,
            mm=dedup_mm,
            height_mm=dedup_height_mm,
            tilt_deg=dedup_tilt_deg,
            enabled=not no_dedup,
        ),
        workers=workers,
        executor=executor if workers > 0 or executor == "dask" else "inline",
        scheduler=scheduler,
        coco=coco,
        light=light,
        catalog=catalog,
        dish=dish,
        keep_uncompensated=keep_uncompensated,
    )
    progress = None
    if not quiet and (sys.stderr.isatty() or _force_progress()):
        progress = _progress_printer(sum(n for n in map(frame_count, sessions) if n) or None)
    summary, problems, overlays = _annotate_staged(list(sessions), opts, progress)
    lines = _summary_lines(summary)
    for line in lines[:-1] + overlays:
        click.echo(line)
    if problems:  # a failed run leaves no summary.json: the lines above are the details
        raise click.ClickException(problems)
    click.echo(lines[-1])  # where the summary is, then the wall time, close the output
    click.echo(f"wall time: {time.monotonic() - t_start:.1f} s")


def _annotate_staged(
    sessions: list[Path], opts: Any, progress: Any
) -> tuple[dict[str, Any], str, list[str]]:
    """Run the pipeline into a folder beside --out and swap it in only on success, so a
    failing run (bad session, full disk, Ctrl-C, nothing kept) leaves the previous
    dataset as it was. Returns the summary, the problem that makes the run fail, and
    the lines about the overlays. The image indexes the pass gathers for the overlays
    are closed however the run ends (their truth spools are open temporary files)."""
    with contextlib.ExitStack() as closing:
        return _annotate_into(sessions, opts, progress, closing)


def _close_indexes(indexes: dict[str, Any]) -> None:
    for index in indexes.values():
        index.close()


def _annotate_into(
    sessions: list[Path], opts: Any, progress: Any, closing: contextlib.ExitStack
) -> tuple[dict[str, Any], str, list[str]]:
    import dataclasses

    from rig.annotate.export_yolo import MANAGED, MARKER
    from rig.annotate.pipeline import AnnotateError, Annotator
    from rig.annotate.report import write_json
    from rig.outdir import OutputDirError, StagedDir, os_problem
    from rig.session.reader import SessionError

    out: Path = opts.out
    kept = f"; {out} is unchanged" if out.exists() else ""
    images: dict[str, Any] = {}  # what the overlays draw from, gathered by the pass
    try:
        with StagedDir(out, MANAGED, MARKER) as stage:
            annotator = Annotator(
                dataclasses.replace(opts, out=stage.path), progress, index_images=True
            )
            images = annotator.images  # filled as the pass reads each session
            closing.callback(_close_indexes, images)
            summary = annotator.run(sessions)
            summary["dataset"] = str(out)
            summary["removed_from_previous_export"] = stage.replaced
            for ses in summary.get("sessions", []):
                if ses.get("problem") and not ses.get("truncated"):
                    ses["warnings"].append(
                        f"session is damaged ({ses['problem']}); annotated every record of "
                        "every intact chunk"
                    )
            write_json(stage.path / "summary.json", summary)
            problems = _problems(summary, out)
            if not problems:
                stage.commit()
    except (AnnotateError, SessionError) as e:  # a catalog's ConfigError is an AnnotateError
        raise click.ClickException(f"{e}{kept}") from None
    except OutputDirError as e:
        raise click.ClickException(str(e)) from None
    except OSError as e:
        raise click.ClickException(f"writing the dataset: {os_problem(e, out)}{kept}") from None
    if problems and out.exists():
        problems += f"; the previous dataset in {out} is unchanged"
    # A post-pass over the dataset in place, whose failure is only a warning (it names
    # the dataset's own path inside the overlays, so it runs after the swap).
    overlays = [] if problems else _overlays(out, sessions, images)
    return summary, problems, overlays


def _problems(summary: dict[str, Any], out: Path) -> str:
    problems = []
    if summary["pairs_seen"] == 0:
        uvs = summary["frames_by_label"].get("uv", 0) + summary["frames_by_image_check"].get(
            "uv", 0
        )
        problems.append(
            "no UV frames in the session(s)"
            if uvs == 0
            else "no UV frame had an adjacent clean white frame"
        )
    elif summary["pairs_kept"] == 0:
        reasons = summary["dropped_by_reason"]
        if reasons.get("no marker", 0) == summary["pairs_dropped"]:
            problems.append("no markers found in any UV frame (wrong ink colour? try --calibrate)")
        elif reasons.get("uncompensated motion", 0):
            problems.append(
                "no pair was kept; some labels had no way to carry their markers to the white "
                "frame's time (no UV frame, outline or odometry nearby: --keep-uncompensated "
                "keeps them)"
            )
        else:
            problems.append("no pair was kept")
    return "; ".join(problems)


def _overlays(out: Path, sessions: list[Path], indexes: dict[str, Any]) -> list[str]:
    """The post-pass: labels as Foxglove image annotations (rig.annotate.overlays), from
    the dataset and what the annotation's pass gathered of each session's images."""
    from rig.annotate.overlays import write_overlays
    from rig.annotate.tables import DatasetError
    from rig.session import SessionError

    try:
        results = write_overlays(out, list(sessions), indexes=indexes)
    except (DatasetError, SessionError, OSError) as e:
        click.echo(f"warning: no overlays written: {e}", err=True)
        return []
    return [
        f"overlays: {r.path} ({r.pairs} pairs over {r.images} images; open it with "
        f"{r.session}'s session in Foxglove)"
        for r in results
    ]


def _force_progress() -> bool:
    import os

    return os.environ.get("RIG_PROGRESS") == "1"


_ = json
