"""The IMU's level calibration on disk, written atomically (temp file + rename), so a
power cut mid-write leaves the previous calibration rather than half a file."""

from __future__ import annotations

import json
import os

from tiltfw.fusion import ImuOffsets


def load_offsets(path: str | None) -> ImuOffsets | None:
    if not path or not os.path.exists(path):
        return None
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    try:
        a, g = data["accel_offset_g"], data["gyro_bias_dps"]
        return ImuOffsets(
            (float(a[0]), float(a[1]), float(a[2])), (float(g[0]), float(g[1]), float(g[2]))
        )
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: not an IMU calibration file ({e})") from None


def save_offsets(path: str, offsets: ImuOffsets) -> None:
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(
            {"accel_offset_g": list(offsets.accel_g), "gyro_bias_dps": list(offsets.gyro_dps)},
            f,
            indent=2,
        )
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
