"""Signed ROS messages: an HMAC-SHA256 of the message's fields in its ``mac`` field.

The global model (``slip_msgs/SlipModel`` on ``slip_model``) and the estimates
(``slip_msgs/LocalInformation`` on ``local_information``) carry a ``mac``: the MAC, hex, of the
message's type name and a canonical encoding of every other field, under the fleet key
(slip_common.fleet_key). Not the CDR bytes: CDR's alignment padding is not initialised, so the
same message can serialise to different bytes. Every field is covered (robot, round, update, coefficients, stamps), so a
process without the key can neither forge one nor alter a real one; what a MAC cannot tell, a
replay of an earlier real message, the receivers refuse by its robot and round.
"""
from __future__ import annotations

import array
import hashlib
import hmac
import struct
from typing import Any, Optional

import numpy as np

from slip_common.fleet_key import load_key
from slip_common.params import ParameterValidationError

# the reasons verify() gives, as counted and logged by the receivers
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REASONS = {
    UNSIGNED: "no signature, and this node has the fleet key: a process outside the fleet, or a node "
              "started without the key",
    BAD_SIGNATURE: "signed with another key, or altered: a process outside the fleet, or a node of "
                   "another run",
}


_DOUBLE = struct.Struct("<d")
_LENGTH = struct.Struct("<I")
_FIELD_NAMES: dict[type, tuple[str, ...]] = {}   # message class -> the fields signed, in order


def _field_names(value: Any) -> tuple[str, ...]:
    names = _FIELD_NAMES.get(type(value))
    if names is None:
        names = _FIELD_NAMES[type(value)] = tuple(
            name for name in value.get_fields_and_field_types() if name != "mac")
    return names


def _encode(value: Any, out: list[bytes]) -> None:
    """Append a canonical, self-delimiting encoding of a message field to ``out``."""
    kind = type(value)
    if kind is float:                      # the common kinds first; the same bytes as below
        out.append(b"d" + _DOUBLE.pack(value))
    elif kind in _FIELD_NAMES or hasattr(value, "get_fields_and_field_types"):
        for name in _field_names(value):
            _encode(getattr(value, name), out)
    elif isinstance(value, bool):
        out.append(b"?1" if value else b"?0")
    elif isinstance(value, int):
        text = str(value).encode()
        out.append(b"i" + _LENGTH.pack(len(text)) + text)
    elif isinstance(value, float):
        out.append(b"d" + _DOUBLE.pack(value))
    elif isinstance(value, str):
        data = value.encode("utf-8")
        out.append(b"s" + _LENGTH.pack(len(data)) + data)
    elif isinstance(value, (bytes, bytearray)):
        out.append(b"b" + _LENGTH.pack(len(value)) + bytes(value))
    elif isinstance(value, (array.array, np.ndarray)):
        arr = np.ascontiguousarray(value)
        data = arr.astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()
        out.append(b"a" + arr.dtype.str.encode() + _LENGTH.pack(len(data)) + data)
    elif isinstance(value, (list, tuple)):
        out.append(b"l" + _LENGTH.pack(len(value)))
        for item in value:
            _encode(item, out)
    else:
        raise TypeError(f"cannot sign a field of type {type(value).__name__}")


def _mac(key: bytes, msg: Any) -> str:
    parts = [type(msg).__name__.encode(), b"\0"]
    _encode(msg, parts)
    mac = hmac.new(key, digestmod=hashlib.sha256)
    for part in parts:
        mac.update(part)
    return mac.hexdigest()


def sign(msg: Any, key: Optional[bytes]) -> Any:
    """Set ``msg.mac`` (left empty without a key); returns the message."""
    msg.mac = _mac(key, msg) if key else ""
    return msg


def verify(msg: Any, key: Optional[bytes]) -> Optional[str]:
    """None when the message may be used: without a key every message may (an unsigned fleet);
    with one, ``UNSIGNED`` or ``BAD_SIGNATURE`` unless its MAC is right."""
    if not key:
        return None
    if not msg.mac:
        return UNSIGNED
    return None if hmac.compare_digest(str(msg.mac), _mac(key, msg)) else BAD_SIGNATURE


def model_refusal(msg: Any, key: Optional[bytes], robot: int) -> Optional[tuple[str, str]]:
    """Why a SlipModel arriving on robot ``robot``'s topic must not be used, as (kind, detail) for
    the receiver's counts and log, or None: it must be authentic and its own consensus node's (a
    replay of an earlier model is refused by its round, where the round in use is known)."""
    reason = verify(msg, key)
    if reason is not None:
        return f"model_{reason}", f"round {msg.round}: {REASONS[reason]}"
    if int(msg.robot) != robot:
        return "foreign_model", f"round {msg.round} of robot {msg.robot}'s consensus on robot {robot}'s topic"
    return None


def node_fleet_key(node: Any, values: dict[str, Any], signs: str) -> Optional[bytes]:
    """The fleet key of a node (its ``key_file`` and ``insecure`` parameters, slip_common.shared_params),
    saying at start what it signs or verifies (``signs``) and whether it runs without a key.

    Raises ParameterValidationError for a key file that cannot be read or is empty (never
    printing the key)."""
    name = node.get_fully_qualified_name()
    try:
        key = load_key(values["key_file"])
    except (OSError, ValueError) as exc:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ParameterValidationError(f"{name}: parameter 'key_file': {detail}") from None
    if key is not None:
        node.get_logger().info(f"{signs}: signed with the fleet key (HMAC-SHA256)")
    elif values["insecure"]:
        node.get_logger().warning(f"INSECURE (insecure = true): no fleet key, {signs} are unsigned and any "
                                  "process on this ROS domain can forge them")
    else:
        node.get_logger().warning(f"no fleet key (key_file, $SLIP_FLEET_KEY): {signs} are UNSIGNED and "
                                  "unauthenticated")
    return key
