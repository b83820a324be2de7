"""Local iteratively reweighted least squares for the three slip outputs (seed Algorithm 1).

Model: ``Y[:, k] = X @ theta[k] + e_k`` for the outputs k = (beta_l, beta_r, alpha); the three
outputs share the feature matrix X (N, p) and each has its own weight vector w_k (N,). The
seed writes this with ``X_exp = kron(I_3, X)`` and a 3N x 3N diagonal W (Algorithm 1, lines
16-27). That matrix is block diagonal, so we only ever form the three p x p blocks

    F_k = X' diag(w_k) X = (X * w_k[:, None]).T @ X        a_k = (X * w_k[:, None]).T @ y_k

at O(N p^2) cost and O(N p) memory (never kron(I_3, X), never an N x N matrix).

Modes of ``fit_irls``:

- ``"seed"``: Algorithm 1 as written. ``iterations`` weighted solves; the first is OLS (w = 1),
  then w_k = 1 / |r_k + 1e-10| (lines 29-36; this is the IRLS of least absolute deviations).
  No stopping test. Returns F, a of the last solve and theta = F^-1 a (line 40).
- ``"robust"`` (default): an M-estimator. Start from OLS; each iteration takes the scale of each
  output as the MAD of its residuals about zero, ``s_k = median|r_k| / 0.6745`` (as statsmodels'
  RLM), and Huber weights with k = 1.345 (95 % Gaussian efficiency). ``weight="tukey"`` then
  continues from the converged Huber fit with Tukey bisquare weights, c = 4.685 (the bisquare is
  not convex, so it needs a good start). Stops when the relative change of theta,
  ``max_k ||theta_k(new) - theta_k||_inf / ||theta_k(new)||_inf``, is below ``tol``, or after
  ``max_iter`` reweightings per phase.
- ``"ols"``: one unit-weight solve.

Every solve goes through ``solve_information``, which refuses under-determined or
ill-conditioned blocks (returns None) instead of returning a meaningless theta.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from slip_estimator.information import NUM_OUTPUTS, PatchInformation

HUBER_K = 1.345          # Huber threshold in scale units (95 % efficiency at the Gaussian)
TUKEY_C = 4.685          # bisquare threshold in scale units (95 % efficiency at the Gaussian)
MAD_NORMAL = 0.6744897501960817  # Phi^-1(3/4): makes the MAD consistent for a Gaussian sigma
SEED_EPS = 1e-10         # seed Algorithm 1, lines 30-32: 1 / |r + 1e-10|
SCALE_FLOOR = 1e-12      # a residual scale below this (exact fit) is clamped: avoids 0 / 0
DEFAULT_MAX_CONDITION = 1e10  # bound on the condition number of a Jacobi-scaled F block

MODES = ("robust", "seed", "ols")
WEIGHT_KINDS = ("huber", "tukey", "seed", "ols")


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
def _check_xy(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2:
        raise ValueError(f"X must be 2-D (N, p), got shape {X.shape}")
    if Y.shape != (X.shape[0], NUM_OUTPUTS):
        raise ValueError(f"Y must have shape ({X.shape[0]}, {NUM_OUTPUTS}), got {Y.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("X and Y must be finite")
    return X, Y


# Row blocks (``row_blocks``): only for this many features or more (a small dense block is one
# BLAS call; grouping its rows costs more than it saves), and only when the blocks' products
# cost at most this share of the dense product.
ROW_BLOCK_MIN_FEATURES = 32
ROW_BLOCK_MAX_COST = 0.25

RowBlocks = list[tuple[np.ndarray, np.ndarray]]


def row_blocks(X: np.ndarray) -> Optional[RowBlocks]:
    """The rows of a sparse feature matrix X (N, p) grouped by the columns they are non-zero in:
    [(rows, columns)], or None when that does not pay (few features, or dense rows).

    The position-aware map's rows are non-zero only in the global wheel terms and the few
    spatial functions of the sample's cell (19 of 154 with hats), and the rows of one cell share
    those columns, so X'WX is a sum of small dense products, one per cell: O(N c^2) for c
    non-zero columns instead of O(N p^2). The grouping is a function of X alone, so every caller
    (a robot, the fleet's pure loop) gets the same blocks and the same floats."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] < ROW_BLOCK_MIN_FEATURES or X.shape[0] == 0:
        return None
    n, p = X.shape
    nonzero = X != 0.0
    packed = np.ascontiguousarray(np.packbits(nonzero, axis=1))
    patterns = packed.view(np.dtype((np.void, packed.shape[1]))).ravel()
    _, inverse = np.unique(patterns, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    starts = np.flatnonzero(np.diff(inverse[order])) + 1
    blocks = [(rows, np.flatnonzero(nonzero[rows[0]])) for rows in np.split(order, starts)]
    cost = sum(len(rows) * len(cols) ** 2 for rows, cols in blocks)
    if cost > ROW_BLOCK_MAX_COST * n * p * p:
        return None
    return blocks


def information(X: np.ndarray, Y: np.ndarray, weights: Optional[np.ndarray] = None,
                blocks: Optional[RowBlocks] = None) -> PatchInformation:
    """Weighted normal equations, one block per output (seed Algorithm 1 lines 25-26).

    ``weights`` is (3, N) (one vector per output), (N,) (shared) or None (OLS). ``blocks``: X's
    ``row_blocks``, when the caller already has them (found here otherwise); with blocks the
    products skip X's zeros (equal to the dense product to rounding).
    """
    X, Y = _check_xy(X, Y)
    n, p = X.shape
    if weights is None:
        w = np.ones((NUM_OUTPUTS, n))
    else:
        w = np.broadcast_to(np.asarray(weights, dtype=float), (NUM_OUTPUTS, n))
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights must be finite and non-negative")
    if blocks is None:
        blocks = row_blocks(X)
    if blocks is not None:
        F = np.zeros((NUM_OUTPUTS, p, p))
        a = np.zeros((NUM_OUTPUTS, p))
        for rows, cols in blocks:
            Xg = X[rows][:, cols]                  # (rows, c): the block's non-zero columns
            XgT = np.ascontiguousarray(Xg.T)
            wg, Yg = w[:, rows], Y[rows]
            at = np.ix_(cols, cols)
            for k in range(NUM_OUTPUTS):
                Xw = XgT * wg[k]
                F[k][at] += Xw @ Xg
                a[k, cols] += Xw @ Yg[:, k]
    else:
        F = np.empty((NUM_OUTPUTS, p, p))
        a = np.empty((NUM_OUTPUTS, p))
        for k in range(NUM_OUTPUTS):
            Xw = X * w[k][:, None]           # (N, p): never diag(w) or kron(I3, X)
            F[k] = Xw.T @ X
            a[k] = Xw.T @ Y[:, k]
    F = 0.5 * (F + F.transpose(0, 2, 1))  # exact symmetry, so eigvalsh/consensus see one matrix
    return PatchInformation(F, a, int(n))


def mad_scale(residuals: np.ndarray, floor: float = SCALE_FLOOR) -> np.ndarray:
    """Robust scale of each row of ``residuals`` (..., N): median(|r|) / 0.6745, at least ``floor``.

    Centred at zero, as statsmodels' RLM: the residuals of a fit with an intercept are centred.
    """
    r = np.asarray(residuals, dtype=float)
    if r.shape[-1] == 0:
        return np.full(r.shape[:-1], np.nan)
    return np.maximum(np.median(np.abs(r), axis=-1) / MAD_NORMAL, floor)


def weights_for(residuals: np.ndarray, scale, kind: str = "huber", *,
                huber_k: float = HUBER_K, tukey_c: float = TUKEY_C) -> np.ndarray:
    """IRLS weights for ``residuals`` (..., N), ``scale`` broadcastable to residuals.shape[:-1].

    kind: ``huber`` (min(1, k/|u|)), ``tukey`` ((1 - (u/c)^2)^2 for |u| < c, else 0),
    ``seed`` (1 / |r + 1e-10|, scale ignored; seed Algorithm 1), ``ols`` (ones); u = r / scale.
    Used by the local fit and by the distributed IRLS (each robot, its own residuals, the
    agreed global scale).
    """
    r = np.asarray(residuals, dtype=float)
    if kind == "ols":
        return np.ones_like(r)
    if kind == "seed":
        return 1.0 / np.abs(r + SEED_EPS)
    if kind not in WEIGHT_KINDS:
        raise ValueError(f"weight kind must be one of {WEIGHT_KINDS}, got {kind!r}")
    s = np.asarray(scale, dtype=float)
    if np.any(~np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"scale must be finite and > 0, got {s}")
    u = np.abs(r / s[..., None]) if s.ndim else np.abs(r / s)
    if kind == "huber":
        w = np.ones_like(u)
        big = u > huber_k
        w[big] = huber_k / u[big]
        return w
    t = np.clip(1.0 - (u / tukey_c) ** 2, 0.0, None)
    return t * t


def residuals_of(X: np.ndarray, Y: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Residuals (3, N) of Y (N, 3) against X (N, p) and theta (3, p)."""
    return (np.asarray(Y, dtype=float) - np.asarray(X, dtype=float) @ np.asarray(theta).T).T


def reweighted_information(X: np.ndarray, Y: np.ndarray, theta: np.ndarray, scale,
                           kind: str = "huber", *, huber_k: float = HUBER_K,
                           tukey_c: float = TUKEY_C) -> tuple[PatchInformation, np.ndarray]:
    """Information of (X, Y) with weights of the residuals against a given theta (and scale).

    One robot's share in a round of distributed IRLS. Returns (info, weights (3, N)).
    """
    w = weights_for(residuals_of(X, Y, theta), scale, kind, huber_k=huber_k, tukey_c=tukey_c)
    return information(X, Y, w), w


def _jacobi_scaled(info: PatchInformation, ridge: float):
    """(S, s, ok): S = D^-1/2 F D^-1/2 + ridge I per block with D = diag(F); ok False if a
    diagonal entry is not positive (a feature with no weighted data: rank-deficient)."""
    d = np.einsum("kii->ki", info.F)
    if not np.all(np.isfinite(info.F)) or not np.all(np.isfinite(info.a)) or np.any(d <= 0):
        return None, None, False
    s = np.sqrt(d)
    S = info.F / (s[:, :, None] * s[:, None, :])
    if ridge:
        S = S + ridge * np.eye(info.num_features)
    return S, s, True


def condition_numbers(info: PatchInformation, ridge: float = 0.0) -> np.ndarray:
    """2-norm condition number of each Jacobi-scaled F block (3,); inf when singular.

    Scaling by the diagonal makes the number independent of the units and scaling of the
    features (the seed's unscaled wl^3 would otherwise report ~1e9 for a benign problem).
    """
    S, _, ok = _jacobi_scaled(info, ridge)
    if not ok:
        return np.full(NUM_OUTPUTS, np.inf)
    eig = np.linalg.eigvalsh(S)
    lo, hi = eig[:, 0], eig[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(lo > 0, hi / np.where(lo > 0, lo, 1.0), np.inf)


def solve_information(info: PatchInformation, max_condition: float = DEFAULT_MAX_CONDITION,
                      ridge: float = 0.0, refuse_as_plain: bool = False) -> Optional[np.ndarray]:
    """theta (3, p) = F^-1 a block by block (seed Algorithm 1 line 27), or None.

    None when the problem is under-determined (``num_samples < p``, or a block rank-deficient)
    or ill-conditioned: the condition number of any Jacobi-scaled block
    ``D^-1/2 F D^-1/2`` (D = diag F) exceeds ``max_condition`` (default 1e10: beyond it the
    solve loses more than 10 of 16 digits and the coefficients are dominated by noise).
    ``ridge`` >= 0 solves ``(F + ridge D) theta = a`` instead (ridge relative to the diagonal,
    so it is scale-free); the condition test applies to the ridged matrix, or with
    ``refuse_as_plain`` to the plain one (what the plain solve refuses stays refused; the ridged
    block's eigenvalues less the ridge are the plain one's).
    """
    if ridge < 0 or not np.isfinite(ridge):
        raise ValueError(f"ridge must be finite and >= 0, got {ridge}")
    p = info.num_features
    if info.num_samples < p:
        return None
    S, s, ok = _jacobi_scaled(info, ridge)
    if not ok:
        return None
    eig = np.linalg.eigvalsh(S)
    if refuse_as_plain:
        eig = eig - ridge
    if np.any(eig[:, 0] <= 0) or np.any(eig[:, -1] > max_condition * eig[:, 0]):
        return None
    y = np.linalg.solve(S, (info.a / s)[..., None])[..., 0]
    return y / s


def relative_change(new: np.ndarray, old: np.ndarray) -> float:
    """max over outputs of ||new_k - old_k||_inf / ||new_k||_inf (0 when both are zero)."""
    num = np.max(np.abs(new - old), axis=1)
    den = np.max(np.abs(new), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.where(num > 0, np.inf, 0.0))
    return float(np.max(rel))


# --------------------------------------------------------------------------------------------
# Local fit
# --------------------------------------------------------------------------------------------
@dataclass
class FitResult:
    """Outcome of a local fit.

    info: normal equations with the final weights (theta = F^-1 a when theta is not None);
    theta: (3, p) or None (under-determined / ill-conditioned, see ``solve_information``);
    weights: (3, N) weights in ``info``; scale: (3,) residual scale behind those weights
    (seed/ols modes: MAD of the final residuals, a diagnostic only); iterations: number of
    weighted solves (the OLS start counts as one); converged: stopping test met (seed mode:
    True once its fixed iterations ran); condition: largest scaled condition number of the
    blocks in ``info``; mode, weight: what was run.
    """

    info: PatchInformation
    theta: Optional[np.ndarray]
    weights: np.ndarray
    scale: np.ndarray
    iterations: int
    converged: bool
    condition: float
    mode: str = "robust"
    weight: str = "huber"

    @property
    def ok(self) -> bool:
        return self.theta is not None


def fit_irls(X: np.ndarray, Y: np.ndarray, mode: str = "robust", *, weight: str = "huber",
             iterations: int = 1, tol: float = 1e-8, max_iter: int = 100,
             huber_k: float = HUBER_K, tukey_c: float = TUKEY_C,
             max_condition: float = DEFAULT_MAX_CONDITION, ridge: float = 0.0,
             scale_floor: float = SCALE_FLOOR) -> FitResult:
    """Fit theta (3, p) to X (N, p), Y (N, 3) by IRLS; see the module docstring for the modes.

    ``iterations`` is the seed's fixed iteration count (mode "seed"); ``tol``/``max_iter`` are
    the stopping test and per-phase cap of mode "robust"; ``weight`` is "huber" or "tukey".
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "robust" and weight not in ("huber", "tukey"):
        raise ValueError(f"robust weight must be 'huber' or 'tukey', got {weight!r}")
    if int(iterations) < 1 or int(max_iter) < 1:
        raise ValueError("iterations and max_iter must be >= 1")
    X, Y = _check_xy(X, Y)
    n = X.shape[0]
    solve = lambda inf: solve_information(inf, max_condition, ridge)  # noqa: E731
    cond = lambda inf: float(np.max(condition_numbers(inf, ridge)))   # noqa: E731

    w = np.ones((NUM_OUTPUTS, n))
    info = information(X, Y, w)
    theta = solve(info)
    used = "ols" if mode != "robust" else weight
    if theta is None:
        return FitResult(info, None, w, np.full(NUM_OUTPUTS, np.nan), 1, False, cond(info),
                         mode, used)
    its = 1

    def diag_scale(th: np.ndarray) -> np.ndarray:
        return mad_scale(residuals_of(X, Y, th), scale_floor)

    if mode == "ols":
        return FitResult(info, theta, w, diag_scale(theta), 1, True, cond(info), mode, "ols")

    if mode == "seed":
        used = "seed"
        for _ in range(int(iterations) - 1):           # Algorithm 1: loop of `iterations`
            w_new = weights_for(residuals_of(X, Y, theta), None, "seed")
            info_new = information(X, Y, w_new)
            theta_new = solve(info_new)
            if theta_new is None:                       # keep the last well-posed solve
                return FitResult(info, theta, w, diag_scale(theta), its, False, cond(info),
                                 mode, used)
            w, info, theta = w_new, info_new, theta_new
            its += 1
        return FitResult(info, theta, w, diag_scale(theta), its, True, cond(info), mode, used)

    # robust: Huber from OLS, then optionally Tukey from the converged Huber fit
    phases = ("huber",) if weight == "huber" else ("huber", "tukey")
    scale = diag_scale(theta)
    converged = False
    for phase in phases:
        converged = False
        for _ in range(int(max_iter)):
            r = residuals_of(X, Y, theta)
            s = mad_scale(r, scale_floor)
            w_new = weights_for(r, s, phase,
                                huber_k=huber_k, tukey_c=tukey_c)
            info_new = information(X, Y, w_new)
            theta_new = solve(info_new)
            if theta_new is None:
                return FitResult(info, theta, w, scale, its, False, cond(info), mode, weight)
            change = relative_change(theta_new, theta)
            w, info, theta, scale = w_new, info_new, theta_new, s
            its += 1
            if change < tol:
                converged = True
                break
    return FitResult(info, theta, w, scale, its, converged, cond(info), mode, weight)
