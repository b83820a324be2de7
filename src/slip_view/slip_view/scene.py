"""The learned slip map as a scene beside the true friction (pure: no rclpy).

The fleet's model gives slip as a function of the wheel speeds (per patch) or of the wheel speeds
and the position (position-aware map). Drawn at one fixed pair of wheel speeds (the loop's left
turn, as the analysis' position-map figure), it becomes a map over x, y: one panel per output
(beta_l, beta_r, alpha), east of the terrain the world draws with its true friction
(/world/terrain_markers), each coloured on the viridis scale over its own range and titled with
that range, the model's update and round, and the robots in it. Patches without a valid fit are
left out, so the panels also show where the fleet has learned nothing yet.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from slip_domain.friction_field import patch_layout, terrain_extent
from slip_view.markers import MarkerSpec, viridis

OUTPUTS = (("beta_l", "m/s"), ("beta_r", "m/s"), ("alpha", "rad"))
NAMESPACE = "learned_slip"
GAP = 1.0            # m between the terrain and the first panel, and between panels
CELL_HEIGHT = 0.02   # m, flat cells


@dataclass
class SlipGrid:
    """Cell centres (N, 2), cell size (m, m) and the learned slips at them, (3, N)."""

    centres: np.ndarray
    size: tuple[float, float]
    values: np.ndarray


def model_key(msg: Any) -> tuple[int, int, int]:
    """The order of a robot's models: a later update, then a later IRLS iteration, then a later round."""
    return int(msg.update), int(msg.irls_iteration), int(msg.round)


def slip_grid(msg: Any, terrain: Any, turn: tuple[float, float], cell: float) -> SlipGrid | None:
    """The learned slip of a SlipModel message (fields as slip_msgs/SlipModel) at wheel speeds
    ``turn`` (rad/s): per patch of the terrain's patch layout, or for a position-aware map on a grid
    of ``cell`` m over the terrain's extent. None when the model has no valid fit. Raises ValueError
    when the message is malformed (slip_estimator.msg_conversions)."""
    from slip_estimator.msg_conversions import msg_to_features, msg_to_patch_models
    from slip_estimator.position_map import PositionFeatureMap, PositionSlipModel

    wl, wr = (float(v) for v in turn)
    features = msg_to_features(msg)
    if isinstance(features, PositionFeatureMap):
        base = [m for m in msg.patches if m.valid and int(m.patch) == 0]
        if not base:
            return None
        m = base[0]
        rng = np.array([[m.input_min[0], m.input_max[0]], [m.input_min[1], m.input_max[1]]], dtype=float)
        model = PositionSlipModel(np.asarray(m.coefficients, dtype=float).reshape(3, -1), features, rng,
                                  int(m.num_samples))
        x0, y0, x1, y1 = terrain_extent(terrain)
        nx, ny = max(1, int(round((x1 - x0) / cell))), max(1, int(round((y1 - y0) / cell)))
        sx, sy = (x1 - x0) / nx, (y1 - y0) / ny
        X, Y = np.meshgrid(x0 + (np.arange(nx) + 0.5) * sx, y0 + (np.arange(ny) + 0.5) * sy)
        values = model.predict(np.full(X.size, wl), np.full(X.size, wr), X.ravel(), Y.ravel())
        return SlipGrid(np.stack([X.ravel(), Y.ravel()], axis=1), (sx, sy), values)
    models = msg_to_patch_models(msg)
    layout = patch_layout(terrain)
    patches = sorted(p for p in models if 0 <= p < layout.num_patches)
    if not patches:
        return None
    centres, values = [], []
    for p in patches:
        bx0, by0, bx1, by1 = layout.patch_bounds(p)
        centres.append((0.5 * (bx0 + bx1), 0.5 * (by0 + by1)))
        values.append(models[p].predict_point(wl, wr))
    size = float(layout.patch_size)
    return SlipGrid(np.asarray(centres, dtype=float), (size, size), np.asarray(values, dtype=float).T)


def slip_map_markers(msg: Any, terrain: Any, turn: tuple[float, float], cell: float) -> list[MarkerSpec]:
    """The panels of the module docstring for the newest model ``msg``; a single text marker saying
    so when it has no valid fit yet. The first marker clears the namespace (a new model replaces
    the old panels)."""
    x0, y0, x1, y1 = terrain_extent(terrain)
    width = x1 - x0
    out = [MarkerSpec(NAMESPACE, 0, "delete_all")]
    grid = slip_grid(msg, terrain, turn, cell)
    contributors = ", ".join(str(int(c)) for c in msg.contributors)
    about = f"update {int(msg.update)}, round {int(msg.round)}, robots [{contributors}]"
    if grid is None:
        out.append(MarkerSpec(NAMESPACE, 1, "text", (x1 + GAP + 0.5 * width, 0.5 * (y0 + y1), 0.5),
                              scale=(0.0, 0.0, 0.4), text=f"learned slip: no valid fit yet ({about})"))
        return out
    for k, (name, unit) in enumerate(OUTPUTS):
        shift = (k + 1) * (width + GAP)
        vals = grid.values[k]
        lo, hi = float(np.min(vals)), float(np.max(vals))
        span = hi - lo
        colours = [viridis(0.5 if span <= 0 else (v - lo) / span) for v in vals.tolist()]
        points = [(float(cx) + shift, float(cy), 0.0) for cx, cy in grid.centres.tolist()]
        out.append(MarkerSpec(NAMESPACE, 1 + 2 * k, "cube_list", scale=(grid.size[0], grid.size[1], CELL_HEIGHT),
                              points=points, colors=colours))
        title = (f"learned {name} at wheels ({turn[0]:g}, {turn[1]:g}) rad/s\n"
                 f"{lo:.4f} .. {hi:.4f} {unit} (dark .. yellow)\n{about}")
        out.append(MarkerSpec(NAMESPACE, 2 + 2 * k, "text", (x0 + shift + 0.5 * width, y1 + 0.6, 0.3),
                              scale=(0.0, 0.0, 0.3), text=title))
    return out
