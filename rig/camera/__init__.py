"""The top-down camera: live capture through OpenCV, and file/sequence playback.

`open_camera(cfg, clock)` opens `cfg.url`:

    opencv://0                 device index 0
    opencv:///dev/video0       a device path
      ?api=v4l2|any            OpenCV backend (default any)
      ?stamp=eof|sor|soe       what the buffer timestamp marks (default eof; see
                               rig.camera.frame for the assumption)
      ?fourcc=MJPG             ask for a pixel format
    file:///data/run.mp4       a video file
    file:///data/frames/       every image in a directory, by name
    file:///data/frames/*.png  a glob
      ?pace=1                  deliver in real time (clock.sleep) instead of at once
      ?loop=1                  start again at the end instead of raising EndOfStream
      ?start=S                 t of frame 0 (default clock.now() at open)
      ?drop=5,17               lose these frame numbers (no frame, a sequence gap)
      ?drop_every=K            lose every K-th frame
      ?uv=/data/uv/*.png       the same frames under UV: each frame is blended row by
                               row by the emulated LEDs on a fakehub:// hub
      ?led_latency_ms=L&led_jitter_ms=J   those LEDs' latency and jitter (σ)
    twin://127.0.0.1:PORT      the emulated rig's camera (`rig emulate`): the twin
                               world the emulators move, rendered in real time

`camera.zed_left_eye = true` makes either source expect a side-by-side frame
twice `camera.width` wide and keep the left half. Frames are CapturedFrame
(a rig.devices.Frame with `t_source` and `t_raw`). `url = "sim"` is rig.sim's.
OpenCV is imported only when a camera is opened.
"""

from __future__ import annotations

from typing import TYPE_CHECKING
from urllib.parse import parse_qs, unquote, urlsplit

if TYPE_CHECKING:
    from rig.camera.opencv import OpenCvCamera
    from rig.camera.replay import FileCamera
    from rig.clock import Clock
    from rig.config import CameraConfig
    from rig.twin.camera import TwinCamera

_OPENCV_OPTIONS = {"api", "stamp", "fourcc"}
_FILE_OPTIONS = {
    "pace",
    "loop",
    "start",
    "drop",
    "drop_every",
    "uv",
    "led_latency_ms",
    "led_jitter_ms",
}


def open_camera(
    cfg: CameraConfig, clock: Clock | None = None
) -> OpenCvCamera | FileCamera | TwinCamera:
    from rig.camera.frame import STAMPS
    from rig.clock import SystemClock
    from rig.devices import DeviceError

    clock = clock or SystemClock()
    url = cfg.url
    if url == "sim":
        raise DeviceError("camera url 'sim' is the simulated camera: rig.sim builds it")
    parts = urlsplit(url)
    query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}

    def check(known: set[str]) -> None:
        unknown = sorted(set(query) - known)
        if unknown:
            raise DeviceError(
                f"camera {url}: unknown option {unknown[0]!r} (known: {', '.join(sorted(known))})"
            )

    def flag(name: str) -> bool:
        v = query.get(name, "0").lower()
        if v not in ("0", "1", "true", "false", "yes", "no", "on", "off"):
            raise DeviceError(f"camera {url}: option {name}={v!r} is not a yes/no value")
        return v in ("1", "true", "yes", "on")

    if parts.scheme == "opencv":
        check(_OPENCV_OPTIONS)
        from rig.camera.opencv import OpenCvCamera

        source: int | str
        if parts.netloc and not parts.path:
            if not parts.netloc.isdigit():
                raise DeviceError(f"camera {url}: expected opencv://INDEX or opencv:///dev/videoN")
            source = int(parts.netloc)
        elif not parts.netloc and parts.path:
            source = unquote(parts.path)
        else:
            raise DeviceError(f"camera {url}: expected opencv://INDEX or opencv:///dev/videoN")
        stamp = query.get("stamp", "eof")
        if stamp not in STAMPS:
            raise DeviceError(f"camera {url}: stamp={stamp!r}, expected one of {', '.join(STAMPS)}")
        api = None
        if "api" in query:
            import cv2

            apis = {"any": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "ffmpeg": cv2.CAP_FFMPEG}
            if query["api"] not in apis:
                raise DeviceError(f"camera {url}: api={query['api']!r}, expected any, v4l2, ffmpeg")
            api = apis[query["api"]]
        fourcc = query.get("fourcc")
        if fourcc is not None and len(fourcc) != 4:
            raise DeviceError(f"camera {url}: fourcc={fourcc!r} must be 4 characters")
        return OpenCvCamera(url, source, cfg, clock, api=api, stamp=stamp, fourcc=fourcc)
    if parts.scheme == "twin":
        check(set())
        from rig.twin.camera import TwinCamera

        return TwinCamera(url, cfg, clock)
    if parts.scheme == "file":
        check(_FILE_OPTIONS)
        from rig.camera.replay import FileCamera

        if parts.netloc not in ("", "localhost") or not parts.path:
            raise DeviceError(f"camera {url}: expected file:///ABSOLUTE/PATH")
        start = None
        if "start" in query:
            try:
                start = float(query["start"])
            except ValueError:
                raise DeviceError(
                    f"camera {url}: start={query['start']!r} is not a number"
                ) from None
        try:
            drop = frozenset(int(x) for x in query.get("drop", "").split(",") if x.strip())
            drop_every = int(query.get("drop_every", "0"))
        except ValueError:
            raise DeviceError(
                f"camera {url}: drop= takes frame numbers (drop=5,17), drop_every= an integer"
            ) from None
        try:
            led = (
                float(query.get("led_latency_ms", "0")) / 1e3,
                float(query.get("led_jitter_ms", "0")) / 1e3,
            )
        except ValueError:
            raise DeviceError(f"camera {url}: led_latency_ms/led_jitter_ms take numbers") from None
        return FileCamera(
            url,
            unquote(parts.path),
            cfg,
            clock,
            pace=flag("pace"),
            loop=flag("loop"),
            start=start,
            drop=drop,
            drop_every=max(0, drop_every),
            uv=unquote(query["uv"]) if "uv" in query else None,
            led_latency_s=led[0],
            led_jitter_s=led[1],
        )
    raise DeviceError(
        f"camera {url}: expected opencv://INDEX, opencv:///dev/videoN, file:///PATH "
        "or twin://HOST:PORT"
    )


__all__ = ["open_camera"]
