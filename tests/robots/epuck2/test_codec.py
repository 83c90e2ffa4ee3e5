"""E-puck2 codec against byte vectors from the protocol facts (shared/hardware/epuck2.md)."""

from __future__ import annotations

import contextlib
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.robots.epuck2 import codec
from rig.robots.epuck2.codec import (
    Actuators,
    GetBattery,
    GetProximity,
    GetSpeeds,
    GetSteps,
    ProtocolError,
    SensorBlock,
    SetActuators,
    SetSpeeds,
    WifiReplyParser,
)
from rig.robots.epuck2.emulator import VERSION_REPLY, Epuck2Model, SercomMachine, WifiMachine


def test_opcodes_are_negated_letters():
    table = {"D": 0xBC, "E": 0xBB, "P": 0xB0, "Q": 0xAF, "N": 0xB2, "b": 0x9E}
    for letter, opcode in table.items():
        assert codec.binary_command(letter) == opcode
    assert codec.GET_ALL_SENSORS == 0xF8 and codec.SET_ALL_ACTUATORS == 0xF7


def test_documented_chain_sets_speeds_and_reads_steps():
    chain = [SetSpeeds(500, -300), GetSteps()]
    assert codec.encode_chain(chain) == bytes.fromhex("BC f4 01 d4 fe AF 00")
    assert codec.chain_reply_size(chain) == 4
    (steps,) = codec.decode_chain_reply(chain, bytes.fromhex("10 27 f0 d8"))
    assert (steps.left, steps.right) == (10000, -10000)


def test_chain_reply_of_several_readers_splits_in_order():
    chain = [SetSpeeds(0, 0), GetSteps(), GetProximity(), GetBattery(), GetSpeeds()]
    raw = (
        bytes.fromhex("ff 7f 00 80")  # steps 32767, -32768
        + struct.pack("<8H", *range(100, 108))
        + bytes.fromhex("48 0d")  # battery raw 3400
        + bytes(4)
    )
    steps, prox, batt, speeds = codec.decode_chain_reply(chain, raw)
    assert (steps.left, steps.right) == (32767, -32768)
    assert prox.values == tuple(range(100, 108))
    assert batt.raw == 3400 and batt.volts == pytest.approx(3400 / 819.2)
    assert (speeds.left, speeds.right) == (0, 0)
    with pytest.raises(ProtocolError, match="expected 26"):
        codec.decode_chain_reply(chain, raw[:-1])


def test_speeds_outside_int16_are_refused_by_the_encoder():
    with pytest.raises(ValueError, match="int16"):
        SetSpeeds(40000, 0).encode()


def test_actuator_block_layout():
    block = Actuators(left=500, right=-300, calibrate_ir=True, leds=0b100001, sound=0x20)
    raw = block.encode()
    assert len(raw) == 19
    assert raw[0] == 0x01  # calibrate; obstacle avoidance (bit1) stays 0
    assert raw[1:5] == bytes.fromhex("f4 01 d4 fe")
    assert raw[5] == 0b100001 and raw[6:18] == bytes(12) and raw[18] == 0x20
    assert Actuators.decode(raw) == block
    assert SetActuators(block).encode()[0] == 0xF7
    assert Actuators(steps_mode=True).encode()[0] == 0x04
    with pytest.raises(ValueError, match="obstacle avoidance"):
        Actuators(obstacle_avoidance=True).encode()
    with pytest.raises(ValueError, match=r"0\.\.100"):
        Actuators(rgb=(101,) + (0,) * 11).encode()


def test_wifi_packet_layout():
    pkt = codec.encode_wifi_packet(Actuators(left=500, right=-300), sensors=True)
    assert len(pkt) == 21 and pkt[0] == 0x80 and pkt[1] == 0x02
    assert pkt[2:] == Actuators(left=500, right=-300).encode()
    assert codec.encode_wifi_packet(Actuators(), sensors=False, image=True)[1] == 0x01
    decoded = codec.decode_wifi_packet(pkt)
    assert decoded.sensors and not decoded.image and decoded.block.left == 500


def _hand_sensor_block(wifi: bool) -> bytes:
    raw = bytearray(104 if wifi else 103)
    struct.pack_into("<8H", raw, 37, *range(1, 9))  # proximity at 37..52
    struct.pack_into("<hh", raw, 79, -2, 300)  # steps at 79..82
    struct.pack_into("<H", raw, 83, 3277)  # battery at 83..84
    raw[36] = 0xFE  # temperature int8 = -2
    raw[89] = 15  # selector
    if wifi:
        raw[102] = 1  # button
    return bytes(raw)


