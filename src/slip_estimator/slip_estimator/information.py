"""Information form of a per-patch slip fit, shared by estimator, consensus and controller.

A patch's weighted least-squares problem for the three slip outputs
(beta_l, beta_r, alpha) shares one feature matrix X (N x p) but has one weight
vector per output, so the information matrix is block diagonal:

    F = blockdiag(X' W_l X, X' W_r X, X' W_alpha X)      (3 blocks of p x p)
    a = [X' W_l y_l, X' W_r y_r, X' W_alpha y_alpha]      (3 vectors of p)
    theta = F^-1 a                                        (seed Algorithm 1, lines 25-27)

Only the three p x p blocks are stored (never the dense 3p x 3p matrix).
Sums of F and a over robots are the pooled (centralised) normal equations,
which is what average consensus (seed eq. 17-18) agrees on, up to a factor n.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

NUM_OUTPUTS = 3  # beta_l (m/s), beta_r (m/s), alpha (rad)
OUTPUT_NAMES = ("beta_l", "beta_r", "alpha")
OUTPUT_LIMIT = 1.0  # seed: every model's predictions clipped to [-1, 1] (m/s for beta, rad for alpha)


@dataclass
class PatchInformation:
    """Normal equations of one patch: F blocks (3, p, p), a (3, p), sample count.

    Optional, for the fleet's distributed IRLS (slip_estimator.fleet_irls): ``histogram``
    (3, NUM_BINS) integer counts of |residual| per output, and ``input_range`` (2, 2)
    [[wl_min, wl_max], [wr_min, wr_max]] of the wheel speeds behind the information (rad/s).
    Adding two informations sums F, a, counts and histograms and unites the input ranges.
    """

    F: np.ndarray
    a: np.ndarray
    num_samples: int = 0
    histogram: Optional[np.ndarray] = None
    input_range: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        self.F = np.asarray(self.F, dtype=float)
        self.a = np.asarray(self.a, dtype=float)
        if self.F.ndim != 3 or self.F.shape[0] != NUM_OUTPUTS or self.F.shape[1] != self.F.shape[2]:
            raise ValueError(f"F must have shape (3, p, p), got {self.F.shape}")
        if self.a.shape != self.F.shape[:2]:
            raise ValueError(f"a must have shape {self.F.shape[:2]}, got {self.a.shape}")
        if self.histogram is not None:
            self.histogram = np.asarray(self.histogram, dtype=np.int64)
            if self.histogram.ndim != 2 or self.histogram.shape[0] != NUM_OUTPUTS or np.any(self.histogram < 0):
                raise ValueError(f"histogram must be (3, bins) non-negative counts, got {self.histogram.shape}")
        if self.input_range is not None:
            self.input_range = np.asarray(self.input_range, dtype=float).reshape(2, 2)

    @property
    def num_features(self) -> int:
        return int(self.F.shape[1])

    @classmethod
    def zeros(cls, num_features: int) -> "PatchInformation":
        return cls(np.zeros((NUM_OUTPUTS, num_features, num_features)),
                   np.zeros((NUM_OUTPUTS, num_features)), 0)

    def __add__(self, other: "PatchInformation") -> "PatchInformation":
        if (self.histogram is None) != (other.histogram is None):
            raise ValueError("cannot add information with and without a residual histogram")
        hist = None if self.histogram is None else self.histogram + other.histogram
        if self.input_range is None or other.input_range is None:
            rng = self.input_range if other.input_range is None else other.input_range
        else:
            rng = np.stack([np.minimum(self.input_range[:, 0], other.input_range[:, 0]),
                            np.maximum(self.input_range[:, 1], other.input_range[:, 1])], axis=1)
        return PatchInformation(self.F + other.F, self.a + other.a,
                                self.num_samples + other.num_samples, hist, rng)

    def scaled(self, factor: float) -> "PatchInformation":
        return PatchInformation(self.F * factor, self.a * factor, self.num_samples,
                                self.histogram, self.input_range)


@dataclass
class LocalInformation:
    """One robot's information for every patch it has a fit for, keyed by patch index."""

    robot: int
    fit_index: int = 0
    patches: dict[int, PatchInformation] = field(default_factory=dict)
