"""Position-aware slip map: one model over the whole terrain, inputs wheel speeds and position
(the seed's first limitation, VI: "incorporating the robot's positional data into the
input ... could eliminate the need for separate regressors for each patch").

The robots are told the map's extent, never its patches. The model is linear in its parameters,

    y_k(wl, wr, x, y) = sum_{j in G} theta_kj  phi_j(wl, wr)
                      + sum_{j in M} sum_s theta_kjs  phi_j(wl, wr) B_s(x, y),     k = beta_l, beta_r, alpha

with phi the wheel-speed polynomial of ``features.FeatureMap`` (the full bivariate cubic), B_s a
tensor-product B-spline basis over the extent (``SpatialBasis``), M the wheel terms whose
coefficients vary in space (``modulated``) and G the others, shared by the whole map. The
B-splines sum to one everywhere, so a modulated term needs no global copy (it would be
redundant). Because the model is linear, every robot's information F_i = X_i' W_i X_i,
a_i = X_i' W_i y_i stays additive (seed eq. 17-18): consensus sums exactly what it sums today,
only with one "patch" of P = |G| + |M| m features instead of 9 patches of p.

Smoothness: a second-difference penalty on each modulated term's coefficient grid (P-splines,
Eilers and Marx 1996), ``lambda (D_x' D_x + D_y' D_y)``, plus a small ridge ``rho I`` on the same
coefficients. It is added ONCE, to the summed information, when the global model is solved:
theta = (sum_i F_i + Pen)^-1 sum_i a_i. lambda = smoothing + smoothing_per_sample n, with n the
samples in the sum (the solver knows it: the counts are summed exactly): the data's weight in F
grows with n, so a fixed lambda weighs less with every update; the per-sample part keeps the
prior's share of the fit instead. The robots' messages carry data only, so the fleet's global
fit is the centralised penalised fit on the pooled samples (to rounding; tested to 1e-9). The
equivalent "each robot adds Pen / n" is also exact when all n robots contribute, but a robot that
drops out of a round would take 1/n of the prior with it; adding it once at the solve has no
such failure, so that is what this module does.

Distributed robust fit: the rounds of ``fleet_irls`` (Huber weights on the pooled histogram
scale), with ``combine_penalised`` in place of ``combine_contributions``.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Optional, Sequence, Union

import numpy as np
from scipy.interpolate import BSpline

from slip_estimator.features import FeatureMap
from slip_estimator.fleet_irls import GlobalRound, histogram_scale, next_round_inputs, robot_contribution
from slip_estimator.information import NUM_OUTPUTS, OUTPUT_LIMIT, PatchInformation
from slip_estimator.irls import DEFAULT_MAX_CONDITION, solve_information

__all__ = ["SpatialBasis", "PositionFeatureMap", "PositionSlipModel", "combine_penalised",
           "centralised_position_irls", "iter_position_irls", "MODULATION_SETS"]

# which wheel terms of the full cubic vary in space (indices into FeatureMap.full(3).exponents:
# 0 = 1, 1 = zl, 2 = zr, 3..5 = quadratic, 6..9 = cubic)
MODULATION_SETS = {"none": (), "linear": (0, 1, 2), "quadratic": (0, 1, 2, 3, 4, 5),
                   "all": tuple(range(10))}


@dataclass(frozen=True)
class SpatialBasis:
    """Tensor-product B-splines of ``degree`` on a uniform grid of nx x ny intervals over
    ``extent`` = (x_min, y_min, x_max, y_max); (nx + degree)(ny + degree) functions, ordered
    x fastest. Points outside the extent are clamped onto it (the nearest point of the map)."""

    extent: tuple[float, float, float, float]
    nx: int
    ny: int
    degree: int = 3

    def __post_init__(self) -> None:
        ext = tuple(float(v) for v in self.extent)
        if len(ext) != 4 or not all(np.isfinite(ext)) or not (ext[2] > ext[0] and ext[3] > ext[1]):
            raise ValueError(f"extent must be finite (x_min, y_min, x_max, y_max), got {self.extent}")
        for name in ("nx", "ny"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v}")
        if int(self.degree) != self.degree or not 1 <= self.degree <= 3:
            raise ValueError(f"degree must be 1, 2 or 3, got {self.degree}")
        object.__setattr__(self, "extent", ext)
        for name in ("nx", "ny", "degree"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def shape(self) -> tuple[int, int]:
        """(functions along y, functions along x)."""
        return (self.ny + self.degree, self.nx + self.degree)

    @property
    def num_functions(self) -> int:
        return self.shape[0] * self.shape[1]

    def _knots(self, lo: float, hi: float, n: int) -> np.ndarray:
        h = (hi - lo) / n
        return lo + h * np.arange(-self.degree, n + self.degree + 1)

    def _axis(self, v: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
        v = np.clip(v, lo, hi)
        if self.degree == 1:   # hats: the same values as the design matrix, without scipy's overhead
            g = (v - lo) / ((hi - lo) / n)
            i0 = np.clip(np.floor(g), 0, n - 1).astype(np.intp)
            f = g - i0
            out = np.zeros((v.size, n + 1))
            rows = np.arange(v.size)
            out[rows, i0] = 1.0 - f
            out[rows, i0 + 1] = f
            return out
        return BSpline.design_matrix(v, self._knots(lo, hi, n), self.degree).toarray()

    def transform(self, xs: Any, ys: Any) -> np.ndarray:
        """(N, m) basis values at the points (each row sums to 1)."""
        xs = np.atleast_1d(np.asarray(xs, dtype=float)).ravel()
        ys = np.atleast_1d(np.asarray(ys, dtype=float)).ravel()
        if xs.shape != ys.shape:
            raise ValueError(f"xs and ys differ in length ({xs.size} vs {ys.size})")
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
            raise ValueError("positions must be finite")
        x0, y0, x1, y1 = self.extent
        bx = self._axis(xs, x0, x1, self.nx)             # (N, nx + d)
        by = self._axis(ys, y0, y1, self.ny)             # (N, ny + d)
        return (by[:, :, None] * bx[:, None, :]).reshape(xs.size, -1)

    def roughness(self, order: int = 2) -> np.ndarray:
        """(m, m) D_x' D_x + D_y' D_y, D = ``order``-th differences of the coefficient grid along
        x (within each row) and along y (within each column)."""
        ry, rx = self.shape
        if order >= min(rx, ry):
            raise ValueError(f"difference order {order} needs more than {order} functions per axis")
        dx = np.diff(np.eye(rx), n=order, axis=0)
        dy = np.diff(np.eye(ry), n=order, axis=0)
        Dx = np.kron(np.eye(ry), dx)
        Dy = np.kron(dy, np.eye(rx))
        return Dx.T @ Dx + Dy.T @ Dy

    def to_dict(self) -> dict[str, Any]:
        return {"extent": list(self.extent), "nx": self.nx, "ny": self.ny, "degree": self.degree}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SpatialBasis":
        try:
            return cls(tuple(d["extent"]), int(d["nx"]), int(d["ny"]), int(d.get("degree", 3)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad spatial basis dict: {exc}") from None


@dataclass(frozen=True)
class PositionFeatureMap:
    """Features of (wl, wr, x, y): the global wheel terms, then each modulated term times the
    spatial basis (term-major). ``penalty`` is the smoothness prior added once at the solve."""

    wheel: FeatureMap
    spatial: SpatialBasis
    modulated: tuple[int, ...] = MODULATION_SETS["linear"]
    smoothing: float = 1.0     # lambda of the second-difference penalty
    ridge: float = 1e-6        # rho on the modulated coefficients
    smoothing_per_sample: float = 0.0   # lambda grows by this per sample in the sum

    def __post_init__(self) -> None:
        mod = tuple(sorted({int(j) for j in self.modulated}))
        p = self.wheel.num_features
        if any(not 0 <= j < p for j in mod):
            raise ValueError(f"modulated terms must be in 0..{p - 1}, got {self.modulated}")
        if not all(np.isfinite(v) and v >= 0 for v in (self.smoothing, self.ridge, self.smoothing_per_sample)):
            raise ValueError("smoothing, ridge and smoothing_per_sample must be finite and >= 0")
        object.__setattr__(self, "modulated", mod)

    @property
    def global_terms(self) -> tuple[int, ...]:
        return tuple(j for j in range(self.wheel.num_features) if j not in self.modulated)

    @property
    def num_features(self) -> int:
        return len(self.global_terms) + len(self.modulated) * self.spatial.num_functions

    def transform(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any) -> np.ndarray:
        """(N, P) feature matrix."""
        W = self.wheel.transform(wheel_l, wheel_r)
        if not self.modulated:
            return W
        S = self.spatial.transform(xs, ys)
        if S.shape[0] != W.shape[0]:
            raise ValueError("wheel speeds and positions differ in length")
        mod = (W[:, list(self.modulated), None] * S[:, None, :]).reshape(W.shape[0], -1)
        return np.hstack([W[:, list(self.global_terms)], mod])

    def assemble(self, W: np.ndarray, S: np.ndarray) -> np.ndarray:
        """Feature rows from wheel-feature rows W (N, p) (or their gradients) and basis rows S
        (N, m) or one row (1, m) shared by all N (one position, several wheel speeds)."""
        if not self.modulated:
            return W
        S = np.broadcast_to(S, (W.shape[0], S.shape[1]))
        mod = (W[:, list(self.modulated), None] * S[:, None, :]).reshape(W.shape[0], -1)
        return np.hstack([W[:, list(self.global_terms)], mod])

    def gradient_wheels(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any) -> tuple[np.ndarray, np.ndarray]:
        """(dX/dwl, dX/dwr), each (N, P), position held fixed."""
        gl, gr = self.wheel.gradient(wheel_l, wheel_r)
        if not self.modulated:
            return gl, gr
        S = self.spatial.transform(xs, ys)
        g, m = list(self.global_terms), list(self.modulated)

        def build(G: np.ndarray) -> np.ndarray:
            return np.hstack([G[:, g], (G[:, m, None] * S[:, None, :]).reshape(G.shape[0], -1)])
        return build(gl), build(gr)

    def penalty(self, num_samples: int = 0) -> np.ndarray:
        """(P, P) for a sum of ``num_samples`` samples: zero on the global terms, lambda *
        roughness + ridge * I on each modulated term's coefficients (the same for the three
        outputs), lambda = smoothing + smoothing_per_sample * num_samples."""
        P = self.num_features
        pen = np.zeros((P, P))
        ng, m = len(self.global_terms), self.spatial.num_functions
        lam = self.smoothing + self.smoothing_per_sample * int(num_samples)
        block = lam * self.spatial.roughness(2) + self.ridge * np.eye(m)
        for j in range(len(self.modulated)):
            s = ng + j * m
            pen[s:s + m, s:s + m] = block
        return pen

    def to_dict(self) -> dict[str, Any]:
        d = {"wheel": self.wheel.to_dict(), "spatial": self.spatial.to_dict(),
             "modulated": list(self.modulated), "smoothing": float(self.smoothing),
             "ridge": float(self.ridge), "num_features": self.num_features}
        if self.smoothing_per_sample:   # absent: 0 (messages of a fixed prior stay as they were)
            d["smoothing_per_sample"] = float(self.smoothing_per_sample)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PositionFeatureMap":
        try:
            fm = cls(FeatureMap.from_dict(d["wheel"]), SpatialBasis.from_dict(d["spatial"]),
                     tuple(d["modulated"]), float(d["smoothing"]), float(d["ridge"]),
                     float(d.get("smoothing_per_sample", 0.0)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad position feature map dict: {exc}") from None
        if "num_features" in d and int(d["num_features"]) != fm.num_features:
            raise ValueError(f"dict says P = {d['num_features']}, the map gives {fm.num_features}")
        return fm


Penalty = Union[np.ndarray, Callable[[int], np.ndarray]]


def combine_penalised(contributions: Sequence[PatchInformation], penalty: Penalty,
                      max_condition: float = DEFAULT_MAX_CONDITION) -> GlobalRound:
    """``fleet_irls.combine_contributions`` with the smoothness prior added once to the sum:
    theta = (sum_i F_i + Pen)^-1 sum_i a_i (summed in the given order: the caller orders by robot).
    ``penalty``: (P, P), the same for the three outputs, or (3, P, P), one per output (beta_l,
    beta_r, alpha), or a function of the sum's sample count giving one (PositionFeatureMap.penalty)."""
    if not contributions:
        raise ValueError("no contributions to combine")
    total = contributions[0]
    for c in contributions[1:]:
        total = total + c
    pen = np.asarray(penalty(int(total.num_samples)) if callable(penalty) else penalty, dtype=float)
    if pen.shape not in (total.F.shape[1:], total.F.shape):
        raise ValueError(f"penalty is {pen.shape}, information blocks are {total.F.shape[1:]} "
                         f"(or one per output, {total.F.shape})")
    theta = None
    if total.num_samples > 0:
        theta = solve_information(PatchInformation(total.F + (pen if pen.ndim == 3 else pen[None]), total.a,
                                                   total.num_samples), max_condition)
    hist = total.histogram
    scale = histogram_scale(hist) if hist is not None and hist.sum() > 0 else None
    return GlobalRound(total, theta, scale)


