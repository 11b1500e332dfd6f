"""CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF), table driven.

A frame's CRC (setpoints, encoder and current feedback: every DBC message with a ``crc``
signal in its last byte) covers the arbitration ID too, so a frame that reaches the wrong
joint, or random bytes on a feedback ID, fail the check (the AUTOSAR E2E idea, in one byte).
"""

from __future__ import annotations


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()
CRC8_TABLE = _TABLE  # for code that unrolls the CRC (the compiled ingest)


def crc8(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data``; the check value of b"123456789" is 0x4B."""
    crc = init
    for b in data:
        crc = _TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_crc(arbitration_id: int, body: bytes | bytearray) -> int:
    """CRC of a frame: the 2-byte little-endian ID, then the body bytes before the CRC."""
    crc = 0xFF
    for b in (arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF, *body):
        crc = _TABLE[crc ^ b]
    return crc ^ 0xFF


def id_crc_state(arbitration_id: int) -> int:
    """The CRC register after a frame's two ID bytes: the same for every frame of an ID, so
    hot paths compute it once and continue with ``crc_from``."""
    return _TABLE[_TABLE[0xFF ^ (arbitration_id & 0xFF)] ^ ((arbitration_id >> 8) & 0xFF)]


def crc_from(state: int, body: bytes | bytearray) -> int:
    """``frame_crc`` continued from ``id_crc_state(arbitration_id)`` over the body."""
    for b in body:
        state = _TABLE[state ^ b]
    return state ^ 0xFF


setpoint_crc = frame_crc  # the setpoints' CRC is the frame CRC (the name older code uses)
