"""Average consensus on slip information and distributed IRLS (seed section III-C, eq. 17-18).

Each robot i holds, per terrain patch, the normal equations of its own data, F_i (3 blocks
p x p) and a_i (3 x p). The pooled (centralised) weighted least-squares fit on the data of all
robots is theta = (sum_i F_i)^-1 (sum_i a_i); average consensus gives every robot
(1/n) sum_i F_i and (1/n) sum_i a_i, and the factor 1/n cancels in theta. So consensus on
information gives exactly the centralised fit *for fixed weights* (OLS, or weights agreed on).

Averaging the information of locally converged IRLS fits once (the seed's scheme,
``one_shot_average``) is not the pooled robust fit: each robot's weights come from residuals
against its own local theta and its own local scale. ``distributed_irls`` fixes that with an
outer loop: each robot re-weights its own samples against the shared global theta and a shared
global residual scale, the information is agreed again, and so on to the fixed point, which is
the centralised robust fit (same stopping rule, same number of outer iterations).

Global scale: the centralised robust fit uses s_k = median(|r_k|) / 0.6745 over the pooled
residuals of output k. A median is not a sum, so it is agreed by a distributed selection on
residual counts (``distributed_median_abs``): all robots bracket the target order statistic(s)
with a histogram on shared bin edges; the histograms are sums of integers, agreed by consensus
and rounded (exact once the consensus error is below 0.5 count); the bracket shrinks by the
number of bins each round; when it holds a single residual, a consensus on (count, sum of the
residuals in the bracket) yields that residual's value. The bracket's upper end starts at the
largest |r|, agreed by max-consensus (exact after diameter rounds). For an even pooled count
both middle order statistics are found and averaged, as numpy.median does. Cost per round:
3 outputs x 2 targets x ``bins`` counts (a few rounds per outer iteration).

Arrays "stacked over robots" have robot as the leading axis (n, ...).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence, Union

import numpy as np

from slip_estimator.information import NUM_OUTPUTS, LocalInformation, PatchInformation
from slip_estimator.irls import DEFAULT_MAX_CONDITION, fit_irls, relative_change, solve_information

SCHEMES = ("exact", "max_degree", "metropolis", "nulling")
Values = Union[np.ndarray, Sequence[np.ndarray]]


# --------------------------------------------------------------------------------------------
# Graphs and weights
# --------------------------------------------------------------------------------------------
def _check_adjacency(adj: np.ndarray) -> np.ndarray:
    A = np.asarray(adj)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
        raise ValueError(f"adjacency must be a non-empty square matrix, got shape {A.shape}")
    A = (A != 0).astype(float)
    if np.any(np.diag(A)):
        raise ValueError("adjacency must have a zero diagonal (no self-loops)")
    if not np.array_equal(A, A.T):
        raise ValueError("adjacency must be symmetric (undirected links)")
    return A


def ring_adjacency(n: int) -> np.ndarray:
    """Adjacency (n, n) of the seed's chain ring: robot i talks to i-1 and i+1 (mod n)."""
    if int(n) != n or n < 1:
        raise ValueError(f"number of robots must be an integer >= 1, got {n}")
    n = int(n)
    A = np.zeros((n, n))
    for i in range(n):
        for j in ((i - 1) % n, (i + 1) % n):
            if j != i:
                A[i, j] = 1.0
    return A


def is_connected(adj: np.ndarray) -> bool:
    A = _check_adjacency(adj)
    seen = np.zeros(A.shape[0], dtype=bool)
    seen[0] = True
    frontier = seen.copy()
    while frontier.any():
        nxt = (A[frontier].sum(axis=0) > 0) & ~seen
        seen |= nxt
        frontier = nxt
    return bool(seen.all())


def max_degree_weights(adj: np.ndarray) -> np.ndarray:
    """Seed eq. 17: q_ij = 1/n for neighbours, q_ii = 1 - d_i/n, 0 otherwise."""
    A = _check_adjacency(adj)
    n = A.shape[0]
    Q = A / n
    np.fill_diagonal(Q, 1.0 - A.sum(axis=1) / n)
    return Q


def metropolis_weights(adj: np.ndarray) -> np.ndarray:
    """Metropolis-Hastings weights: q_ij = 1 / (1 + max(d_i, d_j)) for neighbours,
    q_ii = 1 - sum_j q_ij. Symmetric and doubly stochastic; only local degrees needed."""
    A = _check_adjacency(adj)
    d = A.sum(axis=1)
    Q = A / (1.0 + np.maximum(d[:, None], d[None, :]))
    np.fill_diagonal(Q, 1.0 - Q.sum(axis=1))
    return Q


