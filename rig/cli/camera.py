"""`rig camera snapshot --out x.png`: grab one frame to check focus, framing and
exposure. The camera is `[camera]` of `--config rig.toml` or `--url` with
`--width/--height/--fps` (`--zed` for a ZED side-by-side stream)."""

from __future__ import annotations

from typing import Any

import click


@click.group(help="Check the top-down camera.")
def camera() -> None:
    pass


@camera.command(help="Save one frame (after skipping a few while the stream settles).")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, writable=True),
    required=True,
    help="image file (.png, .jpg)",
)
@click.option("--url", help="opencv://0, opencv:///dev/video0, file:///PATH")
@click.option("--config", type=click.Path(dir_okay=False), help="rig.toml ([camera] table)")
@click.option("--width", type=click.IntRange(16, 8192), help="frame (eye) width [config, 1280]")
@click.option("--height", type=click.IntRange(16, 8192), help="frame height [config, 720]")
@click.option("--fps", type=click.FloatRange(0.1, 1000), help="frames/s [config, 30]")
@click.option("--zed/--no-zed", default=None, help="side-by-side ZED stream: keep the left eye")
@click.option(
    "--skip",
    type=click.IntRange(0, 1000),
    default=5,
    show_default=True,
    help="frames to drop first",
)
def snapshot(
    out: str,
    url: str | None,
    config: str | None,
    width: int | None,
    height: int | None,
    fps: float | None,
    zed: bool | None,
    skip: int,
) -> None:
    from dataclasses import replace

    import cv2

    from rig.camera import open_camera
    from rig.clock import SystemClock
    from rig.config import CameraConfig, ConfigError, load_config
    from rig.devices import DeviceError

    if (url is None) == (config is None):
        raise click.UsageError("give either --url URL or --config FILE")
    if config is not None:
        try:
            cfg = load_config(config).camera
        except ConfigError as e:
            raise click.ClickException(str(e)) from None
        if cfg.url == "sim":
            raise click.ClickException(f"{config}: [camera] url is 'sim'; pass --url")
    else:
        cfg = CameraConfig(url=url or "")
    changes: dict[str, Any] = {"width": width, "height": height, "fps": fps, "zed_left_eye": zed}
    cfg = replace(cfg, **{k: v for k, v in changes.items() if v is not None})
    try:
        cam = open_camera(cfg, SystemClock())
    except DeviceError as e:
        raise click.ClickException(f"cannot open the camera: {e}") from None
    try:
        for name, result in getattr(cam, "controls", {}).items():
            click.echo(f"  {name}: {result}")
        frame = cam.read()
        for _ in range(skip):
            frame = cam.read()
    except DeviceError as e:
        raise click.ClickException(str(e)) from None
    finally:
        cam.close()
    if not cv2.imwrite(out, frame.image):
        raise click.ClickException(f"cannot write {out} (unknown extension or unwritable)")
    img = frame.image
    click.echo(
        f"camera {cfg.url}: frame {frame.seq} {img.shape[1]}x{img.shape[0]} "
        f"t={frame.t:.6f} ({getattr(frame, 't_source', '?')}), mean BGR "
        f"{', '.join(f'{c:.0f}' for c in img.reshape(-1, 3).mean(axis=0))} -> {out}"
    )
