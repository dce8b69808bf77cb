"""A protobuf message's shape, read from its wire bytes before it is parsed.

Parsing costs per field, not per byte, and holds the GIL throughout, so no thread takes it off the
bridge's loop: an RGBDFrame of 60 MB of one-byte repeated entries (`executed.moved`) took a second to
parse, one of 60 MB of image bytes 30 ms (a copy). `check_shape` walks the levels a `Shape` names, at
most `max_fields` fields each, and refuses a field over its byte cap, so what is then parsed is large only
where a Shape allows bytes to be (image data). protobuf has no public reader of the wire format; this
is its varint and its four wire types, nothing more.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from paca.errors import InputError

ANY = None  # a field's cap: no cap of its own (the message's size is capped before this)


@dataclass(frozen=True)
class Shape:
    """One message: field number -> (name, largest length-delimited size or ANY, the nested Shape to walk)."""

    name: str
    fields: dict[int, tuple[str, int | None, Shape | None]] = field(default_factory=dict)
    max_fields: int = 32
    other_cap: int = 4096  # a field the Shape does not name (unknown to this version of the contract)


def _varint(data: memoryview, pos: int, end: int) -> tuple[int, int] | None:
    value = shift = 0
    while pos < end and shift < 70:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7
    return None  # truncated or overlong: not protobuf, which the parser says


def check_shape(data: bytes | memoryview, shape: Shape, where: str, start: int = 0, end: int | None = None) -> None:
    """Refuse `data` (a `shape.name` on the wire) with an InputError naming the field whose count or size is over
    its cap; return without parsing anything when every level is within them. Bytes that are not protobuf at
    all (wire type 6 or 7, a truncated varint or length) end the walk: the parser stops at them too, and names
    them."""
    view = data if isinstance(data, memoryview) else memoryview(data)
    pos, end = start, len(view) if end is None else end
    count = 0
    while pos < end:
        read = _varint(view, pos, end)
        if read is None:
            return
        tag, pos = read
        count += 1
        if count > shape.max_fields:
            raise InputError(where, f"holds more than {shape.max_fields} fields, more than any {shape.name}")
        number, kind = tag >> 3, tag & 7
        name, cap, nested = shape.fields.get(number, (f"field {number}", shape.other_cap, None))
        if kind == 0:
            if (read := _varint(view, pos, end)) is None:
                return
            pos = read[1]
        elif kind in (1, 5):
            pos += 8 if kind == 1 else 4
        elif kind == 2:
            if (read := _varint(view, pos, end)) is None or read[1] + read[0] > end:
                return
            length, pos = read
            if cap is not ANY and length > cap:
                raise InputError(f"{where}.{name}", f"is {length} bytes, more than {shape.name}.{name} can be "
                                                    f"({cap})")
            if nested is not None:
                check_shape(view, nested, f"{where}.{name}", pos, pos + length)
            pos += length
        elif kind in (3, 4):  # groups: valid protobuf, which the parser would walk field by field
            raise InputError(where, f"holds a group (wire type {kind}, field {number}): no {shape.name} has one")
        else:
            return
