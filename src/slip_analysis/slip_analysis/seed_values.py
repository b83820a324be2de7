"""The seed report's published results, drawn and tabled beside ours (docs/model.md section 10).

From "Distributed Robot Perception" (Bussola and Zilio): the per-lap mean tracking error of its
Fig. 5 (5 robots, 50 s laps; read off the figure) and the r^2 of its Table III.
"""
from __future__ import annotations

SEED_NAMES = {"none": "baseline", "exponential": "EXP", "irls": "IRLS", "irls_position": "IRLS position"}
SEED_STRATEGIES = ("none", "exponential", "irls")   # the seed's comparison (SEED_FIG5)
# laps 1..5: (xy in m, theta in rad) per strategy
SEED_FIG5 = {"none": ([0.064, 0.081, 0.081, 0.081, 0.081], [0.0154, 0.0155, 0.0155, 0.0155, 0.0155]),
             "exponential": ([0.036, 0.042, 0.042, 0.042, 0.042], [0.0189, 0.0177, 0.0177, 0.0177, 0.0177]),
             "irls": ([0.064, 0.023, 0.017, 0.014, 0.016], [0.0154, 0.0125, 0.0105, 0.0103, 0.0101])}
SEED_TABLE3 = (0.54, 0.90, 0.82)     # r^2 of beta_l, beta_r, alpha
