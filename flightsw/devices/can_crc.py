"""CRC-8/SAE-J1850 of the pitch-axis ICD: byte 7 of every CAN frame.

The CRC covers the 11-bit identifier as two bytes, little-endian, then data
bytes 0..6 (icd.md, "CAN bus"). Parameters: polynomial 0x1D, init 0xFF,
xorout 0xFF, not reflected, the reveng catalogue's CRC-8/SAE-J1850.

The table and the seed are public for the per-frame paths of the codec and
the receiver, which run the CRC loop inline instead of calling
:func:`frame_crc` (a call and its checks cost more than the seven table
lookups).
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["CRC_TABLE", "CRC_XOROUT", "crc8_sae_j1850", "crc_seed", "frame_crc"]

_CRC_POLY = 0x1D
_CRC_INIT = 0xFF
#: Final XOR of CRC-8/SAE-J1850; the per-frame paths apply it to the register.
CRC_XOROUT = 0xFF


def _crc_table(poly: int) -> tuple[int, ...]:
    """CRC of every single byte, MSB first (not reflected)."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: Register after one byte, for every register ^ byte: ``crc = CRC_TABLE[crc ^ byte]``.
CRC_TABLE = _crc_table(_CRC_POLY)


def crc8_sae_j1850(data: bytes | bytearray | Iterable[int]) -> int:
    """CRC-8/SAE-J1850 of ``data``.

    Parameters
    ----------
    data : bytes-like or iterable of int
        The bytes, each 0..255.

    Returns
    -------
    int
        The CRC, 0..255. ``crc8_sae_j1850(b"123456789") == 0x4B``.
    """
    table = CRC_TABLE
    crc = _CRC_INIT
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC_XOROUT


def crc_seed(arbitration_id: int) -> int:
    """The CRC register after the two identifier bytes, before xorout.

    Every frame of one identifier starts from the same register, so the
    codec and the receiver compute it once per message.

    Parameters
    ----------
    arbitration_id : int
        11-bit CAN identifier.

    Returns
    -------
    int
        The register to run data bytes 0..6 through.
    """
    crc = CRC_TABLE[_CRC_INIT ^ (arbitration_id & 0xFF)]
    return CRC_TABLE[crc ^ (arbitration_id >> 8)]


def frame_crc(arbitration_id: int, data: bytes | bytearray) -> int:
    """The ICD frame CRC: over the 11-bit id (2 bytes LE) and data bytes 0..6.

    Parameters
    ----------
    arbitration_id : int
        11-bit CAN identifier.
    data : bytes-like
        At least 7 bytes; bytes from index 7 on are ignored.

    Returns
    -------
    int
        The value byte 7 of the frame must hold.

    Raises
    ------
    ValueError
        Not an 11-bit identifier, or fewer than 7 data bytes.
    """
    if not 0 <= arbitration_id <= 0x7FF:
        raise ValueError(f"arbitration_id {arbitration_id:#x} is not an 11-bit identifier")
    if len(data) < 7:
        raise ValueError(f"frame CRC needs data bytes 0..6, got {len(data)} bytes")
    table = CRC_TABLE
    crc = crc_seed(arbitration_id)
    for i in range(7):
        crc = table[crc ^ data[i]]
    return crc ^ CRC_XOROUT
