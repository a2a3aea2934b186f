"""A protobuf wire codec written from the encoding rules alone, for test clients that must not share
the project's generated code: varints, zigzag, fixed32/fixed64 and length-delimited fields.

Encoding: ``field(number, value)`` picks the wire type from the Python type (int → varint,
``F32(x)`` → fixed32 float, ``F64(x)`` → fixed64 double, bytes/str → length-delimited, a list of
parts → an embedded message). Decoding: ``parse(data)`` → {number: [value, ...]} with ints for
varints, bytes for length-delimited fields and floats/doubles for the fixed types.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

VARINT, FIXED64, LEN, FIXED32 = 0, 1, 2, 5


@dataclass(frozen=True)
class F32:
    value: float


@dataclass(frozen=True)
class F64:
    value: float


def varint(n: int) -> bytes:
    if n < 0:
        n += 1 << 64          # negative int32/int64 go out as ten-byte two's complement
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def zigzag(n: int) -> int:
    return (n << 1) ^ (n >> 63)


def field(number: int, value) -> bytes:
    """One field; a list/tuple value is an embedded message made of the given parts."""
    if isinstance(value, bool | int):
        return varint(number << 3 | VARINT) + varint(int(value))
    if isinstance(value, F32):
        return varint(number << 3 | FIXED32) + struct.pack("<f", value.value)
    if isinstance(value, F64):
        return varint(number << 3 | FIXED64) + struct.pack("<d", value.value)
    if isinstance(value, list | tuple):
        value = b"".join(value)
    if isinstance(value, str):
        value = value.encode()
    return varint(number << 3 | LEN) + varint(len(value)) + bytes(value)


def _read_varint(data: bytes, i: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        if i >= len(data) or shift > 63:
            raise ValueError("truncated or overlong varint")
        b = data[i]
        i += 1
        n |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return n, i


def parse(data: bytes) -> dict[int, list]:
    """Every field of one message by number, in wire order (see the module docstring)."""
    out: dict[int, list] = {}
    i = 0
    while i < len(data):
        key, i = _read_varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == VARINT:
            value, i = _read_varint(data, i)
        elif wire == FIXED32:
            (value,), i = struct.unpack_from("<f", data, i), i + 4
        elif wire == FIXED64:
            (value,), i = struct.unpack_from("<d", data, i), i + 8
        elif wire == LEN:
            size, i = _read_varint(data, i)
            value, i = bytes(data[i:i + size]), i + size
            if i > len(data):
                raise ValueError("truncated length-delimited field")
        else:
            raise ValueError(f"wire type {wire} not used by these protocols")
        out.setdefault(number, []).append(value)
    return out


def one(fields: dict[int, list], number: int, default=None):
    """The last value of a field (protobuf's rule for a repeated scalar read as singular)."""
    values = fields.get(number)
    return values[-1] if values else default
