"""Parameter declarations without ROS: name, default, description (with its unit), a check, and the
fleet configuration key that sets it.

Each node kind lists its parameters once, in a pure module of its package (e.g.
`slip_controller.params.CONTROLLER_PARAMS`). The node declares that list
(`slip_common.ros_util.declare_parameters`), the fleet configuration (`slip_bringup.config_schema`)
validates `fleet.yaml` and `--set` against it and builds every node's parameters from it, and
`docs/parameters.md` and the shipped `fleet.yaml` are generated from it.

`Param.group` says who changes it: ``COMMON`` (the handful of keys people change), ``ADVANCED``
(tuning; the default), ``SEED`` (the switches that reproduce the seed report's own methods; the
shipped preset seed_paper sets them) or ``TESTING`` (fault injection, for tests and soak runs).

`Param.config` says where a value comes from in a fleet run:
- a dotted key of fleet.yaml ("controller.k_p", "control_period"): the key sets it;
- `DERIVED`: the fleet plan computes it from other keys (a robot's start pose, the terrain arrays);
- None: not set by the fleet; the node's default, or `-p name:=value` when the node is run alone.
"""
from __future__ import annotations

import array
import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

DERIVED = "<derived>"     # Param.config of values the fleet plan computes

# Param.group: who changes a key (the module docstring)
COMMON, ADVANCED, SEED, TESTING = "common", "advanced", "seed reproduction", "testing"
GROUPS = (COMMON, ADVANCED, SEED, TESTING)


class ParameterValidationError(ValueError):
    """A parameter has a bad value; the message is the one line the node prints before it stops."""


@dataclass(frozen=True)
class Param:
    """A parameter to declare: name, default, description (unit in parentheses) and an optional check.

    The check returns None when the value is fine, else a short reason ("must be > 0"). The type is
    the default's (bool, int, float, str or a flat list of one of them); a float parameter also
    takes an integer. `config` and `group`: see the module docstring.
    """

    name: str
    default: Any
    description: str
    check: Callable[[Any], str | None] | None = None
    config: str | None = None
    group: str = ADVANCED


def positive(v: Any) -> str | None:
    return None if np.isfinite(v) and v > 0 else "must be a finite number > 0"


def non_negative(v: Any) -> str | None:
    return None if np.isfinite(v) and v >= 0 else "must be a finite number >= 0"


def probability(v: Any) -> str | None:
    return None if 0.0 <= v <= 1.0 else "must be in [0, 1]"


def at_least(low: int) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        return None if v >= low else f"must be >= {low}"
    return check


def in_range(low: float, high: float) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        return None if low <= v <= high else f"must be in {low:g}..{high:g}"
    return check


def finite(v: Any) -> str | None:
    return None if math.isfinite(v) else "must be finite"


def one_of(*choices: str) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        return None if v in choices else f"must be one of {', '.join(choices)}"
    check.choices = choices     # type: ignore[attr-defined]  (coerce names them for a value of the wrong type)
    return check


def finite_array(length: int | None = None, min_length: int = 0) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        arr = np.asarray(list(v), dtype=float)
        if not np.all(np.isfinite(arr)):
            return "must hold finite numbers"
        if length is not None and arr.size != length:
            return f"must have {length} entries, got {arr.size}"
        if arr.size < min_length:
            return f"must have at least {min_length} entries"
        return None
    return check


# ---- types -----------------------------------------------------------------------------------------

_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def value_type(default: Any) -> tuple[type, bool] | None:
    """(element type, is_list) of a ROS-typed default, None for anything else (None, nested lists)."""
    if isinstance(default, (list, tuple)):
        kinds = {type(v) for v in default}
        if not default or len(kinds) != 1 or next(iter(kinds)) not in _TYPE_NAMES:
            return None
        return next(iter(kinds)), True
    return (type(default), False) if type(default) in _TYPE_NAMES else None


def _scalar(kind: type, v: Any) -> Any:
    if isinstance(v, np.generic):
        v = v.item()
    if kind is bool:
        if isinstance(v, bool):
            return v
    elif kind is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
    elif kind is float:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    elif isinstance(v, str):
        return v
    raise TypeError


def coerce(spec: Param, value: Any) -> Any:
    """The value in the parameter's type (an int for a float parameter becomes a float).

    Raises ParameterValidationError "must be an integer, got 'five'" when the type is wrong, or the
    check's reason when it fails.
    """
    typed = value_type(spec.default)
    if typed is not None:
        kind, is_list = typed
        try:
            if is_list:
                if not isinstance(value, (list, tuple, array.array, np.ndarray)):
                    raise TypeError   # (rclpy gives number arrays as array.array)
                value = [_scalar(kind, v) for v in value]
            else:
                value = _scalar(kind, value)
        except TypeError:
            what = f"a list of {_TYPE_NAMES[kind].removeprefix('a ').removeprefix('an ')}s" if is_list \
                else _TYPE_NAMES[kind]
            if not is_list and getattr(spec.check, "choices", None):
                what = "one of " + ", ".join(spec.check.choices)
            raise ParameterValidationError(f"must be {what}, got {value!r}") from None
    if spec.check is not None:
        try:
            reason = spec.check(value)
        except (TypeError, ValueError) as exc:
            reason = f"is malformed ({exc})"
        if reason:
            raise ParameterValidationError(f"= {value!r} {reason}")
    return value


def defaults(specs: Sequence[Param]) -> dict[str, Any]:
    return {p.name: p.default for p in specs}


def closest(name: str, candidates: Iterable[str]) -> str | None:
    """The candidate a mistyped name most likely meant, or None when nothing is close."""
    found = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return found[0] if found else None


# ---- parameters several node kinds declare alike ------------------------------------------------------

ROBOT_PARAM = Param("robot", 0, "Robot index (namespace /robot_<robot>)", at_least(0), DERIVED)
WAIT_FOR_RECORDER_PARAM = Param(
    "wait_for_recorder", False, "Report READY only once the recorder has matched this node's publishers "
    "(the fleet sets it when it records)", None, DERIVED)

# the node kinds every robot runs, one OS process each (the world's READY and lockstep wait for them)
NODE_KINDS = ("simulator", "controller", "estimator", "consensus")
