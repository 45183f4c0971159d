"""Laser tracker codecs without I/O: the ASCII line protocol and the emScon TPI subset,
including truncated, fragmented, malformed and oversized input."""

from __future__ import annotations

import math
import struct

import pytest

from photopose.drivers import emscon
from photopose.drivers.tracker import (
    MAX_LINE,
    NEED_MORE,
    ErrorReply,
    LineDecoder,
    Malformed,
    Reply,
    TrackerEvent,
    TrackerPoint,
    decode_frame,
    encode_line,
    format_point,
    parse_reply,
)


def _all(decoder):
    out = []
    while (m := decoder.next()) is not NEED_MORE:
        out.append(m)
    return out


def test_checksum_is_the_xor_of_the_body():
    # P^I^N^G = 0x50^0x49^0x4E^0x47 = 0x10
    assert encode_line(["PING"]) == b"PING*10\n"
    assert decode_frame(b"PING*10") == ("PING",)
    assert decode_frame(b"PING*10\r") == ("PING",)  # CR LF tolerated


def test_point_round_trip_and_byte_by_byte_fragments():
    p = TrackerPoint("CP1", 1234.5678, -0.0001, 987654.3210, (0.021, 0.022, 0.023), "ok", 42, device_time_s=12.5)
    line = encode_line(format_point("PT", p))
    d = LineDecoder()
    for b in line[:-1]:
        d.feed(bytes([b]))
        assert d.next() is NEED_MORE
    d.feed(line[-1:])
    got = parse_reply(d.next())
    assert got == p
    st = parse_reply(decode_frame(encode_line(format_point("ST", p))[:-1]))
    assert st.streamed and st.xyz == p.xyz


def test_replies_events_and_errors_parse():
    assert parse_reply(("PONG",)) == Reply("PONG")
    assert parse_reply(("OK", "STREAM")) == Reply("OK", ("STREAM",))
    assert parse_reply(("ERR", "3", "no target")) == ErrorReply(3, "no target")
    ev = parse_reply(("EV", "7", "1.5", "BEAM_BROKEN"))
    assert isinstance(ev, TrackerEvent) and ev.kind == "beam_broken" and ev.seq == 7
    assert parse_reply(("EV", "8", "1.6", "REACQUIRED")).kind == "target_reacquired"


@pytest.mark.parametrize("line, reason", [
    (b"PING*11", "checksum mismatch"),
    (b"PING", "no '*XX' checksum"),
    (b"PING*1", "no '*XX' checksum"),
    (b"PING*ZZ", "not two hex digits"),
    (b"PI\x01NG*" + b"%02X" % (ord("P") ^ ord("I") ^ 1 ^ ord("N") ^ ord("G")), "non-printable"),
    (b"*00", "empty line"),
])
def test_malformed_frames_are_reported(line, reason):
    m = decode_frame(line)
    assert isinstance(m, Malformed) and reason in m.reason


@pytest.mark.parametrize("fields, reason", [
    (("PT", "1", "A", "0", "1", "2", "3", "0.1", "0.1", "0.1"), "needs 10 fields"),
    (("PT", "1", "A", "0", "1", "x", "3", "0.1", "0.1", "0.1", "OK"), "could not convert"),
    (("PT", "1", "A", "0", "nan", "2", "3", "0.1", "0.1", "0.1", "OK"), "not finite"),
    (("PT", "1", "A", "0", "1", "2", "3", "-0.1", "0.1", "0.1", "OK"), "negative sigma"),
    (("PT", "1", "A", "0", "1", "2", "3", "0.1", "0.1", "0.1", "MAYBE"), "unknown status"),
    (("PT", "one", "A", "0", "1", "2", "3", "0.1", "0.1", "0.1", "OK"), "invalid literal"),
    (("EV", "1", "0", "SNEEZE"), "unknown event"),
    (("ERR",), "without a code"),
    (("HELLO",), "unknown message"),
])
def test_bad_fields_make_the_whole_line_malformed(fields, reason):
    m = parse_reply(fields)
    assert isinstance(m, Malformed) and reason in m.reason, m


def test_oversized_line_is_reported_once_and_the_decoder_resynchronises():
    d = LineDecoder()
    d.feed(b"PT," + b"9" * (MAX_LINE - 3))
    m = d.next()
    assert isinstance(m, Malformed) and "oversized" in m.reason
    d.feed(b"9" * 500)  # still the same line
    assert d.next() is NEED_MORE
    d.feed(b"999\n" + encode_line(["PONG"]))
    assert _all(d) == [("PONG",)]
    # a long line arriving whole, newline included
    d.feed(b"X" * (MAX_LINE + 5) + b"\n" + encode_line(["PONG"]))
    out = _all(d)
    assert isinstance(out[0], Malformed) and "oversized" in out[0].reason and out[1] == ("PONG",)
    # the longest line allowed
    body = "OK," + "A" * (MAX_LINE - 7)
    assert len(encode_line([body])) == MAX_LINE
    d.feed(encode_line([body]))
    assert _all(d) == [tuple(body.split(","))]


