"""White/UV lights: the `Lights` interface on a switchable USB hub, a fake pyusb
backend to run it without hardware, and (beside this) the light schedule.

`open_lights(cfg, clock)` opens `cfg.url`:

    usbhub://1-2.3          hub at bus 1, port path 2.3 (uhubctl's location)
    usbhub://05e3:0608      the single hub with this VID:PID
    fakehub://1-1           the same driver on the fake backend (`rig.lighting.fakehub`),
                            whose tree has a per-port hub at 1-1, a ganged hub at
                            1-2, a USB3 pair at 1-3/2-3 and a non-switching hub at 1-4;
                            `fakehub://` alone means 1-1
    ...?verify=1            read port status back after every switch

`cfg.white_port` / `cfg.uv_port` are the hub's 1-based port numbers. The lights
are switched off when opened (the kernel powers every port of a new hub) and
when closed. `url = "sim"` is the simulated rig's, built by `rig.sim`.
pyusb is imported only when a hub is opened.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

if TYPE_CHECKING:
    from rig.clock import Clock
    from rig.config import LightsConfig
    from rig.devices import Light
    from rig.lighting.usbhub import UsbHubLights

SCHEMES = ("usbhub", "fakehub")


def open_lights(
    cfg: LightsConfig,
    clock: Clock | None = None,
    *,
    backend: Any = None,
    initial: Light | None = None,
    switch_off: bool = True,
) -> UsbHubLights:
    """Open the lights hub named by `cfg.url`. `backend` overrides pyusb's backend
    (a `fakehub.make_backend(...)` in tests); `switch_off=False` leaves the ports
    as they are (for `rig lights status`). Raises DeviceError naming the URL."""
    from rig.clock import SystemClock
    from rig.devices import DeviceError, Light
    from rig.lighting.usbhub import UsbHubLights, find_hub, parse_selector

    clock = clock or SystemClock()
    url = cfg.url
    if url == "sim":
        raise DeviceError("lights url 'sim' is the simulated rig's: rig.sim builds it")
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES or parts.path not in ("", "/"):
        raise DeviceError(
            f"lights {url}: expected usbhub://LOCATION or usbhub://VID:PID "
            f"(e.g. usbhub://1-2.3, usbhub://05e3:0608), or fakehub://LOCATION"
        )
    query = parse_qs(parts.query)
    unknown = sorted(set(query) - {"verify"})
    if unknown:
        raise DeviceError(f"lights {url}: unknown option {unknown[0]!r} (known: verify)")
    verify = query.get("verify", ["0"])[0].lower() in ("1", "true", "yes", "on")
    selector_text = parts.netloc or ("1-1" if parts.scheme == "fakehub" else "")
    try:
        selector = parse_selector(selector_text)
    except ValueError as e:
        raise DeviceError(f"lights {url}: {e}") from None
    if parts.scheme == "fakehub" and backend is None:
        from rig.lighting.fakehub import default_hubs, make_backend

        backend = make_backend(default_hubs())
    hub = find_hub(selector, url, clock, backend=backend)
    try:
        start = initial if initial is not None else (Light.OFF if switch_off else None)
        lights = UsbHubLights(hub, cfg.white_port, cfg.uv_port, clock, verify=verify, initial=start)
    except BaseException:
        hub.close()
        raise
    lights.backend = backend  # type: ignore[attr-defined]  # the fake, for inspection
    return lights


__all__ = ["open_lights"]
