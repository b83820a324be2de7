"""Per-patch slip map: sample buffers, local IRLS fits and the models the controller uses.

One estimator per terrain patch; patch geometry comes only from the terrain object
(``slip_domain.terrain.TerrainMap``: ``patch_index(xs, ys)``, ``num_patches``).

Sample acceptance (``add_samples``), in this order, each rejected sample counted under the
first reason that applies:

1. ``non_finite``: any of t, x, y, wheel speeds, slips is NaN/inf.
2. ``time``: t not after the previous finite sample (duplicate or backwards time stamp).
3. ``warmup``: ``t - start < warmup_time`` (start = ``start_time``, or the first finite
   sample's t). The seed ramps the reference up over the first seconds; slip there is a
   transient, not a function of the wheel speeds.
4. ``wheel_range``: a wheel speed outside ``wheel_range`` (the seed keeps [0, 11] rad/s).
5. ``transient``: the measured wheel speeds changed faster than ``max_wheel_accel`` (rad/s^2)
   since the previous finite sample: ``max(|d wl|, |d wr|) / dt``. It removes start-up and
   recovery kicks, not normal driving. Normal driving is not smooth: the controller's feedback
   on the GPS noise moves the commanded wheels every step, so on the seed's loop at 50 Hz the
   one-step wheel accelerations have a median of 13 rad/s^2 and a 99.9th percentile of about
   60, with any strategy, no compensation included (docs/research/transient_rule.md). The default
   ``DEFAULT_MAX_WHEEL_ACCEL`` = 100 rad/s^2 (2 rad/s in one 20 ms step) lets all of that
   through. The former 20 rad/s^2 (14 sigma of the differentiated encoder noise alone)
   dropped 27 % of normal driving: the fit then saw only the steps where the feedback happened
   to be calm, and the controller, which predicts at every step, tracked 7-10 % worse in xy
   (docs/research/transient_rule.md). The test is skipped when the gap to the previous sample
   exceeds ``rate_max_dt`` (no meaningful rate).

Buffer policy (bounded memory): per patch, preallocated numpy arrays of
``max_samples_per_patch`` rows (time, wheel speeds, slips and the measured position, which
position-aware models need: ``patch_positions``). ``"recent"`` (default) keeps the most recent samples (ring
buffer, oldest overwritten) so the fit follows the current terrain and robot; ``"reservoir"``
keeps a uniform random subset of every sample ever accepted in the patch (Vitter's
algorithm R, seeded Generator), which keeps old wheel-speed regions represented.

Fitting (``fit``): a patch with fewer than ``min_samples`` samples (default p) or whose
normal equations are ill-conditioned (``irls.solve_information``) reports "no update" and
keeps its previous model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np

from slip_estimator.features import DEFAULT_WHEEL_RANGE, FeatureMap
from slip_estimator.information import NUM_OUTPUTS, OUTPUT_LIMIT, LocalInformation, PatchInformation
from slip_estimator.irls import DEFAULT_MAX_CONDITION, FitResult, fit_irls, residuals_of, reweighted_information

REJECT_REASONS = ("non_finite", "time", "warmup", "wheel_range", "transient")
BUFFER_POLICIES = ("recent", "reservoir")
# the transient rule's threshold (module docstring, rule 5): above the closed loop's own jitter
DEFAULT_MAX_WHEEL_ACCEL = 100.0   # rad/s^2


# --------------------------------------------------------------------------------------------
# Patch model
# --------------------------------------------------------------------------------------------
@dataclass
class PatchModel:
    """Fitted slip model of one patch.

    theta: (3, p) coefficients for (beta_l, beta_r, alpha) on ``feature_map``;
    input_range: (2, 2) [[wl_min, wl_max], [wr_min, wr_max]] rad/s seen in the fitted data
    (prediction inputs are clipped to it: no extrapolation of a cubic);
    num_samples: samples behind the fit; output_limit: outputs clipped to [-limit, limit].
    """

    patch: int
    theta: np.ndarray
    feature_map: FeatureMap
    input_range: np.ndarray
    num_samples: int = 0
    output_limit: float = OUTPUT_LIMIT
    fit_index: int = 0

    def __post_init__(self) -> None:
        self.theta = np.asarray(self.theta, dtype=float)
        self.input_range = np.asarray(self.input_range, dtype=float)
        p = self.feature_map.num_features
        if self.theta.shape != (NUM_OUTPUTS, p):
            raise ValueError(f"theta must have shape ({NUM_OUTPUTS}, {p}), got {self.theta.shape}")
        if not np.all(np.isfinite(self.theta)):
            raise ValueError("theta must be finite")
        if self.input_range.shape != (2, 2) or not np.all(np.isfinite(self.input_range)) \
                or np.any(self.input_range[:, 1] < self.input_range[:, 0]):
            raise ValueError(f"input_range must be finite [[lo, hi], [lo, hi]], got "
                             f"{self.input_range.tolist()}")
        if not self.output_limit > 0:
            raise ValueError(f"output_limit must be > 0, got {self.output_limit}")

    def predict_point(self, wheel_l: float, wheel_r: float) -> tuple[float, float, float]:
        """``predict`` at one point in plain floats (the controller's call, 50 times a second):
        inputs clipped to ``input_range``, outputs to the limit, the same operations as ``predict``
        but the dot products summed left to right (numpy's matmul may sum in another order: the
        two agree to rounding, test_slip_map checks it)."""
        (l_lo, l_hi), (r_lo, r_hi) = self.input_range.tolist()
        if not (math.isfinite(wheel_l) and math.isfinite(wheel_r)):
            raise ValueError("wheel speeds must be finite")
        row = self.feature_map.row(min(max(wheel_l, l_lo), l_hi), min(max(wheel_r, r_lo), r_hi))
        lim = self.output_limit
        out = []
        for coef in self.theta.tolist():
            acc = 0.0
            for c, f in zip(coef, row):
                acc += c * f
            out.append(min(max(acc, -lim), lim))
        return out[0], out[1], out[2]

    def _inputs(self, wheel_l: Any, wheel_r: Any):
        wl, wr = np.broadcast_arrays(np.asarray(wheel_l, dtype=float),
                                     np.asarray(wheel_r, dtype=float))
        shape = wl.shape
        wl, wr = wl.ravel(), wr.ravel()
        if not (np.all(np.isfinite(wl)) and np.all(np.isfinite(wr))):
            raise ValueError("wheel speeds must be finite")
        cl = np.clip(wl, *self.input_range[0])
        cr = np.clip(wr, *self.input_range[1])
        return shape, cl, cr, cl == wl, cr == wr

    def predict(self, wheel_l: Any, wheel_r: Any):
        """(beta_l, beta_r, alpha) at wheel speeds (rad/s), inputs clipped to ``input_range``,
        outputs to [-output_limit, output_limit]. Scalars in, floats out; arrays keep shape."""
        shape, cl, cr, _, _ = self._inputs(wheel_l, wheel_r)
        y = self.feature_map.transform(cl, cr) @ self.theta.T
        y = np.clip(y, -self.output_limit, self.output_limit)
        if shape == ():
            return float(y[0, 0]), float(y[0, 1]), float(y[0, 2])
        return tuple(y[:, k].reshape(shape) for k in range(NUM_OUTPUTS))

    def predict_alpha_rate(self, wheel_l: Any, wheel_r: Any, dwl_dt: Any, dwr_dt: Any):
        """d alpha / dt (rad/s) = d alpha/d wl * dwl/dt + d alpha/d wr * dwr/dt (chain rule on the
        features). Consistent with ``predict``: an input clipped to its range contributes 0,
        and the rate is 0 while alpha is saturated at the output limit."""
        shape, cl, cr, in_l, in_r = self._inputs(wheel_l, wheel_r)
        dl = np.broadcast_to(np.asarray(dwl_dt, dtype=float), shape).ravel()
        dr = np.broadcast_to(np.asarray(dwr_dt, dtype=float), shape).ravel()
        gl, gr = self.feature_map.gradient(cl, cr)
        th = self.theta[2]
        rate = (gl @ th) * dl * in_l + (gr @ th) * dr * in_r
        alpha = self.feature_map.transform(cl, cr) @ th
        rate = np.where(np.abs(alpha) > self.output_limit, 0.0, rate)
        return float(rate[0]) if shape == () else rate.reshape(shape)

    def to_dict(self) -> dict[str, Any]:
        return {"patch": int(self.patch), "theta": self.theta.tolist(),
                "feature_map": self.feature_map.to_dict(),
                "input_range": self.input_range.tolist(), "num_samples": int(self.num_samples),
                "output_limit": float(self.output_limit), "fit_index": int(self.fit_index)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "PatchModel":
        try:
            return cls(int(data["patch"]), np.asarray(data["theta"], dtype=float),
                       FeatureMap.from_dict(data["feature_map"]),
                       np.asarray(data["input_range"], dtype=float),
                       int(data.get("num_samples", 0)),
                       float(data.get("output_limit", OUTPUT_LIMIT)),
                       int(data.get("fit_index", 0)))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad patch model dict: {exc}") from None


@dataclass
class PatchFit:
    """Outcome of ``SlipMap.fit`` for one patch.

    updated: a new model was fitted; reason: "ok", "empty", "under_determined" or
    "ill_conditioned"; model: the new model, or the previous one kept (None if never fitted);
    result: the local ``FitResult`` (None for an empty patch).
    """

    patch: int
    updated: bool
    reason: str
    model: Optional[PatchModel]
    result: Optional[FitResult] = None


# --------------------------------------------------------------------------------------------
# Slip map
# --------------------------------------------------------------------------------------------
class SlipMap:
    """Samples, fits and models of every patch of ``terrain`` for one robot (module docstring)."""

    def __init__(self, terrain: Any = None, feature_map: Optional[FeatureMap] = None,
                 mode: str = "robust", *, weight: str = "huber", robot: int = 0,
                 max_samples_per_patch: int = 5000, buffer_policy: str = "recent",
                 rng: Optional[np.random.Generator] = None,
                 wheel_range: tuple[float, float] = DEFAULT_WHEEL_RANGE,
                 warmup_time: float = 5.0, start_time: Optional[float] = None,
                 max_wheel_accel: Optional[float] = DEFAULT_MAX_WHEEL_ACCEL, rate_max_dt: float = 0.5,
                 seed_iterations: int = 1, tol: float = 1e-8, max_iter: int = 100,
                 max_condition: float = DEFAULT_MAX_CONDITION, ridge: float = 0.0,
                 min_samples: Optional[int] = None,
                 output_limit: float = OUTPUT_LIMIT, extra_columns: int = 0) -> None:
        if terrain is None:
            from slip_domain.terrain import TerrainMap  # default map only; geometry stays there
            terrain = TerrainMap.seed_default()
        self.terrain = terrain
        self.feature_map = feature_map if feature_map is not None else \
            FeatureMap.full(3, wheel_range)
        if mode not in ("robust", "seed", "ols"):
            raise ValueError(f"mode must be 'robust', 'seed' or 'ols', got {mode!r}")
        if mode == "robust" and weight not in ("huber", "tukey"):
            raise ValueError(f"robust weight must be 'huber' or 'tukey', got {weight!r}")
        if buffer_policy not in BUFFER_POLICIES:
            raise ValueError(f"buffer_policy must be one of {BUFFER_POLICIES}, "
                             f"got {buffer_policy!r}")
        if int(max_samples_per_patch) < 1:
            raise ValueError(f"max_samples_per_patch must be >= 1, got {max_samples_per_patch}")
        lo, hi = float(wheel_range[0]), float(wheel_range[1])
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"wheel_range must be finite with hi > lo, got {wheel_range}")
        if not warmup_time >= 0 or not rate_max_dt > 0:
            raise ValueError("warmup_time must be >= 0 and rate_max_dt > 0")
        if int(extra_columns) != extra_columns or extra_columns < 0:
            raise ValueError(f"extra_columns must be an integer >= 0, got {extra_columns}")
        if max_wheel_accel is not None and not max_wheel_accel > 0:
            raise ValueError(f"max_wheel_accel must be > 0 or None, got {max_wheel_accel}")
        self.mode, self.weight, self.robot = mode, weight, int(robot)
        self.capacity = int(max_samples_per_patch)
        self.buffer_policy = buffer_policy
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self.wheel_range = (lo, hi)
        self.warmup_time, self.start_time = float(warmup_time), start_time
        self.max_wheel_accel, self.rate_max_dt = max_wheel_accel, float(rate_max_dt)
        self.fit_options = dict(mode=mode, weight=weight, iterations=int(seed_iterations),
                                tol=tol, max_iter=int(max_iter), max_condition=max_condition,
                                ridge=ridge)
        p = self.feature_map.num_features
        self.min_samples = p if min_samples is None else max(int(min_samples), p)
        self.output_limit = float(output_limit)

        P, C = int(terrain.num_patches), self.capacity
        self.num_patches = P
        self._t = np.zeros((P, C))                     # preallocated: memory never grows
        self._w = np.zeros((P, C, 2))                  # wheel_l, wheel_r (rad/s)
        self._y = np.zeros((P, C, NUM_OUTPUTS))        # beta_l, beta_r (m/s), alpha (rad)
        self._xy = np.zeros((P, C, 2))                 # measured position (m): position-aware models
        # per-sample columns the caller computes (the wheel-speed history terms)
        self.extra_columns = int(extra_columns)
        self._extra = np.zeros((P, C, self.extra_columns))
        self._seen = np.zeros(P, dtype=np.int64)       # samples ever accepted per patch
        self._size = np.zeros(P, dtype=np.int64)       # samples held per patch (<= capacity)
        self._prev: Optional[tuple[float, float, float]] = None  # last finite (t, wl, wr)
        self.accepted = 0
        self.rejected = {r: 0 for r in REJECT_REASONS}
        self.models: dict[int, PatchModel] = {}
        self.fits: dict[int, FitResult] = {}
        self.fit_index = 0

    # ---------------------------------------------------------------------------- samples
    def add_sample(self, t: float, x: float, y: float, wheel_l: float, wheel_r: float,
                   beta_l: float, beta_r: float, alpha: float, extra: Sequence[float] = ()) -> bool:
        """Offer one sample (s, m, m, rad/s, rad/s, m/s, m/s, rad); True if kept. ``extra``: its
        ``extra_columns`` values, stored with it (a non-finite one makes the sample non_finite).

        The same rules as add_samples, in plain floats: a node offers one sample per step, and
        the array version costs ~0.2 ms of numpy overhead for one (test_slip_map checks that
        both keep the same samples, slots and counts)."""
        vals = tuple(float(v) for v in (t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha))
        t, x, y, wl, wr, bl, br, al = vals
        extra = tuple(float(v) for v in extra)
        if len(extra) != self.extra_columns:
            raise ValueError(f"extra has {len(extra)} values, the map stores {self.extra_columns}")
        if not all(math.isfinite(v) for v in vals + extra):
            self.rejected["non_finite"] += 1
            return False
        if self.start_time is None:
            self.start_time = t
        prev, self._prev = self._prev, (t, wl, wr)
        reason = None
        if prev is not None and t - prev[0] <= 0:
            reason = "time"
        elif (t - self.start_time) < self.warmup_time:
            reason = "warmup"
        else:
            lo, hi = self.wheel_range
            if wl < lo or wl > hi or wr < lo or wr > hi:
                reason = "wheel_range"
            elif self.max_wheel_accel is not None and prev is not None and 0 < t - prev[0] <= self.rate_max_dt:
                if max(abs(wl - prev[1]), abs(wr - prev[2])) / (t - prev[0]) > self.max_wheel_accel:
                    reason = "transient"
        if reason is not None:
            self.rejected[reason] += 1
            return False
        self.accepted += 1
        patch = self.terrain.patch_at(x, y)
        seen, C = int(self._seen[patch]), self.capacity
        if self.buffer_policy == "recent":
            slot = seen % C
        else:                                          # reservoir, algorithm R
            slot = seen if seen < C else int(self._rng.integers(0, seen + 1))
        if slot < C:
            self._t[patch, slot] = t
            self._w[patch, slot] = (wl, wr)
            self._y[patch, slot] = (bl, br, al)
            self._xy[patch, slot] = (x, y)
            self._extra[patch, slot] = extra
        self._seen[patch] = seen + 1
        self._size[patch] = min(seen + 1, C)
        return True

    def add_samples(self, t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha, extra=None) -> np.ndarray:
        """Vectorised ``add_sample`` for samples in time order (``extra``: (N, extra_columns));
        returns the accepted mask."""
        cols = [np.atleast_1d(np.asarray(v, dtype=float))
                for v in (t, x, y, wheel_l, wheel_r, beta_l, beta_r, alpha)]
        n = cols[0].shape[0]
        if any(c.ndim != 1 or c.shape[0] != n for c in cols):
            raise ValueError("add_samples needs eight 1-D arrays of equal length")
        t, x, y, wl, wr, bl, br, al = cols
        ex = np.zeros((n, 0)) if extra is None else np.asarray(extra, dtype=float).reshape(n, -1)
        if ex.shape[1] != self.extra_columns:
            raise ValueError(f"extra has {ex.shape[1]} columns, the map stores {self.extra_columns}")
        finite = np.all(np.isfinite(np.stack(cols)), axis=0) & np.all(np.isfinite(ex), axis=1)
        code = np.zeros(n, dtype=int)                  # 0 accepted, else 1 + reason index
        code[~finite] = 1
        fi = np.flatnonzero(finite)
        if fi.size:
            if self.start_time is None:
                self.start_time = float(t[fi[0]])
            tt, wlf, wrf = t[fi], wl[fi], wr[fi]
            if self._prev is None:
                pt, pl, pr = np.nan, np.nan, np.nan
            else:
                pt, pl, pr = self._prev
            dt = tt - np.concatenate(([pt], tt[:-1]))
            dwl = wlf - np.concatenate(([pl], wlf[:-1]))
            dwr = wrf - np.concatenate(([pr], wrf[:-1]))
            self._prev = (float(tt[-1]), float(wlf[-1]), float(wrf[-1]))
            with np.errstate(invalid="ignore", divide="ignore"):
                bad_time = dt <= 0                     # NaN (first sample ever) is not bad
                rated = (dt > 0) & (dt <= self.rate_max_dt)
                step = np.maximum(np.abs(dwl), np.abs(dwr))
                rate = np.where(rated, step / np.where(rated, dt, 1.0), 0.0)
            warm = (tt - self.start_time) < self.warmup_time
            lo, hi = self.wheel_range
            out_range = (wlf < lo) | (wlf > hi) | (wrf < lo) | (wrf > hi)
            fast = (rate > self.max_wheel_accel) if self.max_wheel_accel is not None \
                else np.zeros(fi.size, dtype=bool)
            code[fi] = np.select([bad_time, warm, out_range, fast], [2, 3, 4, 5], 0)
        for k, reason in enumerate(REJECT_REASONS):
            self.rejected[reason] += int(np.count_nonzero(code == k + 1))
        acc = code == 0
        self.accepted += int(np.count_nonzero(acc))
        if np.any(acc):
            patches = np.asarray(self.terrain.patch_index(x[acc], y[acc]), dtype=np.intp)
            self._store(patches, t[acc], np.stack((wl[acc], wr[acc]), axis=1),
                        np.stack((bl[acc], br[acc], al[acc]), axis=1),
                        np.stack((x[acc], y[acc]), axis=1), ex[acc])
        return acc

    def _store(self, patches: np.ndarray, t: np.ndarray, w: np.ndarray, y: np.ndarray,
               xy: np.ndarray, extra: np.ndarray) -> None:
        C = self.capacity
        for patch in np.unique(patches):
            idx = np.flatnonzero(patches == patch)
            seen = int(self._seen[patch])
            if self.buffer_policy == "recent":
                m = idx.size
                keep = idx[-C:]                        # only the last C can survive
                slots = (seen + m - keep.size + np.arange(keep.size)) % C
            else:                                      # reservoir, algorithm R
                keep_l, slot_l = [], []
                for j, i in enumerate(idx):
                    c = seen + j                       # samples before this one
                    s = c if c < C else int(self._rng.integers(0, c + 1))
                    if s < C:
                        keep_l.append(i)
                        slot_l.append(s)
                keep = np.array(keep_l, dtype=np.intp)
                slots = np.array(slot_l, dtype=np.intp)
                m = idx.size
                if slots.size:                         # later samples win a shared slot
                    _, last = np.unique(slots[::-1], return_index=True)
                    sel = slots.size - 1 - last
                    keep, slots = keep[sel], slots[sel]
            self._t[patch, slots] = t[keep]
            self._w[patch, slots] = w[keep]
            self._y[patch, slots] = y[keep]
            self._xy[patch, slots] = xy[keep]
            self._extra[patch, slots] = extra[keep]
            self._seen[patch] = seen + m
            self._size[patch] = min(seen + m, C)

    @property
    def buffer_sizes(self) -> np.ndarray:
        """Samples held per patch (never above ``capacity``)."""
        return self._size.copy()

    @property
    def samples_seen(self) -> np.ndarray:
        """Samples ever accepted per patch."""
        return self._seen.copy()

    def patch_data(self, patch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, wheel_l, wheel_r, Y (N, 3)) held for ``patch`` (copies; "recent": oldest first)."""
        patch = int(patch)
        if not 0 <= patch < self.num_patches:
            raise ValueError(f"patch {patch} out of range [0, {self.num_patches})")
        n = int(self._size[patch])
        if self.buffer_policy == "recent" and self._seen[patch] > self.capacity:
            order = (int(self._seen[patch]) + np.arange(self.capacity)) % self.capacity
        else:
            order = np.arange(n)
        return (self._t[patch, order].copy(), self._w[patch, order, 0].copy(),
                self._w[patch, order, 1].copy(), self._y[patch, order].copy())

    def _order(self, patch: int) -> np.ndarray:
        """Slots of ``patch``'s samples, oldest first for "recent"."""
        patch = int(patch)
        if not 0 <= patch < self.num_patches:
            raise ValueError(f"patch {patch} out of range [0, {self.num_patches})")
        if self.buffer_policy == "recent" and self._seen[patch] > self.capacity:
            return (int(self._seen[patch]) + np.arange(self.capacity)) % self.capacity
        return np.arange(int(self._size[patch]))

    def patch_positions(self, patch: int) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) measured positions of the samples ``patch_data`` returns, in the same order."""
        order = self._order(patch)
        return self._xy[int(patch), order, 0].copy(), self._xy[int(patch), order, 1].copy()

    def patch_extra(self, patch: int) -> np.ndarray:
        """(N, extra_columns) extra values of the samples ``patch_data`` returns, in the same order."""
        return self._extra[int(patch), self._order(patch)].copy()

    def stats(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "rejected": dict(self.rejected),
                "buffer_sizes": self._size.tolist(), "fit_index": self.fit_index}

    # ---------------------------------------------------------------------------- fitting
    def fit(self, previous: Optional[dict[int, PatchModel]] = None) -> dict[int, PatchFit]:
        """Refit every patch from its buffer. A patch that is empty, has fewer than
        ``min_samples`` samples, or is ill-conditioned reports no update and keeps its
        previous model (``previous``, default: this map's current models)."""
        prev = dict(self.models if previous is None else previous)
        self.fit_index += 1
        out: dict[int, PatchFit] = {}
        for patch in range(self.num_patches):
            n = int(self._size[patch])
            if n == 0:
                self.fits.pop(patch, None)
                out[patch] = PatchFit(patch, False, "empty", prev.get(patch))
                continue
            _, wl, wr, Y = self.patch_data(patch)
            res = fit_irls(self.feature_map.transform(wl, wr), Y, **self.fit_options)
            self.fits[patch] = res
            if n < self.min_samples:
                out[patch] = PatchFit(patch, False, "under_determined", prev.get(patch), res)
            elif not res.ok:
                out[patch] = PatchFit(patch, False, "ill_conditioned", prev.get(patch), res)
            else:
                rng = np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]])
                model = PatchModel(patch, res.theta, self.feature_map, rng, n,
                                   self.output_limit, self.fit_index)
                out[patch] = PatchFit(patch, True, "ok", model, res)
        self.models = {p: f.model for p, f in out.items() if f.model is not None}
        for p, m in prev.items():                      # keep models of patches not in terrain
            self.models.setdefault(p, m)
        return out

    def local_information(self) -> LocalInformation:
        """This robot's normal equations per patch from the last ``fit`` (the weights of its
        local IRLS), for consensus. Includes patches whose local fit gave no update: their
        information is still valid data for the pooled fit."""
        return LocalInformation(self.robot, self.fit_index,
                                {p: PatchInformation(r.info.F.copy(), r.info.a.copy(),
                                                     r.info.num_samples)
                                 for p, r in sorted(self.fits.items())})

    def residuals_against(self, patch: int, theta: np.ndarray) -> np.ndarray:
        """Residuals (3, N) of this robot's samples of ``patch`` against a (global) theta;
        for agreeing on the global scale in distributed IRLS."""
        _, wl, wr, Y = self.patch_data(patch)
        if Y.shape[0] == 0:
            return np.zeros((NUM_OUTPUTS, 0))
        return residuals_of(self.feature_map.transform(wl, wr), Y, theta)

    def information_against(self, thetas: dict[int, np.ndarray], scales: dict[int, np.ndarray],
                            kind: str = "huber") -> LocalInformation:
        """One round of distributed IRLS: this robot's information per patch, re-weighted
        against the agreed global theta and scale of each patch (``slip_estimator.fleet_irls``
        does the same on arrays)."""
        out: dict[int, PatchInformation] = {}
        for patch, theta in thetas.items():
            _, wl, wr, Y = self.patch_data(patch)
            if Y.shape[0] == 0:
                out[patch] = PatchInformation.zeros(self.feature_map.num_features)
                continue
            info, _ = reweighted_information(self.feature_map.transform(wl, wr), Y, theta,
                                             scales[patch], kind)
            out[patch] = info
        return LocalInformation(self.robot, self.fit_index, out)

    def model_at(self, x: float, y: float) -> Optional[PatchModel]:
        """Model of the patch under (x, y) (nearest patch outside the map), or None."""
        return self.models.get(int(self.terrain.patch_at(x, y)))
