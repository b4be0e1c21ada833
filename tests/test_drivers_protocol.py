"""Protocol 2.0 packets: the e-manual's test vectors, dynamixel-sdk's own CRC and byte stuffing."""

from __future__ import annotations

import pytest
from dynamixel_sdk import Protocol2PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from vinejax.drivers import protocol as P

SDK = Protocol2PacketHandler()

# Test vectors from the ROBOTIS Protocol 2.0 e-manual
PING_1 = bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")
PING_1_REPLY = bytes.fromhex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")
READ_1_132_4 = bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")


def test_manual_vectors_build():
    assert P.instruction_packet(1, P.PING) == PING_1
    assert P.status_packet(1, 0, bytes([0x06, 0x04, 0x26])) == PING_1_REPLY
    assert P.instruction_packet(1, P.READ, P.le_bytes(132, 2) + P.le_bytes(4, 2)) == READ_1_132_4


def test_manual_vectors_parse():
    ping = P.parse_packet(PING_1)
    assert (ping.dxl_id, ping.instruction, ping.params, ping.crc_ok) == (1, P.PING, b"", True)
    reply = P.parse_packet(PING_1_REPLY)
    assert reply.is_status and reply.error == 0 and reply.crc_ok
    assert P.le_value(reply.params[:2]) == 0x0406 and reply.params[2] == 0x26
    read = P.parse_packet(READ_1_132_4)
    assert P.le_value(read.params[:2]) == 132 and P.le_value(read.params[2:]) == 4


def test_crc_of_manual_vectors():
    for pkt in (PING_1, PING_1_REPLY, READ_1_132_4):
        assert P.crc16(pkt[:-2]) == pkt[-2] | (pkt[-1] << 8)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=300))
def test_crc_matches_dynamixel_sdk(data):
    assert P.crc16(data) == SDK.updateCRC(0, list(data), len(data))


def _sdk_frame(dxl_id: int, inst: int, params: bytes) -> bytes:
    """The packet dynamixel-sdk itself would put on the wire (its addStuffing + updateCRC)."""
    pkt = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, 0, 0, inst] + list(params) + [0, 0]
    n = len(params) + 3
    pkt[5], pkt[6] = n & 0xFF, n >> 8
    pkt = SDK.addStuffing(pkt)
    total = (pkt[5] | (pkt[6] << 8)) + 7
    pkt = pkt[:total]
    crc = SDK.updateCRC(0, pkt, total - 2)
    pkt[total - 2], pkt[total - 1] = crc & 0xFF, crc >> 8
    return bytes(pkt)


# parameters made mostly of FF and FD so the header pattern appears often
_tricky = st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x55]), min_size=0, max_size=40).map(bytes)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0xFE), st.sampled_from([P.WRITE, P.SYNC_WRITE, P.READ]), _tricky)
def test_stuffing_matches_dynamixel_sdk(dxl_id, inst, params):
    ours = P.instruction_packet(dxl_id, inst, params)
    assert ours == _sdk_frame(dxl_id, inst, params)
    back = P.parse_packet(ours)
    assert back.crc_ok and back.dxl_id == dxl_id and back.instruction == inst and back.params == params


def test_stuffing_inserts_fd_after_header_pattern():
    pkt = P.instruction_packet(1, P.WRITE, bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x01]))
    body = pkt[7:-2]
    assert body == bytes([P.WRITE, 0x74, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x01])
    assert pkt[5] | (pkt[6] << 8) == len(body) + 2  # LEN counts the stuffed bytes
    # the stuffed packet contains the header only at its start
    assert pkt.find(P.HEADER, 1) == -1


@settings(max_examples=200, deadline=None)
@given(_tricky)
def test_unstuff_inverts_stuff(payload):
    assert P.unstuff(P.stuff(payload)) == payload


def test_reader_skips_garbage_and_handles_split_and_joined_packets():
    stream = b"\x00\x12\xff" + PING_1 + READ_1_132_4 + PING_1_REPLY
    reader = P.PacketReader()
    got = []
    for b in stream:  # one byte at a time
        reader.feed(bytes([b]))
        while (pkt := reader.next_packet()) is not None:
            got.append(pkt)
    assert [(p.instruction, p.dxl_id) for p in got] == [(P.PING, 1), (P.READ, 1), (P.STATUS, 1)]
    assert reader.pending == 0


def test_reader_flags_a_bad_crc():
    bad = PING_1[:-2] + bytes([PING_1[-2] ^ 0x01, PING_1[-1]])
    reader = P.PacketReader()
    reader.feed(bad)
    pkt = reader.next_packet()
    assert pkt is not None and not pkt.crc_ok


def test_sdk_parses_our_status_packet_with_stuffing():
    # a status packet whose data contain FF FF FD: the SDK's removeStuffing must give our data back
    data = bytes([0xFF, 0xFF, 0xFD, 0x10])
    pkt = list(P.status_packet(3, 0, data))
    out = SDK.removeStuffing(pkt)
    n = out[5] | (out[6] << 8)
    assert bytes(out[9 : 7 + n - 2]) == data


@pytest.mark.parametrize("value,size", [(-1, 2), (-123, 2), (32767, 2), (-32768, 2), (-5, 4), (2**31 - 1, 4), (0, 4)])
def test_signed_round_trip(value, size):
    raw = P.le_value(P.le_bytes(value, size))  # what the SDK returns: unsigned
    assert raw >= 0
    assert P.to_signed(raw, size) == value
    assert P.le_value(P.le_bytes(value, size), signed=True) == value


def test_describe_errors():
    assert P.describe_status_error(0) == ""
    assert P.describe_status_error(0x80 | P.ERR_ACCESS) == "hardware alert, access error"
    assert P.describe_hardware_error(1 << P.HW_OVERLOAD) == "overload"
    assert P.describe_hardware_error((1 << P.HW_OVERHEATING) | (1 << P.HW_OVERLOAD)) == "overheating, overload"
