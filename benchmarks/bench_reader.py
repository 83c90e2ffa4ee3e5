"""Session reading speed: rig's damage-tolerant scan against mcap's StreamReader.

Writes a session of incompressible "JPEG" payloads (base64 in JSON, as rig
records images) and reads it three ways, best of 3 each: mcap's StreamReader
(what the reader used before it verified CRCs), rig.session.scan.Scanner (CRC
checked, offsets tracked) and SessionReader.records(raw_image_data=True) (what
annotation calls). Prints MB/s and the ratio to StreamReader.

    .venv/bin/python benchmarks/bench_reader.py [MB]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

from mcap.stream_reader import StreamReader

from rig.session import SessionReader, channels
from rig.session.scan import Scanner
from rig.session.writer import SessionWriter


def write(path: Path, mb: int) -> None:
    frame = 60_000
    with SessionWriter(path, flush_every_s=1e9) as w:
        for i in range(mb * 1_000_000 // frame):
            w.write_image(i / 30, i, os.urandom(frame))
            w.write(channels.ROBOT, i / 30, {"x": float(i), "y": 0.0})


def best(fn, path: Path) -> float:
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        fn(path)
        times.append(time.perf_counter() - t0)
    return min(times)


def stream(path: Path) -> None:
    with path.open("rb") as f:
        for _ in StreamReader(f, skip_magic=False).records:
            pass


def scan(path: Path) -> None:
    for _ in Scanner(path).records():
        pass


def reader(path: Path) -> None:
    for _ in SessionReader(path).records(raw_image_data=True):
        pass


def main() -> None:
    mb = int(sys.argv[1]) if len(sys.argv) > 1 else 60
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        write(path, mb)
        size = path.stat().st_size / 1e6
        print(f"session: {size:.1f} MB; load: {os.getloadavg()[0]:.2f}")
        base = best(stream, path)
        for name, fn in (
            ("mcap StreamReader", stream),
            ("rig Scanner", scan),
            ("SessionReader", reader),
        ):
            t = base if fn is stream else best(fn, path)
            print(f"{name:18s} {size / t:8.0f} MB/s   {t / base:5.2f}x StreamReader's time")


if __name__ == "__main__":
    main()
