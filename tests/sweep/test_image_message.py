"""The image message is assembled around its base64 text for speed; its bytes are
exactly what json.dumps makes of the foxglove.CompressedImage (+ seq) message."""

from __future__ import annotations

import base64
import json

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from rig.session.writer import SessionWriter


def _expected(t: float, seq: int, jpeg: bytes, frame_id: str, epoch_ns: int) -> bytes:
    ns = max(0, epoch_ns + round(t * 1e9))
    msg = {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "frame_id": frame_id,
        "data": base64.b64encode(jpeg).decode("ascii"),
        "format": "jpeg",
        "seq": seq,
    }
    return json.dumps(msg, separators=(",", ":")).encode()


@settings(max_examples=60, deadline=None)
@given(
    t=st.floats(min_value=0, max_value=1e6, allow_nan=False),
    seq=st.integers(min_value=0, max_value=2**40),
    jpeg=st.binary(max_size=300),
    frame_id=st.text(max_size=12),
    epoch_ns=st.integers(min_value=0, max_value=2**62),
)
def test_image_message_bytes_are_json_dumps(tmp_path_factory, t, seq, jpeg, frame_id, epoch_ns):
    path = tmp_path_factory.mktemp("w") / "s.mcap"
    with SessionWriter(path, epoch_ns=epoch_ns) as w:
        w.write_image(t, seq, jpeg, frame_id)
    with path.open("rb") as f:
        ((_, _, m),) = list(make_reader(f).iter_messages())
    assert m.data == _expected(t, seq, jpeg, frame_id, epoch_ns)
    assert json.loads(m.data)["data"] == base64.b64encode(jpeg).decode()
