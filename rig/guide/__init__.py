"""The linear camera guide: GRBL 1.1 on an Arduino, and its emulator.

`open_guide(cfg, clock)` opens `cfg.url`:
- any transport URL (`serial:///dev/ttyACM0?baud=115200`, `tcp://host:port`, a pty
  path as `serial:///dev/pts/N`): the GRBL driver, `rig.guide.driver.GrblGuide`;
- `emulator://` (optionally `emulator://?homing=0`): starts an in-process GRBL
  emulator on a pty and connects the real driver to it; closing the guide stops it.

The simulated guide (`url = "sim"`) lives in `rig.sim`, not here. Nothing is
imported until `open_guide` is called, so `import rig.guide` is free of pyserial.
"""

from __future__ import annotations

from typing import TYPE_CHECKING
from urllib.parse import parse_qs, urlsplit

if TYPE_CHECKING:
    from rig.clock import Clock
    from rig.config import GuideConfig
    from rig.guide.driver import GrblGuide


def open_guide(
    cfg: GuideConfig,
    clock: Clock | None = None,
    *,
    settings_only: bool = False,
    **driver_options: object,
) -> GrblGuide:
    """Connect to the guide (banner, settings, home or unlock as configured; with
    `settings_only` only banner and `$$`, see GrblGuide.connect). Raises
    DeviceError/DeviceTimeout naming the URL; `driver_options` go to GrblGuide
    (e.g. `boot_s`, `command_timeout_s`, `poll_hz`)."""
    from rig.clock import SystemClock
    from rig.devices import DeviceError
    from rig.guide.driver import GrblGuide
    from rig.transport import open_transport

    clock = clock or SystemClock()
    url = cfg.url
    if url == "sim":
        raise DeviceError(
            "guide url 'sim' is the simulated guide: rig.sim builds it, not rig.guide"
        )
    emulator = None
    if url.startswith("emulator://"):
        from rig.guide.emulator import GrblEmulator

        query = parse_qs(urlsplit(url).query)
        unknown = set(query) - {"homing"}
        if unknown:
            raise DeviceError(f"guide {url}: unknown option {sorted(unknown)[0]!r} (known: homing)")
        homing = query.get("homing", ["1"])[0] not in ("0", "false", "no", "off")
        settings = {132: cfg.travel_mm, 112: max(cfg.speed_mm_s * 60.0, 60.0)}
        if not homing:
            settings.update({22: 0.0, 20: 0.0})
        # Parked where the driver's z mapping assumes it at power-up: at the home end
        # (top) with homing, at z = 0 (bottom) without.
        start = 0.0 if homing else -cfg.travel_mm
        emulator = GrblEmulator(settings, start_z_mm=start).start()
        url = emulator.url
    try:
        transport = open_transport(url, timeout_s=5.0)
    except BaseException:
        if emulator is not None:
            emulator.close()
        raise
    guide = GrblGuide(
        transport,
        travel_mm=cfg.travel_mm,
        speed_mm_s=cfg.speed_mm_s,
        clock=clock,
        home_on_connect=cfg.home_on_connect,
        **driver_options,  # type: ignore[arg-type]
    )
    if emulator is not None:
        guide.on_close.append(emulator.close)
        guide.emulator = emulator  # type: ignore[attr-defined]
    try:
        return guide.connect(settings_only=settings_only)
    except BaseException:
        if emulator is not None:
            emulator.close()
        raise


__all__ = ["open_guide"]
