"""Exponential slip approximation as a function of the turning radius (docs/model.md section 8).

The seed's second baseline (the "exponential estimation" of Focchi and Palopoli, seed I-A, V):
with turning radius ``R = v / omega`` (``|omega| < 1e-5``: ``R = 1e8 sign(v)``, so every term
vanishes on straights)

- side slip: ``alpha = C1 exp(C2 R)`` for R >= 0, ``alpha = -C1 exp(-C2 R)`` for R < 0
- left turn (R >= 0): ``beta_L = a_il exp(b_il R)`` (inner), ``beta_R = a_ol exp(b_ol R)`` (outer)
- right turn (R < 0): ``beta_R = a_ir exp(b_ir R)`` (inner), ``beta_L = a_or exp(b_or R)`` (outer)

One set of constants per friction value, identified on our simulator by
:mod:`slip_offline.identify_exponential`. Two tables are shipped (``CONSTANT_TABLES``):

- ``loop`` (the default): identified at the operating point of the fleet's loop (its median speed,
  turning radii between the 10th and 90th percentile of the loop's), because these constants are
  only good near the speeds and radii they were identified at;
- ``seed``: docs/model.md section 8's protocol (0.2 m/s, R = 0.1..0.6 m), as the seed identified them.
  On our loop (0.34-0.89 m/s, R mostly 0.9-13 m) that table extrapolates badly: in the pure closed
  loop it removes ~5 % of the uncompensated error, the ``loop`` table ~70 % (numbers in docs/results.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml
from scipy.optimize import least_squares

from slip_common.share import share_path

__all__ = ["ExponentialConstants", "exponential_slip", "fit_exponential", "load_constants",
           "save_constants", "constants_for_friction", "interpolate_constants", "default_constants_path",
           "CONSTANT_TABLES",
           "DEFAULT_TABLE",
           "turning_radius", "STRAIGHT_RADIUS", "OMEGA_STRAIGHT"]

OMEGA_STRAIGHT = 1e-5  # rad/s; below this |omega| the motion counts as straight
STRAIGHT_RADIUS = 1e8  # m; the radius used on straights
_PAIRS = ("inner_left", "outer_left", "inner_right", "outer_right")


CONSTANT_TABLES = {"loop": "exponential_constants_loop.yaml", "seed": "exponential_constants.yaml"}
DEFAULT_TABLE = "loop"


def default_constants_path(table: str = DEFAULT_TABLE) -> Path:
    """A shipped table: ``loop`` (default) or ``seed`` (see the module docstring)."""
    if table not in CONSTANT_TABLES:
        raise ValueError(f"unknown shipped constants table {table!r}; one of {sorted(CONSTANT_TABLES)}")
    return share_path("slip_controller", "data", CONSTANT_TABLES[table])


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (a, b) of numbers, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name} must be finite, got ({a}, {b})")
    return (a, b)


@dataclass(frozen=True)
class ExponentialConstants:
    """Constants of one friction value. Pairs are (a, b) of ``a exp(b R)``.

    Every term must decay away from R = 0 (the model gives zero slip on straights):
    C2 < 0, b_il < 0, b_ol < 0, b_ir > 0, b_or > 0; otherwise ValueError.
    """

    C1: float
    C2: float
    inner_left: tuple[float, float]
    outer_left: tuple[float, float]
    inner_right: tuple[float, float]
    outer_right: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("C1", "C2"):
            val = getattr(self, name)
            try:
                val = float(val)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number, got {val!r}") from None
            if not math.isfinite(val):
                raise ValueError(f"{name} must be finite, got {val}")
            object.__setattr__(self, name, val)
        for name in _PAIRS:
            object.__setattr__(self, name, _pair(getattr(self, name), name))
        if not self.C2 < 0.0:
            raise ValueError(f"C2 must be < 0 so alpha vanishes on straights, got {self.C2}")
        for name, sign in (("inner_left", -1), ("outer_left", -1), ("inner_right", 1), ("outer_right", 1)):
            b = getattr(self, name)[1]
            if not sign * b > 0.0:
                raise ValueError(f"{name} exponent must be {'< 0' if sign < 0 else '> 0'} so the term "
                                 f"vanishes on straights, got {b}")

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"C1": self.C1, "C2": self.C2}
        out.update({name: [float(x) for x in getattr(self, name)] for name in _PAIRS})
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ExponentialConstants":
        missing = [k for k in ("C1", "C2") + _PAIRS if k not in data]
        if missing:
            raise ValueError(f"exponential constants missing: {', '.join(missing)}")
        return cls(data["C1"], data["C2"], *(data[k] for k in _PAIRS))


# Locosim's constants at mu = 0.1 (docs/model.md section 8): a sanity anchor, not our model.
LOCOSIM_MU_0_1 = ExponentialConstants(-1.1280, -8.2517, (-0.0476, -1.8231), (0.3244, -9.3033),
                                      (-0.0477, 1.8240), (0.3232, 9.2790))


def turning_radius(v: Any, omega: Any) -> np.ndarray:
    """R = v / omega, with R = 1e8 sign(v) (sign(0) = +1) when |omega| < 1e-5 (docs/model.md 8)."""
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    straight = np.abs(omega) < OMEGA_STRAIGHT
    safe = np.where(straight, 1.0, omega)
    return np.where(straight, np.where(v < 0.0, -STRAIGHT_RADIUS, STRAIGHT_RADIUS), v / safe)


def exponential_slip(v: Any, omega: Any, constants: ExponentialConstants):
    """(beta_l, beta_r, alpha) predicted from forward speed v (m/s) and yaw rate omega (rad/s).

    Vectorised; scalar inputs give numpy scalars.
    """
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(omega))):
        raise ValueError("v and omega must be finite")
    c = constants
    R = turning_radius(v, omega)
    # left-turn branch for R > 0; at R = 0 (turning on the spot) the sign of omega decides
    left = np.where(R != 0.0, R > 0.0, omega >= 0.0)

    def term(pair: tuple[float, float], radius: np.ndarray) -> np.ndarray:
        # the exponent is <= 0 on the branch where the term is used (validated signs);
        # the clip only keeps the unused np.where branch from overflowing
        return pair[0] * np.exp(np.minimum(pair[1] * radius, 0.0))

    alpha = np.where(left, c.C1 * np.exp(np.minimum(c.C2 * R, 0.0)),
                     -c.C1 * np.exp(np.minimum(-c.C2 * R, 0.0)))
    beta_l = np.where(left, term(c.inner_left, R), term(c.outer_right, R))
    beta_r = np.where(left, term(c.outer_left, R), term(c.inner_right, R))
    return beta_l[()], beta_r[()], alpha[()]


def fit_exponential(radii: Sequence[float], values: Sequence[float], decay: int = 0) -> tuple[float, float]:
    """Least-squares fit of ``values ~ a exp(b R)``.

    Initialised by a log-linear fit of log|values| when all values share a sign (else a = mean,
    b = 0), then refined with ``scipy.optimize.least_squares`` on the plain residuals.
    decay: -1 or +1 asks for the sign of b that makes the term vanish away from R = 0 (the rule
    of ExponentialConstants); when the free fit has the other sign (the slip changes sign or grows
    along the radii, as alpha does at high friction), the fit is redone with b bounded to decay at
    least e-fold over the largest |R| given: the best exponential the model allows.
    Needs at least two distinct radii; returns (a, b).
    """
    if decay not in (-1, 0, 1):
        raise ValueError(f"decay must be -1, 0 or 1, got {decay}")
    R = np.asarray(radii, dtype=float).ravel()
    y = np.asarray(values, dtype=float).ravel()
    if R.size != y.size:
        raise ValueError(f"radii and values differ in length ({R.size} vs {y.size})")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(y))):
        raise ValueError("radii and values must be finite")
    if np.unique(R).size < 2:
        raise ValueError("an exponential fit needs at least two distinct radii")
    if np.all(y > 0) or np.all(y < 0):
        b0, la0 = np.polyfit(R, np.log(np.abs(y)), 1)
        a0 = float(np.sign(y[0]) * np.exp(la0))
    else:
        a0, b0 = float(np.mean(y)), 0.0
    r_ref = float(np.max(np.abs(R)))

    def resid(p: np.ndarray) -> np.ndarray:
        return p[0] * np.exp(np.clip(p[1] * R, -700.0, 700.0)) - y

    def jac(p: np.ndarray) -> np.ndarray:
        e = np.exp(np.clip(p[1] * R, -700.0, 700.0))
        return np.stack([e, p[0] * R * e], axis=1)

    sol = least_squares(resid, x0=[a0, float(b0)], jac=jac, method="trf",
                        x_scale=[max(abs(a0), 1e-6), 1.0 / r_ref], xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=2000)
    a, b = (float(x) for x in sol.x)
    if decay and not decay * b > 0.0:
        slowest = decay / r_ref
        bounds = ([-np.inf, slowest], [np.inf, np.inf]) if decay > 0 else ([-np.inf, -np.inf], [np.inf, slowest])
        sol = least_squares(resid, x0=[float(np.mean(y)) or 1e-9, 2.0 * slowest], jac=jac, method="trf",
                            bounds=bounds, x_scale=[max(abs(float(np.mean(y))), 1e-6), 1.0 / r_ref],
                            xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
        a, b = (float(x) for x in sol.x)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError("exponential fit did not converge")
    return a, b


def load_constants(path: str | Path | None = None) -> dict[float, ExponentialConstants]:
    """Read a constants table ``{friction: ExponentialConstants}``: a YAML path, the name of a
    shipped table (``loop``, ``seed``), or None / '' for the default shipped table."""
    if path is None or str(path) == "":
        path = default_constants_path()
    elif str(path) in CONSTANT_TABLES:
        path = default_constants_path(str(path))
    try:
        data = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("constants"), dict):
        raise ValueError(f"{path}: expected a mapping with a 'constants' table keyed by friction")
    table: dict[float, ExponentialConstants] = {}
    for key, entry in data["constants"].items():
        try:
            mu = float(key)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: friction key {key!r} is not a number") from None
        if not (math.isfinite(mu) and mu > 0):
            raise ValueError(f"{path}: friction key {key!r} must be > 0")
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: entry for friction {key} must be a mapping")
        table[mu] = ExponentialConstants.from_dict(entry)
    if not table:
        raise ValueError(f"{path}: the constants table is empty")
    return table


def save_constants(path: str | Path, table: Mapping[float, ExponentialConstants],
                   metadata: Mapping[str, Any] | None = None, header: str = "") -> None:
    """Write ``{friction: constants}`` (plus optional metadata / per-friction extras) as YAML."""
    doc: dict[str, Any] = dict(metadata or {})
    doc["constants"] = {float(mu): c.to_dict() for mu, c in sorted(table.items())}
    text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    text += yaml.safe_dump(doc, default_flow_style=None, sort_keys=False)
    Path(path).write_text(text)


def interpolate_constants(table: Mapping[float, Any], mu: float) -> Any:
    """Exponential constants at friction mu: linear in mu between the two table entries that
    bracket it, the end entry outside the table's range. Every (a, b) keeps its sign under a
    convex combination, so the result is valid (ExponentialConstants checks the signs)."""
    if not table:
        raise ValueError("empty exponential constants table")
    keys = sorted(float(k) for k in table)
    by_key = {float(k): v for k, v in table.items()}
    mu = float(mu)
    if not math.isfinite(mu):
        raise ValueError(f"friction must be finite, got {mu}")
    if mu <= keys[0]:
        return by_key[keys[0]]
    if mu >= keys[-1]:
        return by_key[keys[-1]]
    j = int(np.searchsorted(keys, mu))
    if keys[j] == mu:
        return by_key[mu]
    lo, hi = by_key[keys[j - 1]], by_key[keys[j]]
    w = (mu - keys[j - 1]) / (keys[j] - keys[j - 1])

    def mix(a: Any, b: Any) -> Any:
        if isinstance(a, tuple):
            return tuple((1.0 - w) * x + w * y for x, y in zip(a, b))
        return (1.0 - w) * a + w * b

    d_lo, d_hi = lo.to_dict(), hi.to_dict()
    return ExponentialConstants.from_dict({k: mix(tuple(d_lo[k]) if isinstance(d_lo[k], list) else d_lo[k],
                                                  tuple(d_hi[k]) if isinstance(d_hi[k], list) else d_hi[k])
                                           for k in d_lo})


def constants_for_friction(table: Mapping[float, ExponentialConstants], mu: float) -> ExponentialConstants:
    """The entry whose friction key is nearest to ``mu``."""
    if not table:
        raise ValueError("empty exponential constants table")
    mu = float(mu)
    if not math.isfinite(mu):
        raise ValueError(f"friction must be finite, got {mu}")
    return table[min(table, key=lambda k: abs(float(k) - mu))]
