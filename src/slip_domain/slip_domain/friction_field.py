"""Smooth friction fields (terrain with no patches) and the ``terrain:`` config spelling.

The seed's terrain is a grid of patches with a constant friction each (``slip_domain.terrain``, the
only module that knows patch geometry). Real ground has no announced patches, so a terrain may
also be a friction *field* mu(x, y) without edges:

- ``GaussianBumpField``: a base value plus a sum of isotropic Gaussian bumps,
  ``mu(x, y) = base + sum_i a_i exp(-((x - x_i)^2 + (y - y_i)^2) / (2 s_i^2))``;
- ``BilinearGridField``: friction given at the nodes of a regular grid, interpolated bilinearly
  (continuous, no edges; outside the grid the nearest point of the grid is used).

Both offer what the simulator, the controllers and the analysis use of a ``TerrainMap``:
``friction_at(xs, ys)`` (vectorised, broadcast shapes, ValueError on non-finite points),
``is_uniform``, ``x_min/y_min/x_max/y_max`` (the extent the robots are told) and ``to_dict``.
They have no ``patch_index``: code that needs patches (the per-patch estimator) is given an
explicit layout, ``TerrainMap.centred(...)``, which is geometry only.

Also here, pure and shared by nodes and analysis:

- ``terrain_from_config(cfg)``: the ``terrain:`` mapping of a fleet config -> TerrainMap or a field.
  Without ``kind`` (or ``kind: patches``) it is the existing patch spelling, unchanged.
- ``marker_cells(terrain, cell_size)``: the cells an RViz MarkerArray draws (centre, size, mu),
  one per patch for a patch map, a regular grid of cells sampled at their centres for a field.
- ``friction_image(terrain, n)``: mu on an n x n grid over the extent, for figures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, Sequence, Union, runtime_checkable

import numpy as np

from slip_domain.terrain import TerrainMap

__all__ = ["FrictionField", "GaussianBumpField", "BilinearGridField", "Terrain", "TERRAIN_KINDS",
           "terrain_from_config", "terrain_to_config", "marker_cells", "MarkerCell",
           "friction_image", "terrain_extent", "patch_layout"]

TERRAIN_KINDS = ("patches", "gaussian_bumps", "bilinear_grid")


@runtime_checkable
class FrictionField(Protocol):
    """What the vehicle, the predictors and the analysis need of any terrain."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float

    def friction_at(self, xs: Any, ys: Any) -> np.ndarray: ...

    @property
    def is_uniform(self) -> bool: ...


Terrain = Union[TerrainMap, "GaussianBumpField", "BilinearGridField"]


def _finite(value: Any, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def _points(xs: Any, ys: Any) -> tuple[np.ndarray, np.ndarray]:
    xs = np.asarray(xs, dtype=float)
    ys = np.asarray(ys, dtype=float)
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
        raise ValueError("friction lookup needs finite coordinates")
    try:
        return tuple(np.broadcast_arrays(xs, ys))  # type: ignore[return-value]
    except ValueError:
        raise ValueError(f"coordinate shapes {xs.shape} and {ys.shape} do not broadcast") from None


def _extent(values: Any, name: str = "extent") -> tuple[float, float, float, float]:
    if isinstance(values, (str, bytes)) or np.ndim(values) != 1 or np.size(values) != 4:
        raise ValueError(f"{name} must be [x_min, y_min, x_max, y_max], got {values!r}")
    x0, y0, x1, y1 = (_finite(v, name) for v in values)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"{name} needs x_max > x_min and y_max > y_min, got {list(values)!r}")
    return x0, y0, x1, y1


