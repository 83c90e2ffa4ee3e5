"""Append-only MCAP recorder with a bounded flush interval.

A crash loses at most the messages since the last flush: `flush()` closes the
open chunk and we fsync after it, so a linear reader recovers everything before.
"""

from __future__ import annotations

import base64
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from rig.clock import session_epoch_ns
from rig.session import channels

EPOCH_KEY = "epoch_ns"


class SessionWriter:
    def __init__(
        self,
        path: str | Path,
        *,
        flush_every_s: float = 1.0,
        chunk_size: int = 4 * 1024 * 1024,
        compression: CompressionType = CompressionType.ZSTD,
        profile: str = "",
        epoch_ns: int | None = None,
        file: IO[bytes] | None = None,
    ) -> None:
        """epoch_ns: UTC ns at rig time 0, added to every log time. None: taken from the
        rig.session record when it comes before any message (clock.session_epoch_ns), else 0.
        A rig.session record that already states an epoch (a copied session) is kept as is
        and its messages' times are taken as log times already on it.
        file: `path` opened for writing already (by the process that handed it over)."""
        self.path = Path(path)
        if file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = self.path.open("wb") if file is None else file
        self._w = Writer(self._f, chunk_size=chunk_size, compression=compression)
        self._w.start(profile=profile, library=f"rig-session/{channels.FORMAT_VERSION}")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.flush_every_s = flush_every_s
        # Flush on wall time (bounds what a real crash loses) and on log time (so a
        # simulated session, faster than real time, is chunked the same way every run).
        self._last_flush = time.monotonic()
        self._last_flush_log: float | None = None
        self.messages = 0
        self._closed = False
        self._epoch_ns = epoch_ns
        self._epoch_recorded = False

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name, schema = channels.SCHEMAS[topic]
            sid = self._w.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    @property
    def epoch_ns(self) -> int:
        return self._epoch_ns or 0

    def metadata(self, name: str, values: Mapping[str, Any]) -> None:
        vals = {str(k): str(v) for k, v in values.items()}
        if name == channels.META_SESSION and not self._epoch_recorded:
            if EPOCH_KEY in vals:
                if self._epoch_ns is None:
                    self._epoch_ns = 0  # copied: the times given are log times already
            else:
                if self._epoch_ns is None and self.messages == 0:
                    self._epoch_ns = session_epoch_ns(vals)
                vals[EPOCH_KEY] = str(self.epoch_ns)
            self._epoch_recorded = True
        self._w.add_metadata(name, vals)

    def _log_ns(self, t: float) -> int:
        if self._epoch_ns is None:
            self._epoch_ns = 0  # no rig.session record before the first message
        return max(0, self._epoch_ns + round(t * 1e9))

    def write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        self._add(topic, t, json.dumps(message, separators=(",", ":")).encode())

    def _add(self, topic: str, t: float, data: bytes) -> None:
        cid = self._channel(topic)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        ns = self._log_ns(t)
        self._w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=seq, data=data)
        self.messages += 1
        self._maybe_flush(t)

    def write_image(self, t: float, seq: int, jpeg: bytes, frame_id: str = "camera") -> None:
        """A foxglove.CompressedImage, plus rig's `seq` (Foxglove ignores extra fields,
        rig joins on it). The JSON is assembled around the base64 text instead of
        passing a quarter of a megabyte through json.dumps: the same bytes (base64 needs
        no escaping), without holding the GIL to scan it."""
        ns = self._log_ns(t)
        head = (
            f'{{"timestamp":{{"sec":{ns // 1_000_000_000},"nsec":{ns % 1_000_000_000}}},'
            f'"frame_id":{json.dumps(frame_id)},"data":"'
        )
        tail = f'","format":"jpeg","seq":{int(seq)}}}'
        self._add(
            channels.IMAGE, t, b"".join((head.encode(), base64.b64encode(jpeg), tail.encode()))
        )

    def _maybe_flush(self, t_log: float) -> None:
        if self._last_flush_log is None:
            self._last_flush_log = t_log
        if (
            time.monotonic() - self._last_flush >= self.flush_every_s
            or t_log - self._last_flush_log >= self.flush_every_s
        ):
            self.flush()
            self._last_flush_log = t_log

    def flush(self) -> None:
        self._w.flush()
        self._f.flush()
        os.fsync(self._f.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.epoch_ns and not self._epoch_recorded:
                # an explicit epoch with no rig.session record: still say what it was
                self._w.add_metadata(channels.META_SESSION, {EPOCH_KEY: str(self.epoch_ns)})
            self._w.finish()
        finally:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
