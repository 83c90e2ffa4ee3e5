"""The tilt platform: a client for the Raspberry Pi firmware (firmware/pi_zero),
an emulator launcher that runs that firmware on this PC, and SSH deployment.

    platform = open_tilt(cfg.tilt, clock)    # tcp://tiltpi.local:8765, or emulator://
    platform.set_tilt(10.0, 45.0)            # returns at once; latest wins
    platform.state()                         # last snapshot, never blocks
    platform.close()                         # levels first

URL schemes: `tcp://HOST[:PORT]` (default port 8765) or any other rig.transport
URL that reaches the firmware's socket (e.g. an ssh:// command that bridges to
it); `emulator://` starts the firmware with fake hardware on loopback (needs a
source checkout) and stops it on close. `sim` tilt lives in rig.sim.
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

from rig.clock import Clock
from rig.config import TiltConfig
from rig.devices import DeviceError, TiltPlatform
from rig.tiltplatform.client import TiltClient, TiltCommandError
from rig.tiltplatform.emulator import TiltEmulator, firmware_dir

__all__ = [
    "TiltClient",
    "TiltCommandError",
    "TiltEmulator",
    "firmware_dir",
    "open_client",
    "open_tilt",
]


def open_tilt(cfg: TiltConfig, clock: Clock, connect_timeout_s: float = 5.0) -> TiltPlatform:
    """Connected TiltPlatform for `cfg.url`. Raises DeviceError if it cannot connect."""
    return open_client(cfg.url, clock, cfg, connect_timeout_s)


def open_client(
    url: str, clock: Clock, cfg: TiltConfig | None = None, connect_timeout_s: float = 5.0
) -> TiltClient:
    cfg = cfg or TiltConfig(url=url)
    if url == "sim":
        raise DeviceError(
            "tilt url 'sim' is served by rig.sim's simulated devices, not by open_tilt"
        )
    parts = urlsplit(url)
    if parts.scheme == "emulator":
        query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
        unknown = set(query) - {"watchdog_s"}
        if unknown:
            raise DeviceError(f"{url}: unknown option {sorted(unknown)[0]!r} (known: watchdog_s)")
        watchdog = float(query["watchdog_s"]) if "watchdog_s" in query else None
        emu = TiltEmulator(watchdog_s=watchdog)
        emu_url = emu.start()
        client = TiltClient(
            emu_url, clock, max_tilt_deg=cfg.max_tilt_deg, rate_dps=cfg.rate_dps, on_close=emu.stop
        )
    else:
        client = TiltClient(url, clock, max_tilt_deg=cfg.max_tilt_deg, rate_dps=cfg.rate_dps)
    return client.connect(connect_timeout_s)
