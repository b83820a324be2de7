"""Terrain friction map: a grid of square patches, one friction coefficient each (seed IV-B, Table II).

This is the only module that knows patch geometry; everything else imports it.

Conventions (REP-103, ENU world frame):

- ``friction[row, col]``: row 0 is the southmost band (smallest y), column 0 the westmost
  (smallest x). The seed's Table II is written row 0 first (docs/model.md section 3).
- Patch index = ``row * cols + col``.
- Patch ``(row, col)`` covers ``[x_min + col*s, x_min + (col+1)*s) x [y_min + row*s, y_min + (row+1)*s)``.
  A point exactly on an interior edge therefore belongs to the patch with the larger index
  (the one to its east / north). Points on the outer east/north edge, and every point outside
  the map, take the nearest patch (indices are clamped).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

__all__ = ["TerrainMap", "load_default_path", "SEED_FRICTION"]

# Seed Table II, row 0 (south) first.
SEED_FRICTION: tuple[tuple[float, ...], ...] = (
    (0.1, 0.13349, 0.1),
    (0.09041, 0.1, 0.09041),
    (0.13349, 0.13349, 0.15680),
)


def load_default_path() -> Path:
    """Path of the shipped default map ``slip_domain/data/terrain_seed.yaml`` (seed Table II)."""
    try:
        return Path(str(resources.files("slip_domain").joinpath("data/terrain_seed.yaml")))
    except (ModuleNotFoundError, TypeError):  # pragma: no cover - e.g. imported by path
        return Path(__file__).resolve().parent / "data" / "terrain_seed.yaml"


def _finite_float(value: Any, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


@dataclass
class TerrainMap:
    """Rectangular grid of square friction patches.

    Attributes:
        x_min, y_min: south-west corner of the map (m, world frame).
        patch_size: side of a square patch (m), > 0.
        friction: array (rows, cols) of Coulomb coefficients mu > 0, row 0 south, col 0 west.
    """

    x_min: float
    y_min: float
    patch_size: float
    friction: np.ndarray

    def __post_init__(self) -> None:
        self.x_min = _finite_float(self.x_min, "x_min")
        self.y_min = _finite_float(self.y_min, "y_min")
        self.patch_size = _finite_float(self.patch_size, "patch_size")
        if self.patch_size <= 0.0:
            raise ValueError(f"patch_size must be > 0, got {self.patch_size}")
        try:
            fr = np.array(self.friction, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("friction must be a 2-D array of numbers") from None
        if fr.ndim != 2 or fr.shape[0] < 1 or fr.shape[1] < 1:
            raise ValueError(f"friction must be a non-empty 2-D array (rows, cols), got shape {fr.shape}")
        if not np.all(np.isfinite(fr)):
            raise ValueError("friction coefficients must be finite")
        if np.any(fr <= 0.0):
            raise ValueError(f"friction coefficients must be > 0, got min {fr.min()}")
        fr.setflags(write=False)  # patches are fixed once the map is built
        self.friction = fr

    # ------------------------------------------------------------------ geometry
    @property
    def rows(self) -> int:
        return int(self.friction.shape[0])

    @property
    def cols(self) -> int:
        return int(self.friction.shape[1])

    @property
    def num_patches(self) -> int:
        return self.rows * self.cols

    @property
    def x_max(self) -> float:
        return self.x_min + self.cols * self.patch_size

    @property
    def y_max(self) -> float:
        return self.y_min + self.rows * self.patch_size

    @property
    def is_uniform(self) -> bool:
        """True when every patch has the same friction (lets callers skip per-point lookups)."""
        return bool(np.all(self.friction == self.friction.flat[0]))

    def _row_col(self, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Callers have checked the points are finite. floor puts interior edges in the
        # larger-index patch; clip gives the nearest patch outside the map.
        col = np.clip(np.floor((xs - self.x_min) / self.patch_size), 0, self.cols - 1).astype(np.intp)
        row = np.clip(np.floor((ys - self.y_min) / self.patch_size), 0, self.rows - 1).astype(np.intp)
        return row, col

    def patch_index(self, xs: Any, ys: Any) -> np.ndarray:
        """Vectorised patch index ``row*cols + col`` of points (broadcast shapes of xs, ys).

        Raises ValueError on non-finite coordinates.
        """
        xs = np.asarray(xs, dtype=float)
        ys = np.asarray(ys, dtype=float)
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
            raise ValueError("patch lookup needs finite coordinates")
        row, col = self._row_col(xs, ys)
        return row * self.cols + col

    def patch_at(self, x: float, y: float) -> int:
        """Patch index of one point (outside the map: nearest patch); patch_index in plain
        floats (a per-step call; same arithmetic, so the same index)."""
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("patch lookup needs finite coordinates")
        col = min(max(math.floor((x - self.x_min) / self.patch_size), 0), self.cols - 1)
        row = min(max(math.floor((y - self.y_min) / self.patch_size), 0), self.rows - 1)
        return row * self.cols + col

    def friction_at(self, xs: Any, ys: Any) -> np.ndarray:
        """Friction coefficient under each point (same broadcast shape as xs, ys)."""
        xs = np.asarray(xs, dtype=float)
        ys = np.asarray(ys, dtype=float)
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
            raise ValueError("friction lookup needs finite coordinates")
        row, col = self._row_col(xs, ys)
        return self.friction[row, col]

    def _check_index(self, i: int) -> tuple[int, int]:
        i = int(i)
        if not 0 <= i < self.num_patches:
            raise ValueError(f"patch index {i} out of range [0, {self.num_patches})")
        return divmod(i, self.cols)

    def patch_friction(self, i: int) -> float:
        """Friction coefficient of patch i."""
        row, col = self._check_index(i)
        return float(self.friction[row, col])

    def patch_bounds(self, i: int) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of patch i."""
        row, col = self._check_index(i)
        s = self.patch_size
        x0 = self.x_min + col * s
        y0 = self.y_min + row * s
        return (x0, y0, x0 + s, y0 + s)

    def patch_center(self, i: int) -> tuple[float, float]:
        """Centre (x, y) of patch i."""
        x0, y0, x1, y1 = self.patch_bounds(i)
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))

    def distinct_frictions(self) -> list[float]:
        """Sorted distinct friction values of the map."""
        return sorted({float(f) for f in self.friction.flat})

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict:
        """Plain-Python form: friction as a list of rows, row 0 (south) first."""
        return {
            "x_min": float(self.x_min),
            "y_min": float(self.y_min),
            "patch_size": float(self.patch_size),
            "friction": [[float(f) for f in row] for row in self.friction],
        }

    @classmethod
    def from_dict(cls, data: dict) -> "TerrainMap":
        if not isinstance(data, dict):
            raise ValueError(f"terrain map must be a mapping, got {type(data).__name__}")
        missing = [k for k in ("x_min", "y_min", "patch_size", "friction") if k not in data]
        if missing:
            raise ValueError(f"terrain map is missing keys: {', '.join(missing)}")
        return cls(data["x_min"], data["y_min"], data["patch_size"], data["friction"])

    def to_yaml(self, path: str | Path) -> None:
        text = ("# Terrain friction map. friction: rows listed row 0 (south, smallest y) first,\n"
                "# columns west to east. Patch index = row * cols + col.\n")
        text += yaml.safe_dump(self.to_dict(), default_flow_style=None, sort_keys=False)
        Path(path).write_text(text)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "TerrainMap":
        try:
            data = yaml.safe_load(Path(path).read_text())
        except yaml.YAMLError as exc:
            raise ValueError(f"terrain map {path} is not valid YAML: {exc}") from None
        return cls.from_dict(data)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def centred(cls, friction: Any, patch_size: float = 3.0) -> "TerrainMap":
        """Map of the given friction grid centred on the world origin."""
        fr = np.asarray(friction, dtype=float)
        if fr.ndim != 2:
            raise ValueError(f"friction must be 2-D, got shape {fr.shape}")
        s = _finite_float(patch_size, "patch_size")
        return cls(-0.5 * fr.shape[1] * s, -0.5 * fr.shape[0] * s, s, fr)

    @classmethod
    def seed_default(cls) -> "TerrainMap":
        """The seed's 9 m x 9 m map, 3 m patches, centred on the origin (Table II)."""
        return cls.centred(SEED_FRICTION, 3.0)

    @classmethod
    def uniform(cls, mu: float, rows: int = 3, cols: int = 3, patch_size: float = 3.0) -> "TerrainMap":
        """Map with the same friction everywhere, centred on the origin."""
        mu = _finite_float(mu, "mu")
        if rows < 1 or cols < 1:
            raise ValueError(f"rows and cols must be >= 1, got {rows} x {cols}")
        return cls.centred(np.full((int(rows), int(cols)), mu), patch_size)

    @classmethod
    def random(cls, seed: int | np.random.Generator, rows: int = 3, cols: int = 3,
               patch_size: float = 3.0,
               mu_range: Sequence[float] = (0.08, 0.16)) -> "TerrainMap":
        """Map centred on the origin with friction drawn uniformly from mu_range (seeded)."""
        lo, hi = (_finite_float(m, "mu_range") for m in mu_range)
        if not 0.0 < lo <= hi:
            raise ValueError(f"mu_range must satisfy 0 < lo <= hi, got ({lo}, {hi})")
        if rows < 1 or cols < 1:
            raise ValueError(f"rows and cols must be >= 1, got {rows} x {cols}")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        return cls.centred(rng.uniform(lo, hi, size=(int(rows), int(cols))), patch_size)

    @classmethod
    def load_default(cls) -> "TerrainMap":
        """The shipped default map (data/terrain_seed.yaml)."""
        return cls.from_yaml(load_default_path())
