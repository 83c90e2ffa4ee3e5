"""`rig inspect SESSION`: what a session holds, without annotating it."""

from __future__ import annotations

import base64
import json
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import click
import numpy as np


def _track(df: Any, col: str, t: np.ndarray, default: float) -> np.ndarray:
    """A recorded value at each frame. A sweep records every device's state once per
    frame, beside it: then the n-th state is the one the sweep saw at the n-th frame;
    otherwise the value is interpolated at the frame's time."""
    d = df.dropna(subset=[col]) if col in df else df.iloc[0:0]
    if not len(d):
        return np.full(len(t), default)
    v = d[col].to_numpy(dtype=np.float64)
    if len(v) == len(t):
        return v
    return np.interp(t, d.index.to_numpy(), v)


def _fused(path: Path) -> Any:
    """The pose the sweep steered and counted coverage by (`/robot/fused`), as a
    DataFrame like the robot table's; empty when the session has none."""
    import pandas as pd

    from rig.session import SessionReader, channels

    rows = [x.data for x in SessionReader(path).records([channels.FUSED])]
    return pd.DataFrame(rows, columns=["t", "x_mm", "y_mm", "heading_deg", "fixes"]).set_index("t")


def _first_fixed(fused: Any, frame_t: np.ndarray) -> int:
    """How many frames at the start the sweep left out of its coverage estimate: those
    before the camera's first fix (rig.sweep.tracking.counts_coverage). The sweep
    records one `/robot/fused` per frame, in order; a session where the counts differ
    (frames without images) falls back to the frames before the first fixed pose's time."""
    if not len(fused):
        return 0
    fixed = np.flatnonzero(fused["fixes"].fillna(0).to_numpy() > 0)
    if not fixed.size:
        return len(frame_t)
    if len(fused) == len(frame_t):
        return int(fixed[0])
    return int(np.searchsorted(frame_t, fused.index.to_numpy()[fixed[0]]))


def _coverage(meta: Any, tables: Any, fdf: Any, labels: list[str], cam: Any, path: Path) -> Any:
    """The coverage figures as the sweep estimates them (rig.coverage.SweepEstimate),
    from the recorded robot pose, camera height and tilt at each frame. The pose is the
    fused one the sweep counted with (`/robot/fused`) where it was recorded, else the
    odometry's, so `rig inspect` prints the sweep's own figure."""
    from rig.coverage import PoseSample, SweepEstimate, spec_from_session

    if cam is None or not len(fdf) or not len(tables.robot.dropna(subset=["x_mm"])):
        return None
    spec, note = spec_from_session(meta, cam.width, cam.height)
    t = fdf.index.to_numpy()
    fused = _fused(path)
    poses = fused if len(fused) else tables.robot
    placed = _first_fixed(fused, t)
    xs, ys = _track(poses, "x_mm", t, 0.0), _track(poses, "y_mm", t, 0.0)
    hd = np.radians(_track(poses, "heading_deg", t, 0.0))
    hs = _track(tables.guide, "camera_height_mm", t, spec.height_edges_mm[0])
    tau = _track(tables.tilt, "commanded_tilt_deg", t, 0.0)
    phi = _track(tables.tilt, "commanded_direction_deg", t, 0.0)
    if "measured_tilt_deg" in tables.tilt and tables.tilt["measured_tilt_deg"].notna().any():
        tau = _track(tables.tilt, "measured_tilt_deg", t, 0.0)
        phi = _track(tables.tilt, "measured_direction_deg", t, 0.0)
    dish = meta.get("rig.dish", {})
    ring_mm = float(dish.get("diameter_mm", 0)) / 2 if dish.get("keypoints") == "nine" else 0.0
    est = SweepEstimate(spec, ring_mm)
    for i, lab in enumerate(labels):
        if i >= placed:
            est.frame(lab, PoseSample(xs[i], ys[i], hd[i], hs[i], tau[i], phi[i]))
    out = est.count.figures().as_dict()
    out["unique_pairs"] = est.unique
    out["bins_definition"] = spec.describe()
    if note:
        out["note"] = note
    return out


def inspect_session(path: Path, images: bool = False) -> dict[str, Any]:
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
    frames = dropped = 0
    checker = LightChecker(LightModel())
    labels: list[str] = []
    fdf = tables.frames[tables.frames["image_bytes"].notna()]  # frames whose image was recorded
    for t, fr in zip(fdf.index, fdf.to_dict("records"), strict=True):
        frames += 1
        t0 = t if t0 is None else t0
        t1 = t
        lab, _ = label_light(fr)
        by_label[lab if lab != "unknown" else "unlabelled"] += 1
        if isinstance(fr.get("light"), str):  # the frame has its /camera/frame record
            sources[str(fr.get("light_source") or "")] += 1
            d = fr.get("dropped_before")
            dropped += int(d) if isinstance(d, int | float) and d == d else 0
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
        labels.append(light)
        ref = FrameRef(int(fr["seq"]), t, light)
        pairs += sum(1 for o in pairer.push(ref) if isinstance(o, Pair))
    for _ in pairer.finish():
        pass
    coverage = _coverage(meta, tables, fdf, labels, cam, path)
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
        "dropped_frames": dropped,
        "duration_s": round((t1 - t0), 3) if t0 is not None and t1 is not None else 0.0,
        "frames_by_label": dict(by_label),
        "label_sources": dict(sources),
        "frames_by_image_check": dict(by_image) if images else None,
        "label_vs_image": dict(disagree) if images else None,
        "pairs": pairs,
        "coverage": coverage,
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
    click.echo(f"dropped by the camera (before recorded frames): {r['dropped_frames']}")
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
    cov = r["coverage"]
    if cov is not None:
        from rig.coverage import percent

        click.echo(
            f"estimated from the recorded poses ({cov['unique_pairs']} unique pairs): "
            f"dataset coverage {percent(cov['dataset_coverage'])} ({cov['bins_full']}/"
            f"{cov['bins']} bins with >= {cov['k']} kept pairs)  view coverage "
            f"{percent(cov['view_coverage'])}  height×tilt coverage "
            f"{percent(cov['height_tilt_coverage'])}  path coverage "
            f"{percent(cov['path_coverage'])}"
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
