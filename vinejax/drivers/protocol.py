"""Dynamixel Protocol 2.0 packets: build, parse, CRC-16 and byte stuffing.

A packet on the wire is ``FF FF FD 00 ID LEN_L LEN_H INST PARAMS... CRC_L CRC_H`` where LEN counts
the bytes after itself (instruction, stuffed parameters, CRC). A status packet has instruction
0x55 and its first parameter is the error byte (bit 7 = hardware alert; low 7 bits = the error
number). Inside INST+PARAMS every ``FF FF FD`` is followed by an inserted ``FD`` so the header
cannot appear in the payload; the CRC is computed over the stuffed packet.

This module is pure (bytes in, bytes out) and is shared by the emulator and the tests; the arm
driver itself talks through the real ``dynamixel_sdk``.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE

# Instructions
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
FAST_SYNC_READ = 0x8A
BULK_READ = 0x92
BULK_WRITE = 0x93

# Status error byte: bit 7 alert, low 7 bits an error number
ALERT_BIT = 0x80
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7

STATUS_ERROR_NAMES = {
    ERR_RESULT_FAIL: "result fail",
    ERR_INSTRUCTION: "instruction error",
    ERR_CRC: "CRC error",
    ERR_DATA_RANGE: "data range error",
    ERR_DATA_LENGTH: "data length error",
    ERR_DATA_LIMIT: "data limit error",
    ERR_ACCESS: "access error",
}

# Hardware Error Status (address 70) bits
HW_INPUT_VOLTAGE = 0
HW_OVERHEATING = 2
HW_MOTOR_ENCODER = 3
HW_ELECTRICAL_SHOCK = 4
HW_OVERLOAD = 5

HARDWARE_ERROR_NAMES = {
    HW_INPUT_VOLTAGE: "input voltage error",
    HW_OVERHEATING: "overheating",
    HW_MOTOR_ENCODER: "motor encoder error",
    HW_ELECTRICAL_SHOCK: "electrical shock",
    HW_OVERLOAD: "overload",
}


def _crc_table(poly: int = 0x8005) -> tuple[int, ...]:
    """Byte-wise table of the MSB-first (not reflected) CRC-16 with the given polynomial."""
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of Protocol 2.0 (polynomial 0x8005, initial value 0, not reflected, no final xor)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes | bytearray) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in INST+PARAMS.

    The two bytes before the payload (LEN_L, LEN_H) never complete a header pattern in practice,
    but the rule is applied to the payload exactly as the manual states it: only patterns that lie
    wholly inside the payload count.
    """
    out = bytearray()
    for b in payload:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes | bytearray) -> bytes:
    """Remove the ``FD`` that follows each ``FF FF FD`` (the inverse of :func:`stuff`)."""
    out = bytearray()
    i = 0
    n = len(payload)
    while i < n:
        b = payload[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF and i + 1 < n and payload[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def _frame(dxl_id: int, body: bytes) -> bytes:
    """Header + ID + length + stuffed body + CRC."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"Dynamixel ID must be 0..254, got {dxl_id}")
    stuffed = stuff(body)
    length = len(stuffed) + 2
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    packet = head + stuffed
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def instruction_packet(dxl_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """An instruction packet to ``dxl_id`` (0xFE = broadcast)."""
    return _frame(dxl_id, bytes([instruction]) + bytes(params))


def status_packet(dxl_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    """A status packet from ``dxl_id`` with error byte ``error``."""
    return _frame(dxl_id, bytes([STATUS, error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """A parsed packet. For a status packet ``error`` is the error byte and ``params`` excludes it."""

    dxl_id: int
    instruction: int
    params: bytes
    error: int | None = None
    crc_ok: bool = True

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS


class PacketReader:
    """Incremental parser: feed bytes as they arrive, take complete packets out.

    Garbage before a header is skipped. A packet with a wrong CRC is still returned (with
    ``crc_ok=False``) so a servo can answer it with a CRC error as the real one does.
    """

    MAX_LENGTH = 1024

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf.extend(data)

    @property
    def pending(self) -> int:
        """Bytes received but not yet part of a complete packet."""
        return len(self._buf)

    def next_packet(self) -> Packet | None:
        """The next complete packet, or None if more bytes are needed."""
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                keep = 0
                for k in (3, 2, 1):
                    if len(buf) >= k and bytes(buf[-k:]) == HEADER[:k]:
                        keep = k
                        break
                del buf[: len(buf) - keep]
                return None
            if start:
                del buf[:start]
            if len(buf) < 7:
                return None
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > self.MAX_LENGTH:
                del buf[:1]  # not a real header; resynchronise
                continue
            total = 7 + length
            if len(buf) < total:
                return None
            raw = bytes(buf[:total])
            del buf[:total]
            return parse_packet(raw)


def parse_packet(raw: bytes) -> Packet:
    """Parse one complete packet (header included). Raises ValueError on a malformed frame."""
    if len(raw) < 10 or raw[:4] != HEADER:
        raise ValueError("not a Protocol 2.0 packet")
    length = raw[5] | (raw[6] << 8)
    if len(raw) != 7 + length:
        raise ValueError(f"length field says {length} but packet has {len(raw) - 7} bytes after it")
    crc = raw[-2] | (raw[-1] << 8)
    crc_ok = crc16(raw[:-2]) == crc
    body = unstuff(raw[7:-2])
    instruction = body[0]
    if instruction == STATUS:
        if len(body) < 2:
            raise ValueError("status packet without an error byte")
        return Packet(raw[4], STATUS, bytes(body[2:]), error=body[1], crc_ok=crc_ok)
    return Packet(raw[4], instruction, bytes(body[1:]), crc_ok=crc_ok)


def to_unsigned(value: int, size: int) -> int:
    """Two's-complement encoding of a signed value in ``size`` bytes."""
    return value & ((1 << (8 * size)) - 1)


def to_signed(value: int, size: int) -> int:
    """Signed value of a ``size``-byte unsigned register (the SDK returns 2- and 4-byte reads unsigned)."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def le_bytes(value: int, size: int) -> bytes:
    """Little-endian bytes of a (possibly negative) value in ``size`` bytes."""
    return to_unsigned(int(value), size).to_bytes(size, "little")


def le_value(data: bytes | bytearray | list[int], signed: bool = False) -> int:
    """Integer from little-endian bytes."""
    return int.from_bytes(bytes(data), "little", signed=signed)


def describe_status_error(error: int) -> str:
    """Human-readable text for a status packet's error byte (empty for 0)."""
    parts = []
    if error & ALERT_BIT:
        parts.append("hardware alert")
    code = error & 0x7F
    if code:
        parts.append(STATUS_ERROR_NAMES.get(code, f"unknown error {code}"))
    return ", ".join(parts)


def describe_hardware_error(bits: int) -> str:
    """Human-readable text for a Hardware Error Status value (address 70)."""
    names = [name for bit, name in sorted(HARDWARE_ERROR_NAMES.items()) if bits & (1 << bit)]
    return ", ".join(names) if names else "no hardware error"
