"""`rig recover` brings the guardian's log into the session as events: what the
guardian did once the sweep died belongs in the session like the safe stop a
living sweep records (kind `guardian`, on the session's event topic)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from rig.guardian.spec import log_path_for
from rig.session import channels as ch


def read_guardian_log(session: str | Path) -> list[dict[str, Any]]:
    """The records the guardian of `session` wrote beside it (none if it never had
    to act); a line cut short by a crash of the machine is skipped."""
    path = log_path_for(session)
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("t"), int | float):
            out.append(rec)
    return out


def import_guardian_events(writer: Writer, session: str | Path) -> int:
    """Append the guardian's records of `session` to a recovered session being
    written by `writer`, as `guardian` events; returns how many."""
    records = read_guardian_log(session)
    if not records:
        return 0
    name, schema = ch.SCHEMAS[ch.EVENT]
    sid = writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
    cid = writer.register_channel(ch.EVENT, "json", sid)
    for seq, rec in enumerate(records):
        t = float(rec["t"])
        ok = "" if rec.get("ok", True) else "FAILED: "
        event = {"t": t, "kind": "guardian", "message": f"{ok}{rec.get('message', '')}"}
        ns = max(0, round(t * 1e9))
        writer.add_message(cid, ns, json.dumps(event, separators=(",", ":")).encode(), ns, seq)
    return len(records)
