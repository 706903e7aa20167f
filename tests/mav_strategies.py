"""Hypothesis strategies for MAVLink messages of the project's dialect: any value each field's
wire type can carry (NaN and infinities in floats, any bytes in strings), packed by a
stranger's MAVLink object and parsed back, so a handler sees what would come off the wire."""

from __future__ import annotations

from typing import Any

from hypothesis import strategies as st

from hil.mavlink import mavlink

_INTS = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _scalar(wire_type: str) -> st.SearchStrategy[Any]:
    if wire_type == "float":
        return st.floats(width=32)
    if wire_type == "double":
        return st.floats()
    low, high = _INTS[wire_type]
    # Edges and small values are where handlers break; the rest of the range too.
    return st.one_of(
        st.sampled_from(sorted({low, high, 0, 1, min(high, 255)})), st.integers(low, high)
    )


def field_values(cls: type[mavlink.MAVLink_message]) -> st.SearchStrategy[list[Any]]:
    """A value for each of ``cls``'s fields, in constructor order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    parts = []
    for name, wire_type in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = lengths[name]
        if wire_type == "char":
            parts.append(st.binary(max_size=max(length, 1)))
        elif length:
            parts.append(st.lists(_scalar(wire_type), min_size=length, max_size=length))
        else:
            parts.append(_scalar(wire_type))
    return st.tuples(*parts).map(list)


@st.composite
def wire_message(
    draw: st.DrawFn, classes: list[type[mavlink.MAVLink_message]], system: int | None = None
) -> mavlink.MAVLink_message:
    """One message of one of ``classes`` as a receiver parses it off the wire."""
    cls = draw(st.sampled_from(classes))
    sender = mavlink.MAVLink(
        None,
        srcSystem=draw(st.integers(1, 255)) if system is None else system,
        srcComponent=draw(st.integers(0, 255)),
    )
    sender.seq = draw(st.integers(0, 255))
    packet = cls(*draw(field_values(cls))).pack(sender)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    (msg,) = parser.parse_buffer(packet)
    assert msg.get_type() != "BAD_DATA", msg
    return msg


def classes_named(*names: str) -> list[type[mavlink.MAVLink_message]]:
    return [mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{n}")] for n in names]
