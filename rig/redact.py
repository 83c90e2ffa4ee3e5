"""One redaction for everything rig writes where a secret does not belong: the
rig.config copy in every session, log lines, summaries, error messages.

Replaced by `***`:
- the password of any URL (`ssh://root:pw@pi` → `ssh://root:***@pi`);
- the value of URL query keys and of TOML/INI/JSON keys that name a secret
  (password, passphrase, secret, token, api_key, ...), but not of keys naming a
  file that holds one (`secret_file`, `key_file`: a path is not the secret);
- any literal value passed in `secrets` (the contents of the secret files the
  config names), wherever it appears.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from urllib.parse import parse_qs, urlsplit

MASK = "***"
_SECRET_WORD = r"(?:password|passwd|passphrase|secret|token|api[_-]?key|access[_-]?key)"
_NOT_A_PATH = r"(?<!_file)(?<!_path)(?<!_dir)"
# scheme://user:password@  (the password is anything up to the last @ before the host)
_URL_USERINFO = re.compile(
    r"(?P<head>\b[A-Za-z][A-Za-z0-9+.-]*://[^\s/:@'\"]*:)(?P<pw>[^\s/@'\"]+)@"
)
_QUERY = re.compile(
    r"(?P<head>[?&;](?:[A-Za-z0-9_.-]*" + _SECRET_WORD + r"[A-Za-z0-9_.-]*)=)(?P<v>[^&#\s'\"]*)",
    re.IGNORECASE,
)
# key = "value" / key = 'value' / key = bare  (TOML, INI); "key": "value" (JSON)
_ASSIGN = re.compile(
    r"(?P<head>(?:^|[\s{,])[\"']?[A-Za-z0-9_.-]*"
    + _SECRET_WORD
    + r"[A-Za-z0-9_-]*"
    + _NOT_A_PATH
    + r"[\"']?\s*[=:]\s*)(?P<v>\"[^\"\n]*\"|'[^'\n]*'|[^\s,}\n]+)",
    re.IGNORECASE | re.MULTILINE,
)
_MIN_LITERAL = 6  # shorter literals would mask ordinary words


def redact(text: str, secrets: Iterable[str] = ()) -> str:
    for s in sorted({s for s in secrets if len(s) >= _MIN_LITERAL}, key=len, reverse=True):
        text = text.replace(s, MASK)
    text = _URL_USERINFO.sub(lambda m: m["head"] + MASK + "@", text)
    text = _QUERY.sub(lambda m: m["head"] + MASK, text)
    return _ASSIGN.sub(_mask_value, text)


def _mask_value(m: re.Match[str]) -> str:
    v = m["v"]
    if v == MASK or v.strip("\"'") in ("", MASK):
        return m[0]
    if v[:1] in "\"'":
        return f"{m['head']}{v[0]}{MASK}{v[0]}"
    return m["head"] + MASK


def has_secret(url: str) -> bool:
    """Does this URL carry a password or a secret-looking query value?"""
    try:
        parts = urlsplit(url)
        if parts.password is not None:
            return True
        keys = parse_qs(parts.query, keep_blank_values=True)
    except ValueError:
        return False
    return any(re.fullmatch(rf".*{_SECRET_WORD}.*", k, re.IGNORECASE) for k in keys)


class RedactingFilter(logging.Filter):
    """Masks secrets in every record a handler emits (message and arguments)."""

    def __init__(self, secrets: Iterable[str] = ()) -> None:
        super().__init__()
        self.secrets = tuple(secrets)

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        clean = redact(msg, self.secrets)
        if clean != msg:
            record.msg, record.args = clean, None
        return True


__all__ = ["MASK", "RedactingFilter", "has_secret", "redact"]
