"""Annotation benchmark: pairs/s end to end at 1280x720 and every issue-5 item-9 figure,
then the grasp error with each noise source alone.

    .venv/bin/python benchmarks/bench_annotate.py            # ~3 minutes on 2 cores
    .venv/bin/python benchmarks/bench_annotate.py --quick    # smaller sessions
    .venv/bin/python benchmarks/bench_annotate.py --speed --frames 900   # pairs/s only
    .venv/bin/python benchmarks/bench_annotate.py --speed --session s.mcap   # an existing session
    .venv/bin/python benchmarks/bench_annotate.py --scale ""  # without the long sessions

Records simulated sessions with `rig sweep --sim` from temporary variants of
examples/sim.toml, annotates them with `rig annotate`'s pipeline, and prints the
figures. Nothing here is a test: figures depend on the machine.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from decode_limits import decode_limits, describe  # noqa: E402

from rig.annotate.dedup import DedupConfig  # noqa: E402
from rig.annotate.pipeline import Options, annotate  # noqa: E402
from tests.simrig import sim_config  # noqa: E402

RIG = Path(sys.executable).parent / "rig"


def config(
    dest: Path,
    width: int,
    height: int,
    sim: dict[str, Any],
    camera: dict[str, Any] | None = None,
    guide: dict[str, Any] | None = None,
) -> Path:
    return sim_config(
        dest, width, height, {"sim": sim, "camera": camera or {}, "guide": guide or {}}
    )


def sweep(cfg: Path, dish: str, frames: int, out: Path) -> tuple[Path, float]:
    t = time.perf_counter()
    p = subprocess.run(
        [
            str(RIG),
            "sweep",
            "--sim",
            "--config",
            str(cfg),
            "--dish",
            dish,
            "--frames",
            str(frames),
            "--out",
            str(out),
            "--force",
        ],
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        raise SystemExit(f"sweep failed: {p.stderr}")
    return out, time.perf_counter() - t


def run(session: Path, out: Path, **kw: Any) -> dict[str, Any]:
    if out.exists():
        shutil.rmtree(out)
    return annotate([session], Options(out=out, **kw))


def _cpu() -> tuple[float, float]:
    """CPU seconds so far of this process and of its finished children (the pool's
    workers, reaped when each run shuts its pool)."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def fmt(stats: dict[str, Any], key: str = "median") -> str:
    return f"{stats[key]:.3f}" if stats.get("n") else "  -  "


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=1200, help="frames of the main 1280x720 session")
    ap.add_argument(
        "--noise-frames", type=int, default=400, help="frames of each single-noise session"
    )
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--dish", default="soup-bowl", help="nine markers: every figure applies")
    ap.add_argument("--quick", action="store_true", help="600 + 200 frames")
    ap.add_argument(
        "--speed",
        action="store_true",
        help="the main session only, 2 processes: pairs/s, decode limits, accuracy",
    )
    ap.add_argument(
        "--session",
        type=Path,
        default=None,
        help="with --speed: annotate this session instead of recording one (e.g. the README's)",
    )
    ap.add_argument("--keep", type=Path, default=None, help="keep sessions and datasets here")
    ap.add_argument("--json", type=Path, default=None, help="also write all figures as JSON")
    ap.add_argument(
        "--scale",
        default="900,3600,9000",
        help="frames of the three long-session sizes (the main session repeated; "
        "bench_annotate_scale.py); empty to skip",
    )
    a = ap.parse_args()
    if a.quick:
        a.frames, a.noise_frames = 600, 200
        a.scale = a.scale and "300,900,2700"
    work = a.keep or Path(tempfile.mkdtemp(prefix="bench_annotate_"))
    work.mkdir(parents=True, exist_ok=True)
    W, H = a.width, a.height
    figures: dict[str, Any] = {"width": W, "height": H, "dish": a.dish}

    # 1. the main session: every nuisance of the default rig on, ink hidden in some blocks
    cfg = config(
        work / "main",
        W,
        H,
        {"noise_sigma": 2.0, "motion_blur": True, "hide_ink_fraction": 0.2, "seed": 7},
    )
    if a.speed and a.session is not None:
        session = a.session
        print(f"session {session}")
    else:
        session, t_sweep = sweep(cfg, a.dish, a.frames, work / "main" / "session.mcap")
        print(
            f"recorded {a.frames} frames at {W}x{H} in {t_sweep:.1f} s "
            f"({a.frames / t_sweep:.0f} frames/s)"
        )
    import os

    print(
        f"load average before annotating: {os.getloadavg()[0]:.2f} (other work on the machine "
        "skews pairs/s)"
    )
    speed: dict[str, Any] = {}
    runs = []
    kinds = [("process", 2, 3)] + ([] if a.speed else [("thread", 2, 1), ("inline", 0, 1)])
    for executor, workers, repeat in kinds:
        for _ in range(repeat):
            c0 = _cpu()
            s = run(
                session,
                work / "main" / f"ds_{executor}",
                workers=workers,
                executor=executor,
                coco=True,
            )
            main_s, kids_s = (b - a for a, b in zip(c0, _cpu(), strict=True))
            t = s["timing"]
            if executor == "process":
                runs.append(t["pairs_per_s"])
            speed.setdefault(executor, []).append(t)
            n = max(1, int(s["pairs_seen"]))
            # CPU/wall near the core count: the run is CPU-bound, its CPU per pair sets it
            print(
                f"  annotate, {workers} {executor} workers: {t['seconds']:.2f} s, "
                f"{t['pairs_per_s']:.1f} pairs/s, {t['frames_per_s']:.1f} frames/s; CPU ms "
                f"per pair: main process {1e3 * main_s / n:.2f}, workers {1e3 * kids_s / n:.2f}; "
                f"CPU/wall {(main_s + kids_s) / max(t['seconds'], 1e-9):.2f}"
            )
    # the decode limits in the same run, so that the ratio holds on a noisy machine
    limits = decode_limits(session, a.frames)
    figures["decode_limits_pairs_per_s"] = limits
    print("decode limits, pairs/s (size x processes): " + describe(limits))
    med = sorted(runs)[1]
    print(
        f"  annotate (2 processes, median) = {med / limits['full x2']:.2f} x the full-size "
        f"decode limit, {med / limits['1/2 x2']:.2f} x the 1/2, {med / limits['1/4 x2']:.2f} x "
        f"the 1/4 (load average now {os.getloadavg()[0]:.2f})"
    )
    s = json.loads((work / "main" / "ds_process" / "summary.json").read_text())
    figures["speed"] = speed
    figures["main"] = {
        k: s[k]
        for k in ("pairs_seen", "pairs_kept", "dropped_by_reason", "frames_by_label", "accuracy")
    }
    acc = s["accuracy"]
    g, b, k, h, d = (
        acc["grasp_error_px"],
        acc["box_iou"],
        acc["keypoints"],
        acc["hidden_ink"],
        acc["dedup_vs_truth"],
    )
    print(
        f"\nend to end, 2 processes: best {max(runs):.1f} pairs/s, median {sorted(runs)[1]:.1f} "
        f"of 3 runs (target >= 400)"
    )
    print(f"pairs seen {s['pairs_seen']}, kept {s['pairs_kept']}, dropped {s['dropped_by_reason']}")
    print(
        f"grasp error vs truth: median {g['median']:.3f} px (<= 0.5), p99 {g['p99']:.3f} px "
        "(<= 2), "
        f"max {g['max']:.3f} px, n={g['n']}"
    )
    print(
        "  without motion compensation: median "
        f"{acc['grasp_error_px_without_motion_compensation']['median']:.3f} px; "
        f"UV frame vs its own truth: median {acc['grasp_error_px_uv_frame']['median']:.3f} px"
    )
    print(
        f"tight box IoU: median {b['median']:.4f} (>= 0.9), p10 n/a, min {b['min']:.3f}; "
        f"square boxes: median {acc['square_box_iou']['median']:.4f}"
    )
    print(
        f"keypoint order: {k['order_accuracy']} of labelled visible keypoints have the right "
        f"index (>= 0.99); {k['within_tolerance']} also within 3 px; recall {k['recall']} "
        f"({k['correct']}/{k['visible']}, off {k['wrong']}, missed {k['missed']})"
    )
    print(
        f"hidden ink: {h['markers_found_on_those']} markers on "
        f"{h['frames_with_all_ink_hidden']} fully hidden UV frames, "
        f"{h['hidden_keypoints_labelled']} of {h['hidden_keypoints_checked']} hidden keypoints "
        "labelled"
    )
    print(
        "dedup (moving camera and tilt): kept "
        f"{d['of_those_kept']}/{d['moved_more_than_threshold']} that moved "
        f"> {d['threshold_px']} px; dropped {d['dropped_fraction_of_not_moved']} of the others "
        f"({d['dropped_fraction_of_not_moved_excluding_state_keeps']} excluding keeps for "
        "height/tilt changes)"
    )

    if a.speed:
        if a.keep is None:
            shutil.rmtree(work, ignore_errors=True)
        return

    # 2. dedup on motion alone: camera height fixed, no tilt (E-puck dish)
    cfg = config(
        work / "dedup",
        W,
        H,
        {"noise_sigma": 2.0, "seed": 8},
        guide={"sweep_min_mm": 150, "sweep_max_mm": 150},
    )
    ses, _ = sweep(cfg, "sauce-dish", a.noise_frames * 2, work / "dedup" / "session.mcap")
    sd = run(ses, work / "dedup" / "ds", workers=2, dedup=DedupConfig(px=8.0))
    dd = sd["accuracy"]["dedup_vs_truth"]
    figures["dedup_fixed_height"] = dd
    print(
        "dedup (fixed height, no tilt, 8 px): kept "
        f"{dd['of_those_kept']}/{dd['moved_more_than_threshold']} that moved "
        f"(every one: {dd['kept_fraction_of_moved'] == 1.0}); dropped "
        f"{dd['of_those_dropped']}/{dd['not_moved']} "
        f"= {dd['dropped_fraction_of_not_moved']} of the others (>= 0.95)"
    )

    # 3. each noise source alone (everything else off)
    clean = {"noise_sigma": 0.0, "fog": 0.0, "glare_spots": 0, "motion_blur": False, "seed": 9}
    variants = [
        ("clean", {}, {}),
        ("sensor noise 4", {"noise_sigma": 4.0}, {}),
        ("fog 0.6", {"fog": 0.6}, {}),
        ("glare 4 spots", {"glare_spots": 4}, {}),
        ("motion blur", {"motion_blur": True}, {}),
        ("JPEG q60", {}, {"jpeg_quality": 60}),
        ("background black", {"background": "black"}, {}),
        ("background rack", {"background": "rack"}, {}),
    ]
    print(f"\neach noise source alone ({a.noise_frames} frames, {a.dish}, {W}x{H}):")
    print(
        f"{'variant':18s} {'grasp med':>9s} {'p99':>7s} {'max':>7s} {'box IoU':>8s} "
        f"{'kp order':>8s} {'<=3px':>7s} {'recall':>7s} {'kept':>5s}"
    )
    figures["noise"] = {}
    for name, sim, cam in variants:
        cfg = config(work / "noise" / name.replace(" ", "_"), W, H, {**clean, **sim}, camera=cam)
        ses, _ = sweep(cfg, a.dish, a.noise_frames, cfg.parent / "session.mcap")
        sn = run(ses, cfg.parent / "ds", workers=2)
        an = sn["accuracy"]
        figures["noise"][name] = {k: an[k] for k in ("grasp_error_px", "box_iou", "keypoints")}
        print(
            f"{name:18s} {fmt(an['grasp_error_px']):>9s} {fmt(an['grasp_error_px'], 'p99'):>7s} "
            f"{fmt(an['grasp_error_px'], 'max'):>7s} {fmt(an['box_iou']):>8s} "
            f"{an['keypoints']['order_accuracy']!s:>8s} "
            f"{an['keypoints']['within_tolerance']!s:>7s} "
            f"{an['keypoints']['recall']!s:>7s} "
            f"{sn['pairs_kept']:>5d}"
        )
    # 4. long sessions: the main session repeated to three sizes, time and peak memory
    if a.scale:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_annotate_scale import sizes_table

        sizes = [int(x) for x in a.scale.split(",")]
        print(f"\nlong sessions (the main session repeated to {a.scale} frames, 2 workers):")
        rows, _ = sizes_table(session, sizes, work / "scale", 2)
        figures["scale"] = rows
    if a.json:
        a.json.write_text(json.dumps(figures, indent=2))
    if a.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"\nsessions and datasets kept in {work}")


if __name__ == "__main__":
    main()
