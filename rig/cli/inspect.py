"""`rig inspect SESSION`: what a session holds, without annotating it."""

from __future__ import annotations

import base64
import json
import math
import tomllib
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import click
import numpy as np


def inspect_session(path: Path, images: bool = False, cell_mm: float = 40.0) -> dict[str, Any]:
    from rig.annotate.pairing import FrameRef, LightChecker, LightModel, Pair, Pairer, label_light
    from rig.annotate.source import AnnotateError, camera_from_metadata
    from rig.annotate.tasks import frame_features
    from rig.session import SessionError, channels
    from rig.session.frames import TruncatedSessionWarning, read

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TruncatedSessionWarning)  # reported in the result
            tables = read(path, images=images)  # the same tables a notebook gets
    except SessionError as e:
        raise AnnotateError(str(e)) from None
    meta = tables.metadata
    cam = camera_from_metadata(meta)
    period = 1.0 / (cam.fps if cam else 30.0)
    by_label: Counter[str] = Counter()
    sources: Counter[str] = Counter()
    by_image: Counter[str] = Counter()
    disagree: Counter[str] = Counter()
    pairer = Pairer(period)
    pairs = 0
    t0 = t1 = None
    frames = 0
    checker = LightChecker(LightModel())
    positions: list[tuple[float, float]] = []
    fdf = tables.frames[tables.frames["image_bytes"].notna()]  # frames whose image was recorded
    robot = tables.robot.dropna(subset=["x_mm", "y_mm"])
    if len(robot):  # the robot's odometry pose at each frame's time
        ti, ft = robot.index.to_numpy(), fdf.index.to_numpy()
        xs = np.interp(ft, ti, robot["x_mm"].to_numpy())
        ys = np.interp(ft, ti, robot["y_mm"].to_numpy())
        positions = [(float(x), float(y)) for x, y in zip(xs, ys, strict=True)]
    for t, fr in zip(fdf.index, fdf.to_dict("records"), strict=True):
        frames += 1
        t0 = t if t0 is None else t0
        t1 = t
        lab, _ = label_light(fr)
        by_label[lab if lab != "unknown" else "unlabelled"] += 1
        if isinstance(fr.get("light"), str):  # the frame has its /camera/frame record
            sources[str(fr.get("light_source") or "")] += 1
        light = lab
        jpeg = fr.get("jpeg")
        if images and isinstance(jpeg, bytes):
            feats, _ = frame_features(base64.b64encode(jpeg), cam.width if cam else 1280)
            if feats is not None:
                v = checker.check_any(feats)
                by_image[v.light] += 1
                if lab != "unknown" and v.light != lab:
                    disagree[f"{lab} -> {v.light}"] += 1
                light = v.light if (lab == "unknown" or v.light == "mixed") else lab
        ref = FrameRef(int(fr["seq"]), t, light)
        pairs += sum(1 for o in pairer.push(ref) if isinstance(o, Pair))
    for _ in pairer.finish():
        pass
    # coverage of the arena by the robot, in cells of cell_mm
    arena = None
    toml = meta.get(channels.META_CONFIG, {}).get("toml")
    if toml:
        try:
            a = tomllib.loads(toml).get("arena", {})
            arena = (float(a.get("width_mm", 500)), float(a.get("depth_mm", 320)))
        except (tomllib.TOMLDecodeError, ValueError, TypeError):
            arena = None
    coverage = None
    if positions:
        if arena is None:
            xs, ys = [p[0] for p in positions], [p[1] for p in positions]
            arena = (max(xs) - min(xs) + cell_mm, max(ys) - min(ys) + cell_mm)
        nx, ny = max(1, math.ceil(arena[0] / cell_mm)), max(1, math.ceil(arena[1] / cell_mm))
        cells = {
            (
                min(nx - 1, max(0, int((x + arena[0] / 2) // cell_mm))),
                min(ny - 1, max(0, int((y + arena[1] / 2) // cell_mm))),
            )
            for x, y in positions
        }
        coverage = len(cells) / (nx * ny)
    dish = meta.get(channels.META_DISH, {})
    session = meta.get(channels.META_SESSION, {})
    _ = AnnotateError
    return {
        "path": str(path),
        "size_mb": round(path.stat().st_size / 1e6, 3),
        "sim": session.get("sim") == "true",
        "dish": dish.get("name"),
        "keypoints": dish.get("keypoints"),
        "camera": {"width": cam.width, "height": cam.height, "fps": cam.fps} if cam else None,
        "frames": frames,
        "duration_s": round((t1 - t0), 3) if t0 is not None and t1 is not None else 0.0,
        "frames_by_label": dict(by_label),
        "label_sources": dict(sources),
        "frames_by_image_check": dict(by_image) if images else None,
        "label_vs_image": dict(disagree) if images else None,
        "pairs": pairs,
        "robot_coverage": round(coverage, 4) if coverage is not None else None,
        "coverage_cell_mm": cell_mm,
        "truncated": tables.truncated,
        "complete": not (tables.truncated or tables.damaged or tables.orphan_messages),
        "problem": tables.problem,
        "damaged": [
            {"offset": d.offset, "length": d.length, "what": d.what, "detail": d.detail}
            for d in tables.damaged
        ],
        "orphan_messages": tables.orphan_messages,
        "metadata": sorted(meta),
    }


@click.command("inspect")
@click.argument("session", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--images", is_flag=True, help="Also check every frame's light from its image (slower)."
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def inspect(session: Path, images: bool, as_json: bool) -> None:
    """Frame counts by light, pairs, coverage and truncation of a session.

    \b
    Example:
      rig inspect s.mcap --images
    """
    from rig.annotate.source import AnnotateError
    from rig.session.reader import SessionError

    if not session.exists():
        raise click.ClickException(f"{session}: no such file")
    try:
        r = inspect_session(session, images)
    except (AnnotateError, SessionError) as e:
        raise click.ClickException(str(e)) from None
    except OSError as e:
        raise click.ClickException(f"{session}: {e.strerror or e}") from None
    if as_json:
        click.echo(json.dumps(r, indent=2))
        return
    click.echo(f"session: {r['path']} ({r['size_mb']} MB){'  simulated' if r['sim'] else ''}")
    if r["dish"]:
        click.echo(f"dish: {r['dish']} ({r['keypoints']} layout)")
    if r["camera"]:
        c = r["camera"]
        click.echo(f"camera: {c['width']}x{c['height']} at {c['fps']} fps")
    click.echo(f"frames: {r['frames']} over {r['duration_s']} s")
    click.echo(
        "by label: " + ", ".join(f"{k} {v}" for k, v in sorted(r["frames_by_label"].items()))
    )
    if r["label_sources"]:
        click.echo(
            "label sources: "
            + ", ".join(f"{k or '(none)'} {v}" for k, v in r["label_sources"].items())
        )
    if images:
        click.echo(
            "by image: "
            + ", ".join(f"{k} {v}" for k, v in sorted(r["frames_by_image_check"].items()))
        )
        if r["label_vs_image"]:
            click.echo(
                "label vs image: " + ", ".join(f"{k} {v}" for k, v in r["label_vs_image"].items())
            )
    click.echo(f"pairs (UV + adjacent white): {r['pairs']}")
    if r["robot_coverage"] is not None:
        click.echo(
            f"coverage: {100 * r['robot_coverage']:.1f}% of the arena in "
            f"{r['coverage_cell_mm']:.0f} mm cells"
        )
    for d in r["damaged"]:
        click.echo(
            f"damaged: {d['what']} at offset {d['offset']} ({d['length']} bytes): {d['detail']}; "
            "skipped, every other chunk read"
        )
    if r["orphan_messages"]:
        click.echo(
            f"damaged: {r['orphan_messages']} messages skipped, their channel was in a "
            "damaged chunk"
        )
    if r["truncated"]:
        cut = r["problem"].rsplit("; ", 1)[-1]
        click.echo(f"truncated: yes ({cut}); everything before the cut is readable")
    else:
        click.echo("truncated: no")
    if r["damaged"] or r["orphan_messages"]:
        click.echo("complete: no (rig recover copies what survives into a whole file)")
