"""Parameter declarations without ROS: name, default, description (with its unit) and a check.

Every node declares its parameters from a list of `Param`s kept in a pure module of its package
(slip_common.ros_util.declare_parameters puts them on the node); the fleet configuration and the
docs read the same lists.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np


class ParameterValidationError(ValueError):
    """A parameter has a bad value; the message is the one line the node prints before it stops."""


@dataclass(frozen=True)
class Param:
    """A parameter to declare: name, default, description and an optional check.

    The check returns None when the value is fine, else a short reason ("must be > 0").
    """

    name: str
    default: Any
    description: str
    check: Callable[[Any], str | None] | None = None


def positive(v: Any) -> str | None:
    return None if np.isfinite(v) and v > 0 else "must be a finite number > 0"


def non_negative(v: Any) -> str | None:
    return None if np.isfinite(v) and v >= 0 else "must be a finite number >= 0"


def probability(v: Any) -> str | None:
    return None if 0.0 <= v <= 1.0 else "must be in [0, 1]"


def one_of(*choices: str) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        return None if v in choices else f"must be one of {', '.join(choices)}"
    return check


# ---- sensor stamps (controller and estimator judge them alike) ---------------------------------
# A sensor stamp further ahead of a node's clock is malformed (for the estimator it would start an
# update early and move the schedule; the simulator would hold the controller's command for it).
# Lockstep stamps lead the clock by a step; in realtime a starved node's clock queue (100 ticks)
# can lag its newest sensors by about 2 s.
MAX_STAMP_LEAD_NS = 5_000_000_000
MAX_SENSOR_AGE_PARAM = Param("max_sensor_age", 1.0, "Sensor messages stamped more than this before the clock are "
                             "stale (replays, very late deliveries) and rejected (s, sim time)", positive)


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




def closest(name: str, candidates: Iterable[str]) -> str | None:
    """The candidate a mistyped name most likely meant, or None when nothing is close."""
    found = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return found[0] if found else None