def convergence_factor(Q: np.ndarray) -> float:
    """Spectral radius of Q - 11'/n: the per-step contraction of the disagreement."""
    Q = np.asarray(Q, dtype=float)
    n = Q.shape[0]
    return float(np.max(np.abs(np.linalg.eigvals(Q - np.ones((n, n)) / n))))


def laplacian_nulling_steps(adj: np.ndarray) -> list[np.ndarray]:
    """Finite-time exact averaging: steps I - L / lambda for each distinct non-zero Laplacian
    eigenvalue lambda; their product is 11'/n (on the 5-ring: 2 steps)."""
    A = _check_adjacency(adj)
    if not is_connected(A):
        raise ValueError("graph is not connected: no consensus on the global average")
    L = np.diag(A.sum(axis=1)) - A
    lam = np.linalg.eigvalsh(L)
    distinct: list[float] = []
    for v in lam[1:]:
        if not distinct or abs(v - distinct[-1]) > 1e-9 * max(1.0, abs(v)):
            distinct.append(float(v))
    n = A.shape[0]
    return [np.eye(n) - L / v for v in distinct]


# --------------------------------------------------------------------------------------------
# Consensus iterations
# --------------------------------------------------------------------------------------------
def consensus_step(values: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Seed eq. 18 for arrays stacked over robots (n, ...):
    x_i(k+1) = x_i(k) + sum_j q_ij (x_j(k) - x_i(k))."""
    x = np.asarray(values, dtype=float)
    Q = np.asarray(Q, dtype=float)
    if Q.shape != (x.shape[0], x.shape[0]):
        raise ValueError(f"Q must be ({x.shape[0]}, {x.shape[0]}), got {Q.shape}")
    Qo = Q - np.diag(np.diag(Q))  # the j = i term of eq. 18 is zero
    flat = x.reshape(x.shape[0], -1)
    out = flat + Qo @ flat - Qo.sum(axis=1)[:, None] * flat
    return out.reshape(x.shape)


def _disagreement(x: np.ndarray, ref: float) -> float:
    mean = x.mean(axis=0)
    den = float(np.max(np.abs(mean))) if mean.size else 0.0
    den = den if den > 0 else ref
    dev = float(np.max(np.abs(x - mean))) if x.size else 0.0
    return dev / den if den > 0 else dev


def iterate_consensus(values: Values, Q: np.ndarray, tol: float = 1e-9, max_iter: int = 10000
                      ) -> tuple[Values, int]:
    """Repeat seed eq. 18 until every robot is within ``tol`` of the average.

    ``values``: one array stacked over robots (n, ...), or a list/tuple of such arrays (e.g.
    F, a and sample counts, iterated together, each tested against its own magnitude).
    Stopping test (checked before each step): max_i ||x_i - mean||_inf <= tol * ||mean||_inf
    for every array. Returns (values, iterations); iterations == max_iter means tol was not
    reached (e.g. a disconnected graph).
    """
    single = isinstance(values, np.ndarray)
    xs = [np.asarray(values, dtype=float)] if single else [np.asarray(v, float) for v in values]
    refs = [float(np.max(np.abs(x))) if x.size else 0.0 for x in xs]
    it = 0
    while it < max_iter and any(_disagreement(x, r) > tol for x, r in zip(xs, refs)):
        xs = [consensus_step(x, Q) for x in xs]
        it += 1
    if single:
        return xs[0], it
    return (tuple(xs) if isinstance(values, tuple) else xs), it


def max_consensus(values: np.ndarray, adj: np.ndarray) -> tuple[np.ndarray, int]:
    """x_i <- max(x_i, max over neighbours x_j), until nothing changes (exact after at most
    diameter rounds). Used to agree on a bracket for the residual scale and on stopping."""
    A = _check_adjacency(adj).astype(bool)
    x = np.array(values, dtype=float)
    for it in range(A.shape[0]):
        nb = np.stack([x[A[i]].max(axis=0) if A[i].any() else x[i] for i in range(len(x))])
        new = np.maximum(x, nb)
        if np.array_equal(new, x):
            return x, it
        x = new
    return x, A.shape[0]


def exact_average(values: np.ndarray) -> np.ndarray:
    """What the two-pass token gives (every robot holds every x_j): each row is the mean."""
    x = np.asarray(values, dtype=float)
    return np.broadcast_to(x.mean(axis=0), x.shape).copy()


# --------------------------------------------------------------------------------------------
# Information helpers
# --------------------------------------------------------------------------------------------
def sum_information(infos: Sequence[PatchInformation]) -> PatchInformation:
    """Exact pooled normal equations: sum of F, a and sample counts."""
    if len(infos) == 0:
        raise ValueError("need at least one PatchInformation")
    p = infos[0].num_features
    if any(i.num_features != p for i in infos):
        raise ValueError("all PatchInformation must have the same number of features")
    total = PatchInformation.zeros(p)
    for inf in infos:
        total = total + inf
    return total


def global_estimate(infos: Union[PatchInformation, Sequence[PatchInformation]],
                    max_condition: float = DEFAULT_MAX_CONDITION,
                    ridge: float = 0.0) -> Optional[np.ndarray]:
    """theta (3, p) = F^-1 a of the pooled information (seed Algorithm 1 line 27 on the
    consensus F, a), or None if under-determined / ill-conditioned.

    Accepts the per-robot list (summed here) or one already agreed PatchInformation. An
    average (F/n, a/n) gives the same theta as the sum; its ``num_samples`` must still be the
    pooled count for the under-determination test.
    """
    info = infos if isinstance(infos, PatchInformation) else sum_information(infos)
    return solve_information(info, max_condition, ridge)


def stack_information(infos: Sequence[PatchInformation]
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F (n, 3, p, p), a (n, 3, p), counts (n,)) stacked over robots."""
    return (np.stack([i.F for i in infos]), np.stack([i.a for i in infos]),
            np.array([float(i.num_samples) for i in infos]))


def _weights_for_scheme(scheme: str, adj: np.ndarray) -> np.ndarray:
    if scheme == "max_degree":
        return max_degree_weights(adj)
    if scheme == "metropolis":
        return metropolis_weights(adj)
    raise ValueError(f"consensus scheme must be one of {SCHEMES}, got {scheme!r}")


def make_sum_agreement(n: int, scheme: str = "exact", adjacency: Optional[np.ndarray] = None,
                       tol: float = 1e-12, max_iter: int = 100000
                       ) -> Callable[..., tuple[list[np.ndarray], int]]:
    """A function agree(*arrays stacked over robots) -> (each robot's estimate of the sum over
    robots, consensus iterations). scheme: "exact" (two-pass token: exact sum, 0 iterations),
    "max_degree" (seed eq. 17), "metropolis", "nulling" (finite-time Laplacian steps);
    the iterative ones return n times the agreed average."""
    if scheme not in SCHEMES:
        raise ValueError(f"consensus scheme must be one of {SCHEMES}, got {scheme!r}")
    adj = ring_adjacency(n) if adjacency is None else _check_adjacency(adjacency)
    if adj.shape[0] != n:
        raise ValueError(f"adjacency is for {adj.shape[0]} robots, have {n}")
    if scheme != "exact" and not is_connected(adj):
        raise ValueError("graph is not connected: no consensus on the global average")

    if scheme == "exact":
        def agree(*arrays):
            return [np.broadcast_to(np.sum(x, axis=0), np.shape(x)).copy() for x in arrays], 0
    elif scheme == "nulling":
        steps = laplacian_nulling_steps(adj)

        def agree(*arrays):
            out = []
            for x in arrays:
                x = np.asarray(x, dtype=float)
                for S in steps:
                    x = consensus_step(x, S)
                out.append(n * x)
            return out, len(steps)
    else:
        Q = _weights_for_scheme(scheme, adj)

        def agree(*arrays):
            xs, its = iterate_consensus([np.asarray(x, dtype=float) for x in arrays], Q, tol,
                                        max_iter)
            return [n * x for x in xs], its
    return agree


def consensus_information(infos: Sequence[PatchInformation], scheme: str = "max_degree",
                          adjacency: Optional[np.ndarray] = None, tol: float = 1e-12,
                          max_iter: int = 100000) -> tuple[list[PatchInformation], int]:
    """Agree on the pooled information of one patch. Returns each robot's estimate of the SUM
    (n times the consensus average; counts rounded) and the number of consensus iterations."""
    n = len(infos)
    agree = make_sum_agreement(n, scheme, adjacency, tol, max_iter)
    F, a, c = stack_information(infos)
    (F, a, c), its = agree(F, a, c)
    F = 0.5 * (F + F.transpose(0, 1, 3, 2))
    return [PatchInformation(F[i], a[i], int(round(c[i]))) for i in range(n)], its


def consensus_local_information(locals_: Sequence[LocalInformation], scheme: str = "max_degree",
                                adjacency: Optional[np.ndarray] = None, tol: float = 1e-12,
                                max_iter: int = 100000
                                ) -> tuple[list[dict[int, PatchInformation]], int]:
    """Patch-by-patch ``consensus_information`` over robots; a robot without a patch
    contributes zeros. Returns per-robot {patch: pooled information} and the largest number of
    consensus iterations over patches."""
    patches = sorted({p for li in locals_ for p in li.patches})
    out: list[dict[int, PatchInformation]] = [dict() for _ in locals_]
    worst = 0
    for patch in patches:
        p = next(li.patches[patch].num_features for li in locals_ if patch in li.patches)
        infos = [li.patches.get(patch, PatchInformation.zeros(p)) for li in locals_]
        agreed, its = consensus_information(infos, scheme, adjacency, tol, max_iter)
        worst = max(worst, its)
        for i, inf in enumerate(agreed):
            out[i][patch] = inf
    return out, worst


# --------------------------------------------------------------------------------------------
# Distributed residual scale
# --------------------------------------------------------------------------------------------
def distributed_median_abs(residuals: Sequence[np.ndarray], agree, adjacency: np.ndarray,
                           bins: int = 32, max_rounds: int = 200
                           ) -> tuple[np.ndarray, int]:
    """Each robot's view (n, 3) of median(|r_k|) over the pooled residuals of every output k,
    found by distributed selection (module docstring). ``residuals``: per robot (3, N_i).
    ``agree``: a sum agreement from ``make_sum_agreement``. Returns (medians, rounds)."""
    n = len(residuals)
    absr = [np.abs(np.asarray(r, dtype=float).reshape(NUM_OUTPUTS, -1)) for r in residuals]
    counts = np.array([[float(r.shape[1])] for r in absr])
    (tot,), _ = agree(counts)
    total = int(round(tot[0, 0]))
    if np.any(np.rint(tot[:, 0]) != total):
        raise RuntimeError("robots disagree on the pooled sample count: consensus too loose")
    if total == 0:
        return np.full((n, NUM_OUTPUTS), np.nan), 0
    targets = sorted({(total - 1) // 2, total // 2})            # numpy.median's order stats
    searches = [(k, j) for k in range(NUM_OUTPUTS) for j in targets]
    S = len(searches)
    local_max = np.array([[r[k].max() if r.shape[1] else 0.0 for k, _ in searches] for r in absr])
    hi_all, _ = max_consensus(local_max, adjacency)
    hi = np.nextafter(hi_all[0], np.inf)            # bracket [lo, hi): every |r| is inside
    lo = np.zeros(S)
    below = np.zeros(S, dtype=np.int64)             # pooled count of |r| < lo
    inside = np.full(S, total, dtype=np.int64)
    target = np.array([j for _, j in searches], dtype=np.int64)
    rounds = 0
    active = inside > 1
    while np.any(active) and rounds < max_rounds:
        edges = [np.linspace(lo[s], hi[s], bins + 1) for s in range(S)]
        hist = np.zeros((n, S, bins))
        for i, r in enumerate(absr):
            for s, (k, _) in enumerate(searches):
                if not active[s]:
                    continue
                v = r[k][(r[k] >= lo[s]) & (r[k] < hi[s])]
                b = np.searchsorted(edges[s], v, side="right") - 1
                hist[i, s] = np.bincount(b, minlength=bins)[:bins]
        (h,), _ = agree(hist)
        hr = np.rint(h)
        if not np.all(hr == hr[0]):
            raise RuntimeError("robots disagree on residual counts: consensus too loose")
        rounds += 1
        for s in np.flatnonzero(active):
            cum = np.cumsum(hr[0, s]).astype(np.int64)
            b = int(np.searchsorted(cum, target[s] - below[s], side="right"))
            new_lo, new_hi = edges[s][b], edges[s][b + 1]
            below[s] += cum[b - 1] if b > 0 else 0
            inside[s] = cum[b] - (cum[b - 1] if b > 0 else 0)
            if new_lo == lo[s] and new_hi == hi[s] or not new_hi > new_lo:
                active[s] = False                  # width at floating resolution: ties
            lo[s], hi[s] = new_lo, new_hi
            if inside[s] <= 1:
                active[s] = False
    # value: (sum of |r| in the bracket) / (count in the bracket); exact when the count is 1
    cnt = np.zeros((n, S))
    tot_v = np.zeros((n, S))
    for i, r in enumerate(absr):
        for s, (k, _) in enumerate(searches):
            v = r[k][(r[k] >= lo[s]) & (r[k] < hi[s])]
            cnt[i, s], tot_v[i, s] = v.size, v.sum()
    (cs, vs), _ = agree(cnt, tot_v)             # separate arrays: each to its own tolerance
    vals = vs / np.maximum(np.rint(cs), 1.0)    # (n, S)
    med = vals.reshape(n, NUM_OUTPUTS, len(targets)).mean(axis=2)
    return med, rounds + 1


# --------------------------------------------------------------------------------------------
# Distributed IRLS
# --------------------------------------------------------------------------------------------
@dataclass
class DistributedFit:
    """Result of ``distributed_irls`` / ``one_shot_average``.

    thetas: (n, 3, p) each robot's global estimate (None if the pooled problem is
    under-determined / ill-conditioned); infos: each robot's agreed pooled information;
    scale: (n, 3) agreed residual scale behind the final weights (NaN for one-shot);
    rounds: outer reweighting rounds (information agreements, the OLS start included);
    converged: outer stopping test met; consensus_iterations: total consensus iterations on
    information; scale_rounds: total histogram rounds spent agreeing on the scale.
    """

    thetas: Optional[np.ndarray]
    infos: list[PatchInformation]
    scale: np.ndarray
    rounds: int
    converged: bool
    consensus_iterations: int = 0
    scale_rounds: int = 0
    history: list[float] = field(default_factory=list)

    @property
    def theta(self) -> Optional[np.ndarray]:
        """Robot 0's estimate (all robots agree to the consensus tolerance)."""
        return None if self.thetas is None else self.thetas[0]

    @property
    def disagreement(self) -> float:
        if self.thetas is None:
            return float("nan")
        return max(relative_change(t, self.thetas[0]) for t in self.thetas)


def _prepare(robot_samples, feature_map) -> list[tuple[np.ndarray, np.ndarray]]:
    if len(robot_samples) == 0:
        raise ValueError("need the samples of at least one robot")
    out = []
    for i, (X, Y) in enumerate(robot_samples):
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if feature_map is not None:
            if X.ndim != 2 or X.shape[1] != 2:
                raise ValueError(f"robot {i}: with a feature map X must be (N, 2) wheel speeds")
            X = feature_map.transform(X[:, 0], X[:, 1]) if len(X) else \
                np.zeros((0, feature_map.num_features))
        if X.ndim != 2 or Y.shape != (X.shape[0], NUM_OUTPUTS):
            raise ValueError(f"robot {i}: X must be (N, p) and Y (N, 3), got {X.shape}, {Y.shape}")
        out.append((X, Y))
    if len({X.shape[1] for X, _ in out}) != 1:
        raise ValueError("all robots must use the same features (same p)")
    return out


def one_shot_average(robot_samples: Sequence[tuple[np.ndarray, np.ndarray]], *,
                     feature_map=None, mode: str = "robust", weight: str = "huber",
                     iterations: int = 1, consensus: str = "exact",
                     adjacency: Optional[np.ndarray] = None, tol: float = 1e-8,
                     max_iter: int = 100, consensus_tol: float = 1e-12,
                     max_consensus_iter: int = 100000,
                     max_condition: float = DEFAULT_MAX_CONDITION,
                     ridge: float = 0.0) -> DistributedFit:
    """The seed's scheme: each robot runs its local IRLS to the end (Algorithm 1 or robust),
    the final local (F_i, a_i) are agreed once (eq. 17-18), theta = F^-1 a. Not the pooled
    robust fit (local weights and local scales); kept as the seed baseline."""
    data = _prepare(robot_samples, feature_map)
    n = len(data)
    adj = ring_adjacency(n) if adjacency is None else _check_adjacency(adjacency)
    infos = [fit_irls(X, Y, mode, weight=weight, iterations=iterations, tol=tol,
                      max_iter=max_iter, max_condition=max_condition, ridge=ridge).info
             for X, Y in data]
    pooled, its = consensus_information(infos, consensus, adj, consensus_tol,
                                        max_consensus_iter)
    thetas = [solve_information(p, max_condition, ridge) for p in pooled]
    th = None if any(t is None for t in thetas) else np.stack(thetas)
    return DistributedFit(th, list(pooled), np.full((n, NUM_OUTPUTS), np.nan), 1, th is not None,
                          its)
