"""GRBL codec against byte vectors from gnea/grbl doc/markdown/interface.md,
jogging.md and realtime_cmds.md, not only against our own encoder."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.guide import codec
from rig.guide.codec import (
    Alarm,
    Banner,
    Error,
    Feedback,
    GrblParser,
    Message,
    Ok,
    Setting,
    StartupBlock,
    StartupLine,
    Status,
    Unknown,
)
from rig.guide.codes import ALARMS, ERRORS


def parse(data: bytes) -> list[object]:
    return GrblParser().feed(data)


def test_banner_as_sent_after_boot() -> None:
    # interface.md / hardware notes: "\r\nGrbl 1.1h ['$' for help]\r\n"
    assert parse(b"\r\nGrbl 1.1h ['$' for help]\r\n") == [Banner("1.1h")]


def test_banner_found_behind_reset_noise() -> None:
    assert parse(b"\x00\xfe\x13Grbl 1.1f ['$' for help]\r\n") == [Banner("1.1f")]


def test_replies_and_pushes() -> None:
    data = (
        b"ok\r\nerror:9\r\nALARM:2\r\n[MSG:Reset to continue]\r\n"
        b"[MSG:'$H'|'$X' to unlock]\r\n[MSG:Caution: Unlocked]\r\n"
        b"[GC:G0 G54 G17 G21 G90 G94 M0 M5 M9 T0 F0. S0.]\r\n"
        b"[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $C $X $H ~ ! ? ctrl-x]\r\n"
        b"[VER:v1.1d.20161014:Some string]\r\n[OPT:VL]\r\n[PRB:0.000,0.000,0.000:0]\r\n"
        b"$11=0.010\r\n$132=200.000\r\n$0=10\r\n$N0=G54\r\n$N1=\r\n"
        b">G54G20:ok\r\n>:error:7\r\n"
    )
    assert parse(data) == [
        Ok(),
        Error(9),
        Alarm(2),
        Message("Reset to continue"),
        Message("'$H'|'$X' to unlock"),
        Message("Caution: Unlocked"),
        Feedback("GC", "G0 G54 G17 G21 G90 G94 M0 M5 M9 T0 F0. S0."),
        Feedback("HLP", "$$ $# $G $I $N $x=val $Nx=line $J=line $C $X $H ~ ! ? ctrl-x"),
        Feedback("VER", "v1.1d.20161014:Some string"),
        Feedback("OPT", "VL"),
        Feedback("PRB", "0.000,0.000,0.000:0"),
        Setting(11, 0.010),
        Setting(132, 200.0),
        Setting(0, 10.0),
        StartupBlock(0, "G54"),
        StartupBlock(1, ""),
        StartupLine("G54G20", "ok"),
        StartupLine("", "error:7"),
    ]


def test_error_and_alarm_carry_grbl_meaning() -> None:
    assert "locked out during alarm or jog state" in Error(9).meaning
    assert "Jog target exceeds machine travel" in Error(15).meaning
    assert "exceeds machine travel" in Alarm(2).meaning
    assert "Hard limit" in Alarm(1).meaning
    assert "Reset while in motion" in Alarm(3).meaning
    assert Error(99).meaning == "unknown GRBL error code"
    # the tables cover the codes the hardware notes call out
    assert {2, 8, 9, 15, 20} <= set(ERRORS)
    assert set(range(1, 10)) == set(ALARMS)


def test_status_report_basic() -> None:
    [s] = parse(b"<Idle|MPos:0.000,0.000,12.500|FS:0,0>\r\n")
    assert isinstance(s, Status)
    assert (s.state, s.substate, s.z, s.feed, s.spindle) == ("Idle", None, 12.5, 0.0, 0.0)


def test_status_report_all_documented_fields() -> None:
    line = (
        b"<Hold:1|MPos:0.000,-10.000,5.000|Bf:15,128|Ln:99999|FS:500,8000|Pn:XYZPDHRS"
        b"|WCO:0.000,1.551,5.664>\r\n"
    )
    [s] = parse(line)
    assert isinstance(s, Status)
    assert s.state == "Hold" and s.substate == 1
    assert s.mpos == (0.0, -10.0, 5.0)
    assert s.wpos == pytest.approx((0.0, -11.551, -0.664))
    assert (s.feed, s.spindle, s.pins) == (500.0, 8000.0, "XYZPDHRS")
    assert s.fields["Bf"] == "15,128" and s.fields["Ln"] == "99999"


def test_status_wpos_uses_remembered_wco() -> None:
    # $10=0: WPos reported; WCO comes only every 10-30 reports (interface.md)
    p = GrblParser()
    p.feed(b"<Idle|WPos:-2.500,0.000,11.000|F:0|WCO:0.000,1.551,5.664>\r\n")
    [s] = p.feed(b"<Run|WPos:-2.500,0.000,12.000|F:500|Ov:100,100,100|A:SFM>\r\n")
    assert isinstance(s, Status)
    assert s.wpos == (-2.5, 0.0, 12.0)
    assert s.z == pytest.approx(17.664)
    assert s.feed == 500.0 and s.spindle is None


@pytest.mark.parametrize("state", ["Idle", "Run", "Jog", "Alarm", "Check", "Home", "Sleep"])
def test_every_documented_state(state: str) -> None:
    [s] = parse(f"<{state}|MPos:1.000,2.000,3.000|FS:0,0>\r\n".encode())
    assert isinstance(s, Status) and s.state == state


@pytest.mark.parametrize(
    "bad",
    [
        b"<Flying|MPos:0,0,0>",
        b"<Idle|MPos:0,zero,0>",
        b"<Idle|FS:0,0>",
        b"<Hold:x|MPos:0,0,0>",
        b"<Idle|MPos>",
        b"error:",
        b"ALARM:x",
        b"okay",
    ],
)
def test_malformed_lines_are_unknown_not_errors(bad: bytes) -> None:
    assert parse(bad + b"\r\n") == [Unknown(bad)]


def test_byte_at_a_time_framing() -> None:
    data = b"\r\nGrbl 1.1h ['$' for help]\r\nok\r\n<Jog|MPos:0.000,0.000,-1.250|FS:1380,0>\r\n"
    p = GrblParser()
    events = [e for i in range(len(data)) for e in p.feed(data[i : i + 1])]
    assert events == parse(data)


def test_runaway_line_is_cut_and_framing_recovers() -> None:
    p = GrblParser()
    events = p.feed(b"\xaa" * 5000)
    assert len(events) == 1 and isinstance(events[0], Unknown)
    assert p.feed(b"\xaa tail\r\nok\r\n") == [Ok()]


def test_realtime_bytes() -> None:
    # realtime_cmds.md / the hardware notes
    assert codec.STATUS_QUERY == b"?"
    assert codec.FEED_HOLD == b"!"
    assert codec.CYCLE_START == b"~"
    assert codec.SOFT_RESET == b"\x18"
    assert codec.JOG_CANCEL == b"\x85"


def test_command_encoding_exact_bytes() -> None:
    assert codec.encode_line(codec.move_line(-12.5, 1380)) == b"G90 G21 G53 G1 Z-12.500 F1380.000\n"
    assert codec.encode_line(codec.jog_line(-0.0004, 600)) == b"$J=G53 G90 G21 Z0.000 F600.000\n"
    assert codec.encode_line(codec.dwell_line(0.01)) == b"G4 P0.010\n"
    assert codec.encode_line("$X") == b"$X\n"


@pytest.mark.parametrize("line", ["G1 Z1\nG1 Z2", "$X\r", "M3?", "G1 Z1 ~", "Zé", "G1" + " " * 90])
def test_encoder_refuses_lines_that_break_the_protocol(line: str) -> None:
    with pytest.raises(codec.CommandError):
        codec.encode_line(line)


def test_encoder_refuses_bad_numbers() -> None:
    with pytest.raises(codec.CommandError):
        codec.move_line(float("nan"), 100)
    with pytest.raises(codec.CommandError):
        codec.jog_line(1.0, 0)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=12))
def test_parser_never_raises_on_random_bytes(chunks: list[bytes]) -> None:
    p = GrblParser()
    for c in chunks:
        for ev in p.feed(c):
            assert ev is not None


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.sampled_from(
            [
                b"ok\r\n",
                b"error:20\r\n",
                b"ALARM:1\r\n",
                b"<Idle|MPos:0.000,0.000,-3.000|FS:0,0>\r\n",
                b"[MSG:Pgm End]\r\n",
                b"\r\nGrbl 1.1h ['$' for help]\r\n",
                b"\xff\x00junk\r\n",
            ]
        ),
        max_size=20,
    ),
    st.integers(min_value=1, max_value=17),
)
def test_chunking_never_changes_the_events(lines: list[bytes], step: int) -> None:
    data = b"".join(lines)
    p = GrblParser()
    chunked = [e for i in range(0, len(data), step) for e in p.feed(data[i : i + step])]
    assert chunked == parse(data)
