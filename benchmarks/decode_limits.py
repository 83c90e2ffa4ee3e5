"""This machine's JPEG decode limits for annotation, in pairs/s: what `rig annotate`
could reach if decoding the two images of every pair were all it did.

    .venv/bin/python benchmarks/decode_limits.py SESSION.mcap      # alone
    (bench_annotate.py measures them in the same run as annotation)

Each limit decodes the session's stored payloads (base64, as the workers get them)
with OpenCV, at full size and DCT-scaled (IMREAD_REDUCED_COLOR_2/_4: libjpeg skips
most of the inverse DCT and the colour upsampling), on 1 and on 2 forked processes,
with the payloads already in memory (no session reading). Annotation's own pairs/s
over these is the ratio that holds on a noisy machine.
"""

from __future__ import annotations

import argparse
import base64
import multiprocessing as mp
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig.session import SessionReader, channels  # noqa: E402

FLAGS = {
    "full": (cv2.IMREAD_COLOR, cv2.IMREAD_COLOR),
    "1/2": (cv2.IMREAD_REDUCED_COLOR_2, cv2.IMREAD_REDUCED_COLOR_2),
    "1/4": (cv2.IMREAD_REDUCED_COLOR_4, cv2.IMREAD_REDUCED_COLOR_4),
}

_PAYLOADS: list[bytes] = []  # set in the parent before forking: the workers share it


def payloads(session: Path, max_images: int = 900) -> list[bytes]:
    out: list[bytes] = []
    for rec in SessionReader(session).records([channels.IMAGE], raw_image_data=True):
        out.append(bytes(rec.data["data"]))
        if len(out) >= max_images:
            break
    return out


def _decode_range(args: tuple[int, int, int, int]) -> int:
    lo, hi, f_uv, f_white = args
    cv2.setNumThreads(1)
    n = 0
    for i in range(lo, hi, 2):
        for b, fl in ((_PAYLOADS[i], f_uv), (_PAYLOADS[i + 1], f_white)):
            img = cv2.imdecode(np.frombuffer(base64.b64decode(b), np.uint8), fl)
            n += img is not None
    return n


def _limit(pool: mp.pool.Pool, procs: int, flags: tuple[int, int]) -> float:
    n = len(_PAYLOADS) // 2 * 2
    step = max(2, (n // (8 * procs)) // 2 * 2)  # chunks, so that both processes finish together
    jobs = [(lo, min(n, lo + step), *flags) for lo in range(0, n, step)]
    t = time.perf_counter()
    done = sum(pool.map(_decode_range, jobs, chunksize=1))
    dt = time.perf_counter() - t
    if done != n:
        raise SystemExit(f"only {done} of {n} images decoded")
    return (n / 2) / dt


def decode_limits(session: Path, max_images: int = 900) -> dict[str, float]:
    """pairs/s for each decode size ('full', '1/2', '1/4') on 1 and 2 processes: keys
    like 'full x2'."""
    _PAYLOADS[:] = payloads(session, max_images)
    if len(_PAYLOADS) < 2:
        raise SystemExit(f"{session}: fewer than 2 images")
    out: dict[str, float] = {}
    # a child forked while OpenCV's thread pool runs hangs on its first cv2 call (as in
    # rig.annotate.dispatch): one thread here before forking
    cv2.setNumThreads(1)
    ctx = mp.get_context("fork")
    for procs in (1, 2):
        with ctx.Pool(procs) as pool:
            pool.map(_decode_range, [(0, 2, *FLAGS["full"])] * procs)  # warm: processes up
            for name, flags in FLAGS.items():
                out[f"{name} x{procs}"] = _limit(pool, procs, flags)
    _PAYLOADS.clear()
    return out


def describe(limits: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.0f}" for k, v in limits.items())


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("session", type=Path)
    ap.add_argument("--images", type=int, default=900)
    a = ap.parse_args()
    import os

    print(f"load average {os.getloadavg()[0]:.2f}")
    lim = decode_limits(a.session, a.images)
    print("decode limits, pairs/s (size x processes): " + describe(lim))


if __name__ == "__main__":
    main()