# ------------------------------------------------------------------------------------ fields
@dataclass
class GaussianBumpField:
    """mu(x, y) = base + sum_i a_i exp(-|p - c_i|^2 / (2 s_i^2)) (module docstring).

    Attributes:
        base: friction far from every bump (> 0).
        bumps: (k, 4) rows (x_i, y_i, sigma_i, a_i): centre (m), width sigma > 0 (m),
            amplitude a (either sign).
        extent: (x_min, y_min, x_max, y_max) of the map the robots are told (m); the field is
            defined everywhere, the extent only bounds spatial bases and figures.

    The field must stay positive: base + (sum of the negative amplitudes) > 0 is required, a
    bound that holds wherever the bumps overlap.
    """

    base: float
    bumps: np.ndarray
    extent: tuple[float, float, float, float] = (-4.5, -4.5, 4.5, 4.5)

    def __post_init__(self) -> None:
        self.base = _finite(self.base, "base")
        if self.base <= 0.0:
            raise ValueError(f"base friction must be > 0, got {self.base}")
        try:
            b = np.array(self.bumps, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("bumps must be a list of [x, y, sigma, amplitude] rows") from None
        if b.size == 0:
            b = np.zeros((0, 4))
        if b.ndim != 2 or b.shape[1] != 4:
            raise ValueError(f"bumps must be rows of [x, y, sigma, amplitude], got shape {b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError("bump parameters must be finite")
        if np.any(b[:, 2] <= 0.0):
            raise ValueError(f"bump sigma must be > 0, got min {b[:, 2].min()}")
        lower = self.base + float(np.sum(np.minimum(b[:, 3], 0.0)))
        if lower <= 0.0:
            raise ValueError(f"base + negative amplitudes = {lower:g} <= 0: friction could be <= 0")
        b.setflags(write=False)
        self.bumps = b
        self.extent = _extent(self.extent)

    x_min = property(lambda self: self.extent[0])
    y_min = property(lambda self: self.extent[1])
    x_max = property(lambda self: self.extent[2])
    y_max = property(lambda self: self.extent[3])

    @property
    def is_uniform(self) -> bool:
        return bool(np.all(self.bumps[:, 3] == 0.0))

    @property
    def kind(self) -> str:
        return "gaussian_bumps"

    def friction_at(self, xs: Any, ys: Any) -> np.ndarray:
        """Friction at each point (broadcast shape of xs, ys)."""
        xs, ys = _points(xs, ys)
        mu = np.full(xs.shape, self.base)
        for cx, cy, s, a in self.bumps:
            if a != 0.0:
                mu = mu + a * np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2.0 * s * s))
        return mu

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "extent": [float(v) for v in self.extent],
                "base": float(self.base), "bumps": [[float(v) for v in row] for row in self.bumps]}


@dataclass
class BilinearGridField:
    """Friction at grid nodes, interpolated bilinearly (module docstring).

    Attributes:
        x_min, y_min: the south-west node (m).
        spacing: node spacing (m), > 0.
        friction: (rows, cols) node values, row 0 south (smallest y), column 0 west, > 0,
            at least 2 x 2 nodes. The grid covers [x_min, x_min + (cols-1) spacing] x [...];
            outside it the value of the nearest point of the grid is used (no extrapolation).
    """

    x_min: float
    y_min: float
    spacing: float
    friction: np.ndarray

    def __post_init__(self) -> None:
        self.x_min = _finite(self.x_min, "x_min")
        self.y_min = _finite(self.y_min, "y_min")
        self.spacing = _finite(self.spacing, "spacing")
        if self.spacing <= 0.0:
            raise ValueError(f"spacing must be > 0, got {self.spacing}")
        try:
            fr = np.array(self.friction, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("friction must be a 2-D array of numbers") from None
        if fr.ndim != 2 or fr.shape[0] < 2 or fr.shape[1] < 2:
            raise ValueError(f"friction must be a 2-D grid of at least 2 x 2 nodes, got shape {fr.shape}")
        if not np.all(np.isfinite(fr)) or np.any(fr <= 0.0):
            raise ValueError("node frictions must be finite and > 0")
        fr.setflags(write=False)
        self.friction = fr

    @property
    def x_max(self) -> float:
        return self.x_min + (self.friction.shape[1] - 1) * self.spacing

    @property
    def y_max(self) -> float:
        return self.y_min + (self.friction.shape[0] - 1) * self.spacing

    @property
    def extent(self) -> tuple[float, float, float, float]:
        return (self.x_min, self.y_min, self.x_max, self.y_max)

    @property
    def is_uniform(self) -> bool:
        return bool(np.all(self.friction == self.friction.flat[0]))

    @property
    def kind(self) -> str:
        return "bilinear_grid"

    def friction_at(self, xs: Any, ys: Any) -> np.ndarray:
        """Bilinear interpolation of the node values (nearest grid point outside the grid)."""
        xs, ys = _points(xs, ys)
        rows, cols = self.friction.shape
        gx = np.clip((xs - self.x_min) / self.spacing, 0.0, cols - 1.0)
        gy = np.clip((ys - self.y_min) / self.spacing, 0.0, rows - 1.0)
        c0 = np.minimum(np.floor(gx).astype(np.intp), cols - 2)
        r0 = np.minimum(np.floor(gy).astype(np.intp), rows - 2)
        fx, fy = gx - c0, gy - r0
        f = self.friction
        return ((1 - fy) * ((1 - fx) * f[r0, c0] + fx * f[r0, c0 + 1])
                + fy * ((1 - fx) * f[r0 + 1, c0] + fx * f[r0 + 1, c0 + 1]))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "origin": [float(self.x_min), float(self.y_min)],
                "spacing": float(self.spacing),
                "friction": [[float(v) for v in row] for row in self.friction]}


