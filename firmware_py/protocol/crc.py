"""CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF), table driven.

The setpoint CRC covers the frame's arbitration ID too, so a frame that reaches the wrong
joint fails its check (the AUTOSAR E2E idea, in one byte).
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


def crc8(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data``; the check value of b"123456789" is 0x4B."""
    crc = init
    for b in data:
        crc = _TABLE[crc ^ b]
    return crc ^ 0xFF


def setpoint_crc(arbitration_id: int, body: bytes | bytearray) -> int:
    """CRC of a setpoint: the 2-byte little-endian ID, then the body bytes before the CRC."""
    crc = 0xFF
    for b in (arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF, *body):
        crc = _TABLE[crc ^ b]
    return crc ^ 0xFF