def centralised_position_irls(X: np.ndarray, Y: np.ndarray, rounds: int, penalty: Penalty,
                              kind: str = "huber",
                              max_condition: float = DEFAULT_MAX_CONDITION) -> list[GlobalRound]:
    """The fleet's rounds (fleet_irls module docstring) on pooled samples, with the penalty."""
    return list(itertools.islice(iter_position_irls(X, Y, penalty, kind, max_condition), int(rounds)))


def iter_position_irls(X: np.ndarray, Y: np.ndarray, penalty: Penalty, kind: str = "huber",
                       max_condition: float = DEFAULT_MAX_CONDITION) -> Iterator[GlobalRound]:
    """``centralised_position_irls``'s rounds one at a time, without end."""
    prev: Optional[GlobalRound] = None
    while True:
        theta, scale = next_round_inputs(prev)
        prev = combine_penalised([robot_contribution(X, Y, theta, scale, kind)], penalty, max_condition)
        yield prev


def _hat(v: float, lo: float, hi: float, n: int) -> tuple[int, float]:
    """(i, f) of one coordinate on n hat intervals: hats i and i + 1 are 1 - f and f there
    (SpatialBasis._axis for degree 1, the same operations)."""
    v = min(max(v, lo), hi)
    g = (v - lo) / ((hi - lo) / n)
    i = min(max(math.floor(g), 0), n - 1)
    return i, g - i


