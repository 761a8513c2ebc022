"""Hypothesis strategies for MAVLink input: any message of the common dialect with random
field values (NaN and infinities included), packed by any system/component."""

from __future__ import annotations

from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

MESSAGE_CLASSES = sorted(mavlink2.mavlink_map.values(), key=lambda c: c.msgname)
INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}
# Types the adapter folds into its state (telemetry.py, offboard.py).
CONSUMED = {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "ESTIMATOR_STATUS", "SYS_STATUS",
            "HOME_POSITION", "STATUSTEXT", "COMMAND_ACK"}


def _scalar(field_type: str) -> st.SearchStrategy[object]:
    if field_type in INT_RANGES:
        lo, hi = INT_RANGES[field_type]
        return st.integers(lo, hi)
    if field_type == "float":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    return st.floats(allow_nan=True, allow_infinity=True)  # double


def _field(field_type: str, length: int) -> st.SearchStrategy[object]:
    if field_type == "char":
        return st.binary(max_size=max(length, 1))
    if length:
        return st.lists(_scalar(field_type), min_size=length, max_size=length)
    return _scalar(field_type)


@st.composite
def messages(draw: st.DrawFn, classes: list[type] | None = None) -> mavlink2.MAVLink_message:
    """A message of one of `classes` (default: every message of the dialect)."""
    cls = draw(st.sampled_from(classes or MESSAGE_CLASSES))
    # fieldtypes follow fieldnames (the constructor's order), array_lengths the wire order.
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = [draw(_field(t, lengths[name]))
              for name, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
    return cls(*values)


def pack(msg: mavlink2.MAVLink_message, system: int, component: int) -> bytes:
    return bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)))


ANY_ID = st.integers(0, 255)


@st.composite
def packed(draw: st.DrawFn, classes: list[type] | None = None,
           systems: st.SearchStrategy[int] = ANY_ID,
           components: st.SearchStrategy[int] = ANY_ID) -> bytes:
    """One datagram: a valid message, sometimes with a corrupted byte (a CRC error)."""
    data = bytearray(pack(draw(messages(classes)), draw(systems), draw(components)))
    if draw(st.booleans()) and len(data) > 12:
        i = draw(st.integers(10, len(data) - 1))
        data[i] ^= draw(st.integers(1, 255))
    return bytes(data)


def not_consumed() -> list[type]:
    return [c for c in MESSAGE_CLASSES if c.msgname not in CONSUMED]
