"""Parsing transport URLs with errors a person can act on.

Unknown query keys are refused rather than ignored: `?baud=115200&rtcsts=1` should
fail loudly, not silently run without flow control.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import parse_qs, unquote, urlsplit

from rig.transport import TransportError


@dataclass(frozen=True)
class ParsedUrl:
    url: str
    scheme: str
    user: str | None
    password: str | None
    host: str | None
    port: int | None
    path: str
    query: dict[str, str]

    def take(self, allowed: set[str]) -> dict[str, str]:
        unknown = sorted(set(self.query) - allowed)
        if unknown:
            raise TransportError(
                f"{self.url}: unknown option {unknown[0]!r} "
                f"(known for {self.scheme}://: {', '.join(sorted(allowed)) or 'none'})"
            )
        return self.query

    def number(self, key: str, default: float, lo: float, hi: float) -> float:
        raw = self.query.get(key)
        if raw is None:
            return default
        try:
            v = float(raw)
        except ValueError:
            raise TransportError(f"{self.url}: option {key}={raw!r} is not a number") from None
        if not lo <= v <= hi:
            raise TransportError(f"{self.url}: option {key}={raw!r} outside {lo}..{hi}")
        return v

    def flag(self, key: str, default: bool) -> bool:
        raw = self.query.get(key)
        if raw is None:
            return default
        if raw.lower() in ("1", "true", "yes", "on"):
            return True
        if raw.lower() in ("0", "false", "no", "off"):
            return False
        raise TransportError(f"{self.url}: option {key}={raw!r} is not a yes/no value")


def parse(url: str, scheme: str) -> ParsedUrl:
    parts = urlsplit(url)
    if parts.scheme.lower() != scheme:
        raise TransportError(f"{url}: expected a {scheme}:// URL")
    try:
        port = parts.port
    except ValueError:
        raise TransportError(f"{url}: the port is not a number in 0..65535") from None
    query: dict[str, str] = {}
    for key, values in parse_qs(parts.query, keep_blank_values=True).items():
        if len(values) != 1:
            raise TransportError(f"{url}: option {key!r} given {len(values)} times")
        query[key] = values[0]
    return ParsedUrl(
        url=url,
        scheme=scheme,
        user=unquote(parts.username) if parts.username else None,
        password=parts.password,
        host=parts.hostname,
        port=port,
        path=unquote(parts.path),
        query=query,
    )


def redact(url: str) -> str:
    """The URL with any password replaced by `***`, for messages and logs."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.netloc.rpartition("@")[2]
    return parts._replace(netloc=f"{parts.username or ''}:***@{host}").geturl()