def checked_model(theta: Any, num_features: int, input_range: Any) -> tuple[np.ndarray, np.ndarray]:
    """(theta (3, num_features), input_range (2, 2)) as float arrays; ValueError if malformed."""
    theta = np.asarray(theta, dtype=float)
    rng = np.asarray(input_range, dtype=float)
    if theta.shape != (NUM_OUTPUTS, num_features):
        raise ValueError(f"theta must be (3, {num_features}), got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("theta must be finite")
    if rng.shape != (2, 2) or np.any(rng[:, 1] < rng[:, 0]):
        raise ValueError(f"input_range must be [[lo, hi], [lo, hi]], got {rng.tolist()}")
    return theta, rng


@dataclass
class PositionSlipModel:
    """The fleet's global position-aware model: theta (3, P) on ``features``; wheel inputs clipped
    to ``input_range`` (2, 2) seen in the data, positions to the extent, outputs to
    [-output_limit, output_limit] (as slip_map.PatchModel)."""

    theta: np.ndarray
    features: PositionFeatureMap
    input_range: np.ndarray
    num_samples: int = 0
    output_limit: float = OUTPUT_LIMIT

    def __post_init__(self) -> None:
        self.theta, self.input_range = checked_model(self.theta, self.features.num_features, self.input_range)

    def _inputs(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any):
        wl, wr, x, y = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (wheel_l, wheel_r, xs, ys)))
        shape = wl.shape
        wl, wr, x, y = (v.ravel() for v in (wl, wr, x, y))
        cl = np.clip(wl, *self.input_range[0])
        cr = np.clip(wr, *self.input_range[1])
        return shape, cl, cr, x, y, cl == wl, cr == wr

    def predict(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any) -> np.ndarray:
        """(3, N) slips at wheel speeds (rad/s) and positions (m); broadcast inputs, flattened."""
        _, cl, cr, x, y, _, _ = self._inputs(wheel_l, wheel_r, xs, ys)
        out = (self.features.transform(cl, cr, x, y) @ self.theta.T).T
        return np.clip(out, -self.output_limit, self.output_limit)

    def alpha_rate(self, wheel_l: Any, wheel_r: Any, xs: Any, ys: Any, dwl_dt: Any,
                   dwr_dt: Any) -> np.ndarray:
        """d alpha / dt along wheel-speed rates at fixed position (chain rule on the features;
        0 for a clipped input and while alpha is saturated), as PatchModel.predict_alpha_rate."""
        _, cl, cr, x, y, in_l, in_r = self._inputs(wheel_l, wheel_r, xs, ys)
        gl, gr = self.features.gradient_wheels(cl, cr, x, y)
        th = self.theta[2]
        rate = (gl @ th) * np.ravel(dwl_dt) * in_l + (gr @ th) * np.ravel(dwr_dt) * in_r
        alpha = self.features.transform(cl, cr, x, y) @ th
        return np.where(np.abs(alpha) > self.output_limit, 0.0, rate)

    def predict_with_rate(self, wheel_l: float, wheel_r: float, x: float, y: float, dwl_dt: float,
                          dwr_dt: float) -> tuple[np.ndarray, float]:
        """predict and alpha_rate at one point with the basis evaluated once (the controller's
        call, 50 times a second): ((3,) slips, d alpha / dt). With hats (spatial degree 1, the
        default) in plain floats over the four functions that are not zero there: numpy's cost
        per call was most of a position-aware controller's step. The two paths agree to rounding
        (the sums run in another order)."""
        if self.features.spatial.degree == 1 and self.features.modulated:
            return self._hat_point_with_rate(float(wheel_l), float(wheel_r), float(x), float(y),
                                             float(dwl_dt), float(dwr_dt))
        _, cl, cr, _, _, in_l, in_r = self._inputs(wheel_l, wheel_r, x, y)
        S = self.features.spatial.transform([float(x)], [float(y)])
        wheel = self.features.wheel
        X = self.features.assemble(wheel.transform(cl, cr), S)
        out = np.clip(X @ self.theta.T, -self.output_limit, self.output_limit)[0]
        rate = 0.0
        if dwl_dt != 0.0 or dwr_dt != 0.0:
            gl, gr = wheel.gradient(cl, cr)
            th = self.theta[2]
            alpha = float(X[0] @ th)
            if abs(alpha) <= self.output_limit:
                rate = float((self.features.assemble(gl, S)[0] @ th) * dwl_dt * in_l[0]
                             + (self.features.assemble(gr, S)[0] @ th) * dwr_dt * in_r[0])
        return out, rate

    def _hat_point_with_rate(self, wl: float, wr: float, x: float, y: float, dwl: float,
                             dwr: float) -> tuple[np.ndarray, float]:
        if not all(math.isfinite(v) for v in (wl, wr, x, y)):
            raise ValueError("wheel speeds and positions must be finite")
        cache = self.__dict__.get("_point")
        if cache is None:    # per model: its coefficients as lists, the layout of its columns
            fm = self.features
            cache = self.__dict__["_point"] = (
                self.theta.tolist(), self.input_range.tolist(), fm.global_terms, fm.modulated,
                len(fm.global_terms), fm.spatial.num_functions)
        theta, ((l_lo, l_hi), (r_lo, r_hi)), global_terms, modulated, ng, m = cache
        cl, cr = min(max(wl, l_lo), l_hi), min(max(wr, r_lo), r_hi)
        sp = self.features.spatial
        x0, y0, x1, y1 = sp.extent
        ix, fx = _hat(x, x0, x1, sp.nx)
        iy, fy = _hat(y, y0, y1, sp.ny)
        row = sp.nx + 1       # functions along x: the basis is ordered x fastest (transform)
        hats = ((iy * row + ix, (1.0 - fy) * (1.0 - fx)), (iy * row + ix + 1, (1.0 - fy) * fx),
                ((iy + 1) * row + ix, fy * (1.0 - fx)), ((iy + 1) * row + ix + 1, fy * fx))

        def dot(w: list[float], coef: list[float]) -> float:
            acc = 0.0
            for c, j in enumerate(global_terms):
                acc += w[j] * coef[c]
            for t, j in enumerate(modulated):
                base = ng + t * m
                for s, h in hats:
                    acc += w[j] * h * coef[base + s]
            return acc
        wheel = self.features.wheel
        w = wheel.row(cl, cr)
        lim = self.output_limit
        raw = [dot(w, coef) for coef in theta]
        out = np.array([min(max(v, -lim), lim) for v in raw])
        rate = 0.0
        if (dwl != 0.0 or dwr != 0.0) and abs(raw[2]) <= lim:
            gl, gr = wheel.gradient_row(cl, cr)
            rate = (dot(gl, theta[2]) * dwl * (cl == wl) + dot(gr, theta[2]) * dwr * (cr == wr))
        return out, rate

    def to_dict(self) -> dict[str, Any]:
        return {"theta": self.theta.tolist(), "features": self.features.to_dict(),
                "input_range": self.input_range.tolist(), "num_samples": int(self.num_samples),
                "output_limit": float(self.output_limit)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PositionSlipModel":
        try:
            return cls(np.asarray(d["theta"], dtype=float), PositionFeatureMap.from_dict(d["features"]),
                       np.asarray(d["input_range"], dtype=float), int(d.get("num_samples", 0)),
                       float(d.get("output_limit", OUTPUT_LIMIT)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad position model dict: {exc}") from None
