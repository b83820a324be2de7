"""The Robodyne MAXXII's geometry that the robot side needs (docs/model.md section 1).

The track spacing B and the sprocket radius r enter the slip equations (seed eq. 13-15) and the
wheel-speed command (seed eq. 19); the simulator's full vehicle model (mass, inertia, contact
patch) lives in ``slip_sim.vehicle`` and takes its geometry defaults from here.
"""
from __future__ import annotations

__all__ = ["TRACK_SPACING", "SPROCKET_RADIUS"]

TRACK_SPACING = 0.606     # B, m, track centre to track centre
SPROCKET_RADIUS = 0.0856  # r, m
