"""Encoding of bus messages: msgpack on the bus, JSON for browsers and logs.

Decoders are built once per message type (msgspec caches the schema); decoding validates and turns
any failure into ``CodecError`` naming the type and the offending field.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import Any, TypeVar

import msgspec

from core.errors import UserError

T = TypeVar("T")

_msgpack_encoder = msgspec.msgpack.Encoder()
_json_encoder = msgspec.json.Encoder()


class CodecError(UserError):
    """A payload that does not decode to the expected message."""


@cache
def _msgpack_decoder(kind: type) -> msgspec.msgpack.Decoder:
    return msgspec.msgpack.Decoder(kind)


@cache
def _json_decoder(kind: type) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(kind)


def encode(msg: Any) -> bytes:
    """Message → msgpack bytes for the bus."""
    return _msgpack_encoder.encode(msg)


def decode(kind: type[T], data: bytes | bytearray | memoryview) -> T:
    """msgpack bytes → message of type ``kind``; raises CodecError on any invalid payload."""
    return decoder(kind)(data)


@cache
def decoder(kind: type[T]) -> Callable[[bytes | bytearray | memoryview], T]:
    """``decode`` of one message type as one call (a bus inbox keeps it: it decodes every
    payload it is offered)."""
    decode_msgpack = _msgpack_decoder(kind).decode
    name = kind.__name__

    def decode_kind(data: bytes | bytearray | memoryview) -> T:
        try:
            return decode_msgpack(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise CodecError(f"cannot decode {name}: {exc}") from None

    return decode_kind


def to_json(msg: Any) -> bytes:
    """Message → JSON bytes (browser, logs)."""
    return _json_encoder.encode(msg)


def from_json(kind: type[T], data: bytes | str) -> T:
    """JSON → message of type ``kind``; raises CodecError on any invalid payload."""
    try:
        return _json_decoder(kind).decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise CodecError(f"cannot decode {kind.__name__} from JSON: {exc}") from None