def test_truncated_line_then_more_data():
    d = LineDecoder()
    good = encode_line(["PONG"])
    d.feed(b"PT,5,P,1.0,10\n" + good[:3])  # a line cut short by the sender, then a fragment
    out = _all(d)
    assert len(out) == 1 and isinstance(out[0], Malformed)
    d.feed(good[3:])
    assert _all(d) == [("PONG",)]


def test_encode_refuses_what_it_cannot_frame():
    for bad in (["A*B"], ["A\nB"], ["A" * MAX_LINE]):
        with pytest.raises(ValueError):
            encode_line(bad)


# --- emScon -------------------------------------------------------------------------------

def test_emscon_command_packets_have_the_header_layout():
    # PacketHeaderT {lPacketSize, type=ES_DT_Command 0}, then ES_Command
    assert emscon.encode_initialize() == bytes.fromhex("0c000000" "00000000" "07000000")
    assert emscon.encode_start_measurement() == bytes.fromhex("0c000000" "00000000" "31000000")
    units = emscon.encode_set_units()
    assert len(units) == 32 and units[:12] == bytes.fromhex("20000000" "00000000" "05000000")
    assert struct.unpack("<5i", units[12:]) == (1, 1, 0, 0, 0)  # mm, degree, Celsius, mbar, %RH


def _hand_packed_result(status=0):
    # ReturnDataT {size, ES_DT_SingleMeasResult=2, status}, measMode, bIsTryMode, 17 doubles
    doubles = [1500.25, -20.5, 300.125, 0.011, 0.012, 0.013, 0.021] + [0.0] * 7 + [21.5, 1010.0, 40.0]
    return struct.pack("<5i17d", 156, 2, status, 0, 0, *doubles)


def test_emscon_single_result_decodes_from_hand_packed_bytes():
    msg, used = emscon.decode(_hand_packed_result())
    assert used == 156
    assert (msg.x, msg.y, msg.z) == (1500.25, -20.5, 300.125)
    assert msg.std == (0.011, 0.012, 0.013) and msg.std_total == 0.021
    assert (msg.temperature, msg.pressure, msg.humidity) == (21.5, 1010.0, 40.0)
    again = emscon.encode_single_result(msg)
    assert emscon.decode(again)[0] == msg


def test_emscon_replies_errors_and_status_changes():
    assert emscon.decode(struct.pack("<4i", 16, 0, 49, 0))[0] == emscon.CommandReply(49, 0)
    assert emscon.decode(struct.pack("<4i", 16, 1, 49, 10004))[0] == emscon.ErrorResponse(49, 10004)
    assert emscon.decode(struct.pack("<3i", 12, 8, 25))[0] == emscon.StatusChange(25)
    assert emscon.status_text(10004) == "MeasurementStatusNotReady (10004)"


def test_emscon_truncated_fragmented_oversized_and_unknown_packets():
    packet = _hand_packed_result()
    assert emscon.decode(packet[:5]) == (NEED_MORE, 0)  # header incomplete
    assert emscon.decode(packet[:100]) == (NEED_MORE, 0)  # body incomplete
    d = emscon.PacketDecoder()
    for i in range(0, len(packet), 7):
        assert d.next() is NEED_MORE
        d.feed(packet[i : i + 7])
    assert isinstance(d.next(), emscon.SingleMeasResult)
    m, used = emscon.decode(struct.pack("<2i", 10**6, 2) + bytes(8))
    assert isinstance(m, Malformed) and m.reason.startswith("fatal:") and used == 16
    m, used = emscon.decode(struct.pack("<2i", 4, 2))
    assert isinstance(m, Malformed) and m.reason.startswith("fatal:")
    m, used = emscon.decode(struct.pack("<2i", 100, 2) + bytes(92))  # a result of the wrong size
    assert isinstance(m, Malformed) and "expected 156" in m.reason and used == 100
    m, used = emscon.decode(struct.pack("<2i", 36, 7) + bytes(28))  # ReflectorPosResultT: not in the subset
    assert m == emscon.UnknownPacket(7, 36) and used == 36
    bad = bytearray(packet)
    bad[20:28] = struct.pack("<d", math.inf)
    assert isinstance(emscon.decode(bytes(bad))[0], Malformed)


def test_emscon_commands_decode_on_the_server_side():
    d = emscon.PacketDecoder(from_client=True)
    d.feed(emscon.encode_set_units() + emscon.encode_initialize())
    assert d.next() == emscon.CommandPacket(5, (1, 1, 0, 0, 0))
    assert d.next() == emscon.CommandPacket(7)
    assert d.next() is NEED_MORE


def test_the_protocol_document_example_is_valid():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "tracker-protocol.md").read_text()
    example = doc.split("## Example", 1)[1].split("```")[1]
    lines = example.strip().splitlines()
    assert len(lines) == 8
    for ln in lines:
        fields = decode_frame(ln[2:].encode())
        assert isinstance(fields, tuple), (ln, fields)
        if ln.startswith("<"):  # bridge to client
            assert not isinstance(parse_reply(fields), Malformed), ln