@pytest.mark.parametrize("wifi", [False, True])
def test_sensor_block_offsets(wifi):
    b = SensorBlock.decode(_hand_sensor_block(wifi))
    assert b.proximity == tuple(range(1, 9))
    assert (b.steps.left, b.steps.right) == (-2, 300)
    assert b.battery_raw == 3277 and b.battery_volts == pytest.approx(4.0, abs=0.001)
    assert b.temperature == -2 and b.selector == 15
    assert b.button == (1 if wifi else None)
    assert b.encode(wifi) == _hand_sensor_block(wifi)
    with pytest.raises(ProtocolError, match="sensor block of 50 bytes"):
        SensorBlock.decode(bytes(50))


def test_wifi_reply_stream_byte_by_byte_with_garbage():
    stream = (
        b"\x03"
        + b"\x02"
        + _hand_sensor_block(wifi=True)
        + b"\xaa\x55"  # noise
        + b"\x03"
    )
    parser = WifiReplyParser()
    events = []
    for i in range(len(stream)):
        events += parser.feed(stream[i : i + 1])
    replies = [e for e in events if not isinstance(e, codec.Garbage)]
    assert [type(e).__name__ for e in replies] == ["AckReply", "SensorsReply", "AckReply"]
    assert replies[1].block.steps.right == 300
    assert b"".join(e.data for e in events if isinstance(e, codec.Garbage)) == b"\xaa\x55"


def test_wifi_parser_treats_image_header_as_garbage_unless_images_were_asked_for():
    assert type(WifiReplyParser().feed(b"\x01")[0]).__name__ == "Garbage"
    p = WifiReplyParser(expect_images=True)
    assert p.feed(b"\x01" + bytes(100)) == [] and p.pending() == 101
    (img,) = p.feed(bytes(codec.IMAGE_BYTES - 100))
    assert len(img.rgb565) == 160 * 120 * 2


def test_ascii_commands_and_replies():
    assert codec.encode_ascii("D", 500, -300) == b"D,500,-300\r"
    assert codec.encode_ascii("V") == b"V\r"
    assert codec.parse_ascii_reply(b"q,12,-4\r\n") == ("q", ["12", "-4"])
    with pytest.raises(ProtocolError, match="does not know"):
        codec.parse_ascii_reply(codec.UNKNOWN_COMMAND)


def test_emulator_machine_answers_the_documented_chain():
    m = SercomMachine(Epuck2Model(now=lambda: 0.0))
    assert m.feed(bytes.fromhex("BC f4 01 d4 fe AF 00")) == bytes(4)  # steps still 0
    assert (m.model.left, m.model.right) == (500, -300)
    assert m.feed(bytes.fromhex("BB 00")) == bytes.fromhex("f4 01 d4 fe")
    assert m.feed(b"\rV\r") == VERSION_REPLY
    assert m.feed(b"X\r") == codec.UNKNOWN_COMMAND
    assert m.feed(b"D,2000,-2000\r") == b"d\r\n" and m.model.left == 1100  # firmware clamp


# --- parsers never crash on random bytes ----------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_wifi_reply_parser_never_crashes(chunks):
    p = WifiReplyParser()
    total = 0
    for c in chunks:
        for ev in p.feed(c):
            total += 1
            assert type(ev).__name__ in {"AckReply", "SensorsReply", "Garbage"}
    assert p.pending() <= 1 + codec.SENSOR_BLOCK_WIFI


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_emulator_machines_never_crash(data):
    model = Epuck2Model(now=lambda: 0.0)
    SercomMachine(model).feed(data)
    WifiMachine(model).packets(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=19, max_size=19), st.binary(max_size=120))
def test_decoders_raise_only_protocol_errors(block, blob):
    Actuators.decode(block)
    for decode in (SensorBlock.decode, codec.decode_wifi_packet):
        with contextlib.suppress(ProtocolError):
            decode(blob)
    with contextlib.suppress(ProtocolError):
        codec.decode_chain_reply([GetSteps(), GetBattery()], blob)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=60))
def test_resync_bytes_recover_the_robot_from_any_half_command(prefix):
    """Whatever a dead program left half-sent, RESYNC + V\\r gets a version reply."""
    m = SercomMachine(Epuck2Model(now=lambda: 0.0))
    m.feed(prefix)
    assert m.feed(codec.RESYNC + b"V\r").endswith(VERSION_REPLY)
