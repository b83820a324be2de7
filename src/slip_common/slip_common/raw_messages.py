"""Messages published as prebuilt CDR bytes: serialise once, rewrite numbers in place.

``Publisher.publish`` also takes the serialised bytes of a message; then rclpy neither converts the
Python message to C nor serialises it. Measured here (an Odometry, three sensor-data readers in
another process): ~90 us of CPU per publish of the message object, ~55 us for its bytes. The nodes
publish the same few messages every step with only stamps and numbers changing, so a
``RawMessage`` keeps the serialised message and, per publish, packs the new values at their
offsets in the CDR buffer.

Only fields of fixed size may change (numbers, stamps, elements of sequences whose length stays):
strings and sequence lengths are those of the message the template was built from. The offsets
are not computed from the CDR rules by hand: each field is set to a sentinel, the message is
serialised by the middleware's own serialiser, and the sentinel is looked for (it must occur
exactly once), so the layout is whatever rosidl says it is. The bytes are those that
a publisher sends for the message with the same values, padding zeroed (test_raw_messages
checks it).

This module imports rclpy (rclpy.serialization); the cores never do.
"""
from __future__ import annotations

import copy
import re
import struct
from typing import Any, Sequence

from rclpy.serialization import deserialize_message, serialize_message

# rosidl field types that may be rewritten, and their struct codes
_CODES = {"double": "d", "float": "f", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q"}
_SENTINELS = {"d": 1.2345678901234567e-277, "f": 1.17549435e-37, "i": 0x5A3C7E01, "I": 0x5A3C7E01,
              "q": 0x5A3C7E015A3C7E01, "Q": 0x5A3C7E015A3C7E01}
_INDEXED = re.compile(r"^(\w+)\[(\d+)\]$")


def _walk(msg: Any, path: str) -> tuple[Any, str, int | None]:
    """(parent message, field name, sequence index or None) of a dotted path like
    'pose.pose.position.x' or 'velocity[1]'."""
    *parents, last = path.split(".")
    obj = msg
    for name in parents:
        obj = getattr(obj, name)
    m = _INDEXED.match(last)
    return (obj, m.group(1), int(m.group(2))) if m else (obj, last, None)


def _field_code(parent: Any, name: str, index: int | None, path: str) -> str:
    types = parent.get_fields_and_field_types()
    if name not in types:
        raise ValueError(f"{type(parent).__name__} has no field {name!r} ({path})")
    kind = types[name]
    if index is not None:
        m = re.match(r"^sequence<(\w+)>$|^(\w+)\[\d+\]$", kind)
        if not m:
            raise ValueError(f"{path}: {kind} is not a sequence or array")
        kind = m.group(1) or m.group(2)
    if kind not in _CODES:
        raise ValueError(f"{path}: a {kind} cannot be rewritten in place (only fixed-size numbers)")
    return _CODES[kind]


_SIZES = {"boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "int16": 2, "uint16": 2, "int32": 4,
          "uint32": 4, "float": 4, "int64": 8, "uint64": 8, "double": 8}
_SEQUENCE = re.compile(r"^sequence<([\w/]+)(?:, ?\d+)?>$")
_ARRAY = re.compile(r"^([\w/]+)\[(\d+)\]$")
_STRING = re.compile(r"^w?string(?:<\d+>)?$")


def _data_bytes(msg: Any, size: int) -> bytearray | None:
    """Mask of the first bytes of msg's CDR serialisation, up to the end of its data: 1 for the
    bytes that hold data, 0 for alignment padding, by the CDR rules (the encapsulation header,
    then each primitive aligned to its size from the payload start; an empty sequence of
    primitives is not aligned). None when the walk runs past ``size`` (a layout it does not know).
    """
    mask = bytearray(b"\x01" * 4)                   # the encapsulation header
    pos = 4

    def take(n: int, align: int) -> None:
        nonlocal pos
        start = 4 + -(-(pos - 4) // align) * align
        mask.extend(b"\x00" * (start - pos) + b"\x01" * n)
        pos = start + n

    def value(v: Any, kind: str) -> None:
        if kind in _SIZES:
            take(_SIZES[kind], _SIZES[kind])
        elif _STRING.match(kind):
            take(4, 4)
            take(len(v.encode()) + 1, 1)
        elif (m := _SEQUENCE.match(kind)) or (m := _ARRAY.match(kind)):
            elem = m.group(1)
            if _SEQUENCE.match(kind):
                take(4, 4)
            if elem in _SIZES:
                if len(v):
                    take(_SIZES[elem] * len(v), _SIZES[elem])
            else:
                for item in v:
                    value(item, elem)
        else:
            for name, sub in v.get_fields_and_field_types().items():
                value(getattr(v, name), sub)

    try:
        value(msg, "message")
    except (AttributeError, TypeError, IndexError):
        return None
    return mask if pos <= size else None


def canonical_bytes(data: bytes, msg: Any) -> bytes:
    """The bytes a publisher sends for msg, from ``serialize_message(msg)`` (``data``).

    Two differences, both found here: serialize_message's buffer may run past the data (a
    JointState: 132 bytes, of which 120 are the message a publisher sends; rosbags refuses more
    than 3 extra bytes), and the serialiser skips alignment padding without writing it, so those
    bytes are whatever its buffer held (3 distinct JointState serialisations in 2000 tries). A
    template is sent many times: cut it to its data, padding zeroed. Raises ValueError when the
    layout walk does not give back the same message.
    """
    mask = _data_bytes(msg, len(data))
    if mask is None:
        raise ValueError(f"cannot lay out a {type(msg).__name__} for raw publishing")
    out = bytes(b if keep else 0 for b, keep in zip(data, mask))
    if msg == msg:              # (with a NaN, equality cannot tell: trust the walk)
        try:
            same = deserialize_message(out, type(msg)) == msg
        except Exception:       # noqa: BLE001 - rclpy raises RMWError when the walk cut data
            same = False
        if not same:
            raise ValueError(f"cannot lay out a {type(msg).__name__} for raw publishing")
    return out


def _set(parent: Any, name: str, index: int | None, value: Any) -> None:
    if index is None:
        setattr(parent, name, value)
    else:
        seq = list(getattr(parent, name))
        seq[index] = value
        setattr(parent, name, seq)


class RawMessage:
    """A message serialised once, with some of its fixed-size fields rewritable.

    ``fields`` are dotted paths; a path naming a builtin_interfaces/Time (e.g. 'header.stamp')
    stands for its sec and nanosec and takes nanoseconds. ``pack(*values)`` returns the bytes of
    the message with those values (in the order of ``fields``), ready for ``Publisher.publish``.
    """

    def __init__(self, msg: Any, fields: Sequence[str]) -> None:
        self.fields = tuple(fields)
        probe = copy.deepcopy(msg)
        slots: list[tuple[str, str]] = []           # (path, struct code) of each number packed
        widths: list[int] = []                      # per field: how many slots it fills (a stamp: 2)
        for path in self.fields:
            parent, name, index = _walk(probe, path)
            types = parent.get_fields_and_field_types()
            if index is None and types.get(name) == "builtin_interfaces/Time":
                slots += [(f"{path}.sec", "i"), (f"{path}.nanosec", "I")]
                widths.append(2)
            else:
                slots.append((path, _field_code(parent, name, index, path)))
                widths.append(1)
        # distinct sentinels, one per slot, set in the probe and found in its bytes
        sentinels = []
        for k, (path, code) in enumerate(slots):
            value = _SENTINELS[code] * (k + 3) if code in "dfqQ" else _SENTINELS[code] + k
            sentinels.append(value)
            _set(*_walk(probe, path), value)
        template = canonical_bytes(serialize_message(msg), msg)
        probed = serialize_message(probe)
        probed_layout = _data_bytes(probe, len(probed))
        if probed_layout is None or len(probed_layout) != len(template):
            raise ValueError("the message's size depends on the rewritten fields")
        if template[:2] not in (b"\x00\x01", b"\x00\x00"):
            raise ValueError(f"unexpected CDR encapsulation {template[:4]!r}")
        endian = "<" if template[1] == 1 else ">"
        offsets = []
        for (path, code), value in zip(slots, sentinels):
            packed = struct.pack(endian + code, value)
            at = probed.find(packed)
            if at < 0 or probed.find(packed, at + 1) >= 0:
                raise ValueError(f"could not place {path} in the serialised message")
            offsets.append(at)
        self._template = bytearray(template)
        # contiguous slots are packed by one struct call
        order = sorted(range(len(slots)), key=lambda i: offsets[i])
        runs: list[list[int]] = []
        for i in order:
            if runs and offsets[i] == offsets[runs[-1][-1]] + struct.calcsize(slots[runs[-1][-1]][1]):
                runs[-1].append(i)
            else:
                runs.append([i])
        self._runs = [(struct.Struct(endian + "".join(slots[i][1] for i in run)), offsets[run[0]], run)
                      for run in runs]
        self._widths = widths

    def pack(self, *values: Any) -> bytes:
        """The serialised message with ``values`` (one per field; a stamp in nanoseconds)."""
        if len(values) != len(self.fields):
            raise TypeError(f"expected {len(self.fields)} values ({', '.join(self.fields)}), got {len(values)}")
        flat: list[Any] = []
        for width, value in zip(self._widths, values):
            if width == 2:
                ns = int(value)
                flat += (ns // 1_000_000_000, ns % 1_000_000_000)
            else:
                flat.append(value)
        buf = self._template
        for packer, offset, run in self._runs:
            packer.pack_into(buf, offset, *[flat[i] for i in run])
        return bytes(buf)
