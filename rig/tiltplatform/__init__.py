"""The tilt platform: a client for the Raspberry Pi firmware (firmware/pi_zero),
an emulator launcher that runs that firmware on this PC, and SSH deployment.

    platform = open_tilt(cfg.tilt, clock)    # tcp://tiltpi.local:8765, or emulator://
    platform.set_tilt(10.0, 45.0)            # returns at once; latest wins
    platform.state()                         # last snapshot, never blocks
    platform.close()                         # levels first

A firmware with a shared secret gives control only to a client that proves it
holds it (HMAC challenge-response, PROTOCOL.md); the secret is read from the
file `[tilt] secret_file` names, never from the URL.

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
from rig.redact import redact
from rig.tiltplatform.auth import read_secret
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
    """Connected TiltPlatform for `cfg.url`, authenticated with the secret in
    `cfg.secret_file` if one is named. Raises DeviceError if it cannot connect."""
    return open_client(cfg.url, clock, cfg, connect_timeout_s, secret_file=cfg.secret_file)


def check_no_secret_in_url(url: str) -> None:
    """A secret in a URL ends up in shell history, process lists, logs and sessions:
    refuse it and say where it goes instead."""
    parts = urlsplit(url)
    keys = {k.lower() for k in parse_qs(parts.query)}
    if parts.password is not None or keys & {"secret", "password", "token", "key"}:
        raise DeviceError(
            f"{redact(url)}: a tilt URL must not carry a secret; put it in a file "
            "(mode 600) named by [tilt] secret_file in rig.toml, or --secret-file"
        )


def open_client(
    url: str,
    clock: Clock,
    cfg: TiltConfig | None = None,
    connect_timeout_s: float = 5.0,
    *,
    secret_file: str | None = None,
) -> TiltClient:
    cfg = cfg or TiltConfig(url=url)
    check_no_secret_in_url(url)
    secret = read_secret(secret_file) if secret_file else None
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
            emu_url,
            clock,
            max_tilt_deg=cfg.max_tilt_deg,
            rate_dps=cfg.rate_dps,
            on_close=emu.stop,
            secret=secret,
        )
    else:
        client = TiltClient(
            url, clock, max_tilt_deg=cfg.max_tilt_deg, rate_dps=cfg.rate_dps, secret=secret
        )
    return client.connect(connect_timeout_s)