# ------------------------------------------------------------------------------------ config
def _need(cfg: Mapping[str, Any], keys: Sequence[str], kind: str) -> None:
    # a key set to null counts as absent (the generated fleet.yaml lists every kind's keys)
    cfg = {k: v for k, v in cfg.items() if v is not None}
    missing = [k for k in keys if k not in cfg]
    if missing:
        raise ValueError(f"terrain kind {kind!r} is missing keys: {', '.join(missing)}")
    allowed = set(keys) | {"kind"}
    extra = sorted(set(cfg) - allowed)
    if extra:
        raise ValueError(f"terrain kind {kind!r} has unknown keys: {', '.join(extra)}")


def _pair(value: Any, name: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{name} must be [x, y], got {value!r}")
    return _finite(value[0], name), _finite(value[1], name)


def terrain_from_config(cfg: Mapping[str, Any]) -> Terrain:
    """The ``terrain:`` mapping of a fleet config -> TerrainMap, GaussianBumpField or BilinearGridField.

    Spellings (row 0 = south in every grid)::

        # patches (the existing spelling; also with kind: patches)
        origin: [-4.5, -4.5]
        patch_size: 3.0
        friction: [[...], ...]          # one value per patch
        # a smooth field of Gaussian bumps
        kind: gaussian_bumps
        extent: [-4.5, -4.5, 4.5, 4.5]  # x_min, y_min, x_max, y_max (what the robots are told)
        base: 0.105
        bumps: [[x, y, sigma, amplitude], ...]
        # node values interpolated bilinearly
        kind: bilinear_grid
        origin: [-4.5, -4.5]            # south-west node
        spacing: 1.5
        friction: [[...], ...]          # one value per node

    Raises ValueError with a one-line reason on anything else.
    """
    if not isinstance(cfg, Mapping):
        raise ValueError(f"terrain must be a mapping, got {type(cfg).__name__}")
    kind = cfg.get("kind", "patches")
    if kind not in TERRAIN_KINDS:
        raise ValueError(f"terrain kind must be one of {TERRAIN_KINDS}, got {kind!r}")
    if kind == "patches":
        _need(cfg, ("origin", "patch_size", "friction"), kind)
        x0, y0 = _pair(cfg["origin"], "terrain origin")
        return TerrainMap(x0, y0, _finite(cfg["patch_size"], "patch_size"), cfg["friction"])
    if kind == "gaussian_bumps":
        _need(cfg, ("extent", "base", "bumps"), kind)
        bumps = cfg["bumps"]
        if not isinstance(bumps, (list, tuple)) or any(
                not isinstance(b, (list, tuple)) or len(b) != 4 for b in bumps):
            raise ValueError("bumps must be a list of [x, y, sigma, amplitude] rows")
        return GaussianBumpField(cfg["base"], np.asarray(bumps, dtype=float).reshape(-1, 4),
                                 _extent(cfg["extent"], "terrain extent"))
    _need(cfg, ("origin", "spacing", "friction"), kind)
    x0, y0 = _pair(cfg["origin"], "terrain origin")
    return BilinearGridField(x0, y0, _finite(cfg["spacing"], "spacing"), cfg["friction"])


def terrain_to_config(terrain: Terrain) -> dict[str, Any]:
    """Inverse of ``terrain_from_config`` (patch maps in the existing spelling, without kind)."""
    if isinstance(terrain, TerrainMap):
        return {"origin": [float(terrain.x_min), float(terrain.y_min)],
                "patch_size": float(terrain.patch_size),
                "friction": [[float(v) for v in row] for row in terrain.friction]}
    if isinstance(terrain, (GaussianBumpField, BilinearGridField)):
        return terrain.to_dict()
    raise ValueError(f"not a terrain: {type(terrain).__name__}")


# ------------------------------------------------------------------------------------ helpers
def terrain_extent(terrain: Any) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) of a patch map or a field."""
    return (float(terrain.x_min), float(terrain.y_min), float(terrain.x_max), float(terrain.y_max))


def patch_layout(terrain: Any, rows: int = 3, cols: int = 3) -> TerrainMap:
    """A rows x cols patch layout over a terrain's extent (geometry for a per-patch estimator on a
    field; square patches need a square extent). Each patch's friction is the field's mean over
    the patch (a 9 x 9 sample), so ``patch_friction`` stays meaningful for figures."""
    if isinstance(terrain, TerrainMap):
        return terrain
    x0, y0, x1, y1 = terrain_extent(terrain)
    size = (x1 - x0) / cols
    if abs((y1 - y0) / rows - size) > 1e-9 * max(1.0, size):
        raise ValueError(f"extent {x1 - x0} x {y1 - y0} m does not split into {rows} x {cols} square patches")
    u = (np.arange(9) + 0.5) / 9.0
    fr = np.empty((rows, cols))
    for r in range(rows):
        for c in range(cols):
            X, Y = np.meshgrid(x0 + (c + u) * size, y0 + (r + u) * size)
            fr[r, c] = float(np.mean(terrain.friction_at(X, Y)))
    return TerrainMap(x0, y0, size, fr)


@dataclass(frozen=True)
class MarkerCell:
    """One flat cube of the RViz terrain MarkerArray: centre and size (m), friction (-)."""

    x: float
    y: float
    size_x: float
    size_y: float
    mu: float
    label: str = ""


def marker_cells(terrain: Any, cell_size: float = 0.5) -> tuple[list[MarkerCell], float, float]:
    """(cells, mu_lo, mu_hi) for drawing the terrain: one cell per patch of a TerrainMap (labelled
    ``patch i``), or a grid of ``cell_size`` cells over a field's extent coloured by mu at the cell
    centre (no labels: a field has no patches). mu_lo/mu_hi are the colour scale's ends."""
    if isinstance(terrain, TerrainMap):
        cells = []
        for i in range(terrain.num_patches):
            x0, y0, x1, y1 = terrain.patch_bounds(i)
            cells.append(MarkerCell(0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0,
                                    terrain.patch_friction(i), f"patch {i}"))
        return cells, float(terrain.friction.min()), float(terrain.friction.max())
    cell_size = _finite(cell_size, "cell_size")
    if cell_size <= 0.0:
        raise ValueError(f"cell_size must be > 0, got {cell_size}")
    x0, y0, x1, y1 = terrain_extent(terrain)
    nx = max(1, int(math.ceil((x1 - x0) / cell_size - 1e-9)))
    ny = max(1, int(math.ceil((y1 - y0) / cell_size - 1e-9)))
    sx, sy = (x1 - x0) / nx, (y1 - y0) / ny
    cx = x0 + (np.arange(nx) + 0.5) * sx
    cy = y0 + (np.arange(ny) + 0.5) * sy
    X, Y = np.meshgrid(cx, cy)
    mu = terrain.friction_at(X, Y)
    cells = [MarkerCell(float(X[r, c]), float(Y[r, c]), sx, sy, float(mu[r, c]))
             for r in range(ny) for c in range(nx)]
    return cells, float(mu.min()), float(mu.max())


def friction_image(terrain: Any, n: int = 181) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs (n,), ys (n,), mu (n, n) indexed [iy, ix]) over the terrain's extent, for imshow with
    origin='lower'."""
    if int(n) < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    x0, y0, x1, y1 = terrain_extent(terrain)
    xs, ys = np.linspace(x0, x1, int(n)), np.linspace(y0, y1, int(n))
    X, Y = np.meshgrid(xs, ys)
    return xs, ys, np.asarray(terrain.friction_at(X, Y), dtype=float)
