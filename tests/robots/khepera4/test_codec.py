"""kh4server codec and emulator machine against the documented lines (khepera4.md)."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.robots.khepera4 import codec
from rig.robots.khepera4.codec import ProtocolError
from rig.robots.khepera4.emulator import Kh4Machine, Kh4Model


def test_commands_are_letter_comma_args_newline():
    assert codec.encode("D", 100, -100) == b"D,100,-100\n"
    assert codec.encode("R") == b"R\n"
    assert codec.encode("L", 0, 0) == b"L,0,0\n"
    assert codec.encode("V", 0) == b"V,0\n"
    with pytest.raises(ValueError):
        codec.encode("d")
    with pytest.raises(ValueError, match="exceeds"):
        codec.encode("K", *([1_000_000_000] * 9))


def test_replies_and_errors():
    r = codec.expect(codec.parse_reply(b"r,19456,-38912\r\n"), b"R\n")
    assert r.ints(2) == (19456, -38912)
    assert codec.parse_reply(b"\r\n") is None
    assert codec.expect(codec.parse_reply(b"d\r\n"), b"D,1,1\n").fields == ()
    n = codec.parse_reply(b"n," + b",".join(str(i).encode() for i in range(12)) + b"\r\n")
    assert n.ints(12) == tuple(range(12))
    with pytest.raises(ProtocolError, match=r"answered \$ \(error\) to 'D,1,1'"):
        codec.expect(codec.parse_reply(b"$\r\n"), b"D,1,1\n")
    with pytest.raises(ProtocolError, match="does not answer 'R'"):
        codec.expect(codec.parse_reply(b"d\r\n"), b"R\n")
    with pytest.raises(ProtocolError, match="has 1 values, not 2"):
        codec.parse_reply(b"r,5\r\n").ints(2)
    assert codec.is_reply_to(b"r,1,2\r\n", b"R\n") and codec.is_reply_to(b"$\r\n", b"R\n")
    assert not codec.is_reply_to(b"Init ok...\r\n", b"I\n")  # banner is not `i`
    assert not codec.is_reply_to(b"rubbish\n", b"R\n")


def test_units_from_the_geometry():
    assert codec.mm_per_pulse() == pytest.approx(0.006782, abs=1e-6)
    assert codec.mm_s_per_unit() == pytest.approx(0.678, abs=1e-3)
    assert codec.MAX_SPEED_UNITS * codec.mm_s_per_unit() == pytest.approx(813, abs=1)


def test_machine_speaks_kh4server():
    t = [0.0]
    m = Kh4Machine(Kh4Model(now=lambda: t[0]))
    assert m.feed(b"B\n") == b"b,E,1\r\n"
    assert m.feed(b"D,100,-50\n") == b"d\r\n" and m.model.mode == "speed"
    t[0] = 1.0  # 100 pulses / 10 ms for 1 s
    assert m.feed(b"R\r") == b"r,10000,-5000\r\n"
    assert m.feed(b"I\n") == b"i\r\n" and m.feed(b"R\n") == b"r,0,0\r\n"
    assert m.feed(b"V,0\n") == b"v,7650\r\n" and m.feed(b"V,9\n") == b"$\r\n"
    assert m.feed(b"L,0,0\n") == b"l\r\n" and m.model.mode == "idle"
    assert m.feed(b"Q\n") == b"$\r\n" and m.feed(b"D,x,1\n") == b"$\r\n"
    assert m.feed(b"\n\r\n") == b""  # empty lines: nothing processed, nothing sent
    assert m.feed(b"N\n").count(b",") == 12


def test_machine_flushes_input_before_replying_so_pipelined_commands_are_lost():
    m = Kh4Machine(Kh4Model(now=lambda: 0.0))
    assert m.feed(b"R\nR\nB\n") == b"r,0,0\r\n"  # one reply: the rest was flushed
    assert m.flushed == 4
    assert m.feed(b"") == b""


def test_encoders_are_32_bit_and_wrap():
    t = [0.0]
    model = Kh4Model(now=lambda: t[0])
    model.set_motors("speed", 1200, 0)
    t[0] = 2**31 / 120000 + 1.0  # past +2^31 pulses
    left, _ = model.encoders()
    assert left < 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=120), max_size=6))
def test_machine_never_crashes_on_random_bytes(chunks):
    m = Kh4Machine(Kh4Model(now=lambda: 0.0))
    for c in chunks:
        out = m.feed(c)
        assert out == b"" or out.endswith(b"\r\n")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=100), st.binary(max_size=4))
def test_reply_parsing_never_crashes_on_random_bytes(line, command):
    with contextlib.suppress(ProtocolError):
        r = codec.parse_reply(line)
        if r is not None and command:
            codec.expect(r, command)
            r.ints()
    codec.is_reply_to(line, command or b"R")
