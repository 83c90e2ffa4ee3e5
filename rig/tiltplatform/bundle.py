"""firmware/pi_zero → one zip the Pi runs with `python3 tiltfw.pyz` (a zipapp).

One file means one atomic rename on the Pi: the firmware on disk is always
either the old bundle or the new one, never half of each. The zip is
deterministic (sorted names, fixed timestamps), and stamped with a build id
(hash of its sources) that the firmware reports in `hello`, so the deployer
can tell the freshly started firmware from the one it replaced.
"""

from __future__ import annotations

import hashlib
import io
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

_MAIN = b"""\
# zipapp entry point written by `rig tilt deploy`
import sys

from tiltfw.__main__ import main

sys.exit(main())
"""
_EPOCH = (1980, 1, 1, 0, 0, 0)  # the earliest date zip can store


@dataclass(frozen=True)
class Bundle:
    data: bytes
    build: str  # 16 hex digits of the sources' sha256
    version: str
    sha256: str  # of the whole zip
    files: tuple[str, ...]


def _sources(firmware: Path) -> list[tuple[str, bytes]]:
    pkg = firmware / "tiltfw"
    files = sorted(p for p in pkg.glob("*.py") if p.is_file())
    if not files:
        raise FileNotFoundError(f"no tiltfw/*.py under {firmware}")
    return [(f"tiltfw/{p.name}", p.read_bytes()) for p in files]


def _version(sources: list[tuple[str, bytes]]) -> str:
    init = dict(sources).get("tiltfw/__init__.py", b"")
    m = re.search(rb'__version__\s*=\s*"([^"]+)"', init)
    return m.group(1).decode() if m else "unknown"


def build_bundle(firmware: Path) -> Bundle:
    sources = _sources(firmware)
    h = hashlib.sha256()
    for name, data in sources:
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    build = h.hexdigest()[:16]
    members = [*sources, ("tiltfw/BUILD", build.encode() + b"\n"), ("__main__.py", _MAIN)]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in sorted(members):
            info = zipfile.ZipInfo(name, _EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, data)
    data = buf.getvalue()
    return Bundle(
        data=data,
        build=build,
        version=_version(sources),
        sha256=hashlib.sha256(data).hexdigest(),
        files=tuple(sorted(n for n, _ in members)),
    )
