"""Regressors of the slip model: polynomial features of the two sprocket speeds.

Two families (both map (wheel_l, wheel_r) in rad/s to a feature row of length p):

- ``seed``: the seed's Algorithm 1 (lines 10-14, with the evident typo on line 13 read as
  ``column stack of (X, wl^d, wr^d)``): ``[1, wl, wr, wl^2, wr^2, wl^3, wr^3]`` for degree 3,
  no cross terms, unscaled (offset 0, scale 1). p = 2 * degree + 1.
- ``full``: every monomial ``zl^i zr^j`` with ``i + j <= degree`` (cross terms included), on
  scaled inputs ``z = (w - offset) / scale``. Ordered by total degree, then by decreasing power
  of zl: ``[1, zl, zr, zl^2, zl zr, zr^2, zl^3, zl^2 zr, zl zr^2, zr^3]`` for degree 3.
  p = (degree + 1)(degree + 2) / 2.

The offset and scale are fixed parameters (default: the valid wheel-speed range [0, 11] rad/s
mapped to [-1, 1], offset 5.5, scale 5.5), never fitted to data: every robot must build the
same features so that the information matrices they exchange can be summed (seed eq. 18).
The map goes on the wire with ``to_dict``/``from_dict``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_WHEEL_RANGE = (0.0, 11.0)  # rad/s, seed's valid sprocket-speed range (docs/model.md s. 9)
KINDS = ("seed", "full")


def _range_to_offset_scale(wheel_range: tuple[float, float]) -> tuple[float, float]:
    lo, hi = float(wheel_range[0]), float(wheel_range[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise ValueError(f"wheel_range must be finite with hi > lo, got {wheel_range}")
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


@dataclass(frozen=True)
class FeatureMap:
    """Polynomial feature map of (wheel_l, wheel_r); see the module docstring.

    Build with ``FeatureMap.seed()`` or ``FeatureMap.full(degree, wheel_range)``.
    ``offset``/``scale`` are per input (left, right) in rad/s.
    """

    kind: str = "full"
    degree: int = 3
    offset: tuple[float, float] = (5.5, 5.5)
    scale: tuple[float, float] = (5.5, 5.5)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"feature kind must be one of {KINDS}, got {self.kind!r}")
        if int(self.degree) != self.degree or self.degree < 1:
            raise ValueError(f"degree must be an integer >= 1, got {self.degree}")
        off = tuple(float(v) for v in self.offset)
        sc = tuple(float(v) for v in self.scale)
        if len(off) != 2 or len(sc) != 2:
            raise ValueError("offset and scale must have two entries (left, right)")
        if not all(np.isfinite(off)) or not all(np.isfinite(sc)) or min(sc) <= 0.0:
            raise ValueError(f"offset must be finite and scale finite > 0, got {off}, {sc}")
        object.__setattr__(self, "degree", int(self.degree))
        object.__setattr__(self, "offset", off)
        object.__setattr__(self, "scale", sc)

    # -- constructors -------------------------------------------------------------------------
    @classmethod
    def seed(cls, degree: int = 3) -> "FeatureMap":
        """Seed Algorithm 1 features [1, wl, wr, ..., wl^d, wr^d], unscaled."""
        return cls("seed", degree, (0.0, 0.0), (1.0, 1.0))

    @classmethod
    def full(cls, degree: int = 3,
             wheel_range: tuple[float, float] = DEFAULT_WHEEL_RANGE) -> "FeatureMap":
        """Full bivariate polynomial of ``degree``; inputs mapped from wheel_range to [-1, 1]."""
        off, sc = _range_to_offset_scale(wheel_range)
        return cls("full", degree, (off, off), (sc, sc))

    # -- description --------------------------------------------------------------------------
    @property
    def exponents(self) -> np.ndarray:
        """(p, 2) integer powers of (zl, zr) for each feature column."""
        if self.kind == "seed":
            rows = [(0, 0)]
            for d in range(1, self.degree + 1):
                rows += [(d, 0), (0, d)]
        else:
            rows = [(d - j, j) for d in range(self.degree + 1) for j in range(d + 1)]
        return np.array(rows, dtype=int)

    @property
    def num_features(self) -> int:
        return int(self.exponents.shape[0])

    @property
    def name(self) -> str:
        return f"{self.kind}{self.degree}"

    @property
    def feature_names(self) -> list[str]:
        names = []
        sym = ("wl", "wr") if self.kind == "seed" else ("zl", "zr")
        for i, j in self.exponents:
            parts = [f"{s}^{e}" if e > 1 else s for s, e in zip(sym, (i, j)) if e > 0]
            names.append("*".join(parts) if parts else "1")
        return names

    # -- evaluation ---------------------------------------------------------------------------
    def _scaled(self, wheel_l: Any, wheel_r: Any) -> tuple[np.ndarray, np.ndarray]:
        wl = np.atleast_1d(np.asarray(wheel_l, dtype=float))
        wr = np.atleast_1d(np.asarray(wheel_r, dtype=float))
        if wl.ndim != 1 or wl.shape != wr.shape:
            raise ValueError(f"wheel_l and wheel_r must be 1-D of equal length, got "
                             f"{wl.shape} and {wr.shape}")
        if not (np.all(np.isfinite(wl)) and np.all(np.isfinite(wr))):
            raise ValueError("wheel speeds must be finite")
        zl = (wl - self.offset[0]) / self.scale[0]
        zr = (wr - self.offset[1]) / self.scale[1]
        return zl, zr

    def _powers(self, z: np.ndarray) -> np.ndarray:
        """(degree + 1, N) table z^0 .. z^degree, built by repeated products."""
        out = np.empty((self.degree + 1, z.size))
        out[0] = 1.0
        for d in range(1, self.degree + 1):
            out[d] = out[d - 1] * z
        return out

    def transform(self, wheel_l: Any, wheel_r: Any) -> np.ndarray:
        """Feature matrix X (N, p) for wheel speeds in rad/s (scalars give N = 1)."""
        zl, zr = self._scaled(wheel_l, wheel_r)
        pl, pr = self._powers(zl), self._powers(zr)
        e = self.exponents
        return (pl[e[:, 0]] * pr[e[:, 1]]).T

    def _power_lists(self, wheel_l: float, wheel_r: float) -> tuple[list[float], list[float]]:
        """``_powers`` of one point's scaled speeds in plain floats (zl^0 .. zl^d, zr^0 .. zr^d)."""
        if not (math.isfinite(wheel_l) and math.isfinite(wheel_r)):
            raise ValueError("wheel speeds must be finite")
        zl = (wheel_l - self.offset[0]) / self.scale[0]
        zr = (wheel_r - self.offset[1]) / self.scale[1]
        pl, pr = [1.0], [1.0]
        for _ in range(self.degree):
            pl.append(pl[-1] * zl)
            pr.append(pr[-1] * zr)
        return pl, pr

    def row(self, wheel_l: float, wheel_r: float) -> list[float]:
        """The feature row of one point in plain floats: ``transform`` for N = 1, value for value
        (the same operations in the same order), without numpy's per-call cost (the controller
        evaluates its model every step)."""
        pl, pr = self._power_lists(wheel_l, wheel_r)
        return [pl[i] * pr[j] for i, j in self._exponent_pairs]

    def gradient_row(self, wheel_l: float, wheel_r: float) -> tuple[list[float], list[float]]:
        """``gradient`` of one point in plain floats, value for value (as ``row``)."""
        pl, pr = self._power_lists(wheel_l, wheel_r)
        sl, sr = self.scale
        dl = [i * pl[max(i - 1, 0)] * pr[j] / sl for i, j in self._exponent_pairs]
        dr = [j * pl[i] * pr[max(j - 1, 0)] / sr for i, j in self._exponent_pairs]
        return dl, dr

    @property
    def _exponent_pairs(self) -> tuple[tuple[int, int], ...]:
        pairs = self.__dict__.get("_pairs")
        if pairs is None:     # (frozen dataclass: cached by hand, not a field)
            pairs = tuple((int(i), int(j)) for i, j in self.exponents)
            object.__setattr__(self, "_pairs", pairs)
        return pairs

    def gradient(self, wheel_l: Any, wheel_r: Any) -> tuple[np.ndarray, np.ndarray]:
        """(dX/dwl, dX/dwr), each (N, p), in feature units per rad/s (chain rule through z)."""
        zl, zr = self._scaled(wheel_l, wheel_r)
        pl, pr = self._powers(zl), self._powers(zr)
        e = self.exponents
        el, er = e[:, 0], e[:, 1]
        # d(zl^i)/dwl = i zl^(i-1) / scale_l; index max(i-1, 0) is harmless because i = 0 zeroes it.
        dl = (el[:, None] * pl[np.maximum(el - 1, 0)] * pr[er]).T / self.scale[0]
        dr = (er[:, None] * pl[el] * pr[np.maximum(er - 1, 0)]).T / self.scale[1]
        return dl, dr

    # -- wire format --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "degree": self.degree,
                "offset": list(self.offset), "scale": list(self.scale),
                "num_features": self.num_features}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "FeatureMap":
        try:
            fm = cls(str(data["kind"]), int(data["degree"]),
                     tuple(data["offset"]), tuple(data["scale"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad feature map dict: {exc}") from None
        if "num_features" in data and int(data["num_features"]) != fm.num_features:
            raise ValueError(f"feature map dict says p = {data['num_features']}, "
                             f"kind/degree give {fm.num_features}")
        return fm
