#!/usr/bin/env python3
"""Figures and report of recorded fleet runs (the seed's Sec. V: Fig. 4-8, Table III, consensus).

    ./scripts/analyze.py runs/irls                          # one run: figures + report.md in runs/irls/
    ./scripts/analyze.py runs/compare/none runs/compare/exponential runs/compare/irls
                                                            # comparison in the common parent, runs/compare/
    ./scripts/analyze.py RUN ... --out DIR                  # or anywhere else

Reads only each run's bag (RUN/bag, rosbag2 MCAP) plus RUN/fleet.yaml and RUN/params/; never ROS.
Writes into the output directory: fig4_trajectories.png, fig5_tracking_error.png,
fig6_slip_time_series.png, fig7_regression.png, fig8_surfaces.png, fig9_consensus.png (when a run
has consensus models), report.md, analysis.json, and caches: the ground-truth surface
(ground_truth_mu*.npz) and, when no run has a uniform friction map, the simulated uniform-mu
data set (uniform_mu*.npz). On a fresh clone it runs ./scripts/setup.sh and enters the
environment itself, like scripts/fleet.py.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import argparse
import hashlib
import json
import math
import time

import numpy as np

import matplotlib

matplotlib.use("Agg")           # before pyplot: figures are files, no display needed
import matplotlib.pyplot as plt  # noqa: E402

from rosbags.highlevel import AnyReaderError  # noqa: E402
from rosbags.rosbag2 import ReaderError  # noqa: E402
from rosbags.serde import SerdeError  # noqa: E402

from slip_fleet import run_analysis as ra  # noqa: E402
from slip_fleet.bag_data import RunData, bag_path, load_run  # noqa: E402
from slip_fleet.tracking_table import format_course_table, format_table  # noqa: E402
from slip_sim.friction_field import friction_image  # noqa: E402
from slip_sim.terrain import TerrainMap  # noqa: E402

DPI = 110                      # set from --dpi in main

ROOT = Path(__file__).resolve().parents[3]   # the checkout: src/slip_fleet/slip_fleet/ -> .

COLOURS = {"none": "tab:red", "exponential": "tab:orange", "irls": "tab:blue", "irls_position": "tab:green"}
EXTRA_COLOURS = ["tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]
SEED_NAMES = {"none": "baseline", "exponential": "EXP", "irls": "IRLS", "irls_position": "IRLS position"}
SEED_STRATEGIES = ("none", "exponential", "irls")   # the seed's comparison (SEED_FIG5)
# model.md section 10: the seed's Fig. 5 (5 robots, 50 s laps), laps 1..5
SEED_FIG5 = {"none": ([0.064, 0.081, 0.081, 0.081, 0.081], [0.0154, 0.0155, 0.0155, 0.0155, 0.0155]),
             "exponential": ([0.036, 0.042, 0.042, 0.042, 0.042], [0.0189, 0.0177, 0.0177, 0.0177, 0.0177]),
             "irls": ([0.064, 0.023, 0.017, 0.014, 0.016], [0.0154, 0.0125, 0.0105, 0.0103, 0.0101])}
SEED_TABLE3 = (0.54, 0.90, 0.82)
R2_TARGET = 0.95
CONSENSUS_TOL = 1e-6
OUT_LABELS = ("beta_l (m/s)", "beta_r (m/s)", "alpha (rad)")
OUT_NAMES = ("beta_l", "beta_r", "alpha")


def log(args, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run directories written by scripts/fleet.py")
    ap.add_argument("--out", help="output directory (default: the run itself for one run, "
                                  "the runs' common parent for several)")
    ap.add_argument("--robot", type=int, default=0, help="robot of the slip time series (Fig. 6)")
    ap.add_argument("--uniform-run", help="run at uniform friction whose samples feed the regression "
                                          "(default: one of RUNS with a uniform map, else simulate)")
    ap.add_argument("--mu", type=float, default=0.1, help="friction of the simulated uniform data set")
    ap.add_argument("--uniform-robots", type=int, default=3, help="robots of the simulated data set")
    ap.add_argument("--uniform-laps", type=float, default=3.0, help="laps of the simulated data set")
    ap.add_argument("--gt-grid", type=int, default=12, help="ground-truth grid points per wheel")
    ap.add_argument("--gt-settle", type=float, default=6.0, help="settle time per ground-truth pair (s)")
    ap.add_argument("--min-cell-samples", type=int, default=ra.MIN_CELL_SAMPLES,
                    help="samples a grid cell needs to count as covered by the data")
    ap.add_argument("--no-regression", action="store_true", help="skip Fig. 7-8 / Table III")
    ap.add_argument("--dpi", type=int, default=110, help="resolution of the PNGs")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def default_out(runs: list[Path]) -> Path:
    if len(runs) == 1:
        return runs[0]
    return Path(os.path.commonpath([str(r.resolve()) for r in runs]))


def labels_for(runs: list[RunData]) -> list[str]:
    names = [r.strategy for r in runs]
    return [n if names.count(n) == 1 else f"{n} ({r.run_dir.name})" for n, r in zip(names, runs)]


def colour_for(label: str, strategy: str, i: int) -> str:
    """The strategy's colour; runs sharing a strategy get distinct extra colours."""
    if label == strategy and strategy in COLOURS:
        return COLOURS[strategy]
    return EXTRA_COLOURS[i % len(EXTRA_COLOURS)]


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------
def fig_trajectories(runs, labels, colours, laps_shown, path: Path) -> None:
    """Seed Fig. 4: desired vs actual paths of lap 1 and lap 5 over the friction map, and, below,
    the position error along the loop during those laps (the paths alone hide centimetres)."""
    plan = runs[0].plan
    terrain = plan.terrain
    n = len(laps_shown)
    fig, axes = plt.subplots(2, n, figsize=(6.6 * n, 9.4), squeeze=False,
                             gridspec_kw={"height_ratios": [2.3, 1.0]})
    ref = plan.trajectory.path_points(600)
    via = plan.trajectory.via_points
    patches = isinstance(terrain, TerrainMap)
    fr = terrain.friction if patches else friction_image(terrain)[2]    # a smooth field (issue 15): its image
    span = float(np.ptp(fr)) + 0.02
    for col, lap in enumerate(laps_shown):
        ax, ax_e = axes[0, col], axes[1, col]
        im = ax.imshow(fr, origin="lower", extent=(terrain.x_min, terrain.x_max, terrain.y_min, terrain.y_max),
                       cmap="YlGn", alpha=0.55, vmin=fr.min() - 0.3 * span, vmax=fr.max() + 0.1 * span,
                       interpolation="nearest" if patches else "bilinear", zorder=0)
        for i in range(terrain.num_patches if patches else 0):
            cx, cy = terrain.patch_center(i)
            ax.text(cx, cy + 0.42 * terrain.patch_size, f"mu = {terrain.patch_friction(i):.3f}",
                    ha="center", va="top", fontsize=8, color="0.2", zorder=1)
        ax.plot(np.r_[ref[:, 0], ref[:1, 0]], np.r_[ref[:, 1], ref[:1, 1]], "k--", lw=1.3, label="reference", zorder=3)
        ax.plot(via[:, 0], via[:, 1], "ko", ms=4, label="via points", zorder=4)
        for run, label, colour in zip(runs, labels, colours):
            first = True
            for robot, data in sorted(run.robots.items()):
                tr = data.truth
                if tr["t"].size == 0 or robot >= run.phases.size:
                    continue
                sel = ra.lap_of(run, tr["t"]) == lap
                if not np.any(sel):
                    continue
                ax.plot(tr["x"][sel], tr["y"][sel], "-", color=colour, lw=1.0, alpha=0.85,
                        label=label if first else None, zorder=5)
                rs = run.plan.trajectory.sample(np.maximum(tr["t"][sel], 0.0), float(run.phases[robot]))
                e = np.hypot(tr["x"][sel] - rs.x, tr["y"][sel] - rs.y)
                s_arc = np.asarray(rs.s, dtype=float).copy()
                wrap = np.flatnonzero(np.diff(s_arc) < -0.5 * run.plan.trajectory.length)
                s_arc, e = np.insert(s_arc, wrap + 1, np.nan), np.insert(e, wrap + 1, np.nan)  # break at s = 0
                ax_e.plot(s_arc, e, "-", color=colour, lw=0.8, alpha=0.8, label=label if first else None)
                first = False
        partial = any(float(r.config["laps"]) < lap for r in runs)
        ax.set_title(f"lap {lap}" + (" (partial)" if partial else ""))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        ax.set_xlim(terrain.x_min - 0.2, terrain.x_max + 0.2)
        ax.set_ylim(terrain.y_min - 0.2, terrain.y_max + 0.2)
        ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
        ax_e.set_xlabel("position along the loop from the first via point, s (m)")
        ax_e.set_ylabel("|e_xy| (m)")
        ax_e.set_xlim(0, plan.trajectory.length)
        ax_e.set_ylim(bottom=0)
        ax_e.grid(alpha=0.3)
        ax_e.set_title(f"lap {lap}: position error along the loop, one line per robot", fontsize=10)
    cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, pad=0.02)
    cb.set_label("friction coefficient mu")
    fig.suptitle("Desired vs actual trajectories (seed Fig. 4); all robots of each run")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig_tracking(tables, labels, colours, strategies, laps_run, path: Path) -> None:
    """Seed Fig. 5: per-lap mean tracking error, xy and theta, per strategy; a third panel, the
    course error |e_theta + alpha| (tracking_table), when the tables have it."""
    with_course = any(np.isfinite(r.get("course_error_rad", np.nan)) for rows in tables for r in rows)
    fig, axes = plt.subplots(1, 3 if with_course else 2, figsize=(17 if with_course else 12, 4.6))
    keys = ("xy_error_m", "theta_error_rad", "course_error_rad")[:len(axes)]
    for rows, label, colour, strategy, run_laps in zip(tables, labels, colours, strategies, laps_run):
        laps = np.array([r["lap"] for r in rows])
        for ax, key in zip(axes, keys):
            vals = np.array([r.get(key, np.nan) for r in rows])
            ax.plot(laps, vals, "o-", color=colour, label=label)
            part = laps > run_laps + 1e-9
            if np.any(part):
                ax.plot(laps[part], vals[part], "o", color="white", mec=colour, ms=5,
                        label=f"{label}: partial lap" if ax is axes[0] else None)
    for strategy in dict.fromkeys(strategies):
        if strategy in SEED_FIG5:
            xy, th = SEED_FIG5[strategy]
            kw = dict(color=COLOURS[strategy], ls=":", marker=".", alpha=0.6, label=f"seed {SEED_NAMES[strategy]}")
            axes[0].plot(range(1, 6), xy, **kw)
            axes[1].plot(range(1, 6), th, **kw)
    axes[0].set_ylabel("mean |e_xy| (m)")
    axes[1].set_ylabel("mean |e_theta| (rad)")
    if with_course:
        axes[2].set_ylabel("mean |e_theta + alpha| (rad)")
        axes[2].set_title("course error: direction of motion vs the path (eq. 7's heading term)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("lap")
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.legend(fontsize=8)
    fig.suptitle("Average tracking error per lap, mean over robots (seed Fig. 5); dotted: the seed's values")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


TURN = (4.4, 7.6)   # a fixed turn (wheel_l, wheel_r) (rad/s) for the slip-map figure (bench/issue15.py)


def fig_position_map(run, path: Path, n: int = 91) -> bool:
    """Issue 15: the learned slip at a fixed turn as a map over x, y (the last final global model
    of a position-aware run) next to the true friction map. False when the run has no such model."""
    from slip_estimator.position_map import PositionSlipModel

    final = [m for d in run.robots.values() for m in d.models
             if m.spatial_map and 0 in m.patches and m.patches[0].valid]
    if not final:
        return False
    msg = max(final, key=lambda m: (m.update, m.irls_iteration, -m.robot))
    mp = msg.patches[0]
    model = PositionSlipModel(mp.theta, msg.position_features(),
                              np.stack([mp.input_min, mp.input_max], axis=1), mp.num_samples)
    xs, ys, mu = friction_image(run.plan.terrain, n)
    X, Y = np.meshgrid(xs, ys)
    slips = model.predict(np.full(X.size, TURN[0]), np.full(X.size, TURN[1]), X.ravel(), Y.ravel())
    ref = run.plan.trajectory.path_points(400)
    ext = (xs[0], xs[-1], ys[0], ys[-1])
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.8))
    panels = [("true friction mu (-)", mu)] + [(f"learned {OUT_LABELS[k]} at wheels {TURN}", slips[k].reshape(X.shape))
                                               for k in range(3)]
    for ax, (title, img) in zip(axes, panels):
        im = ax.imshow(img, origin="lower", extent=ext, cmap="viridis", interpolation="bilinear")
        ax.plot(ref[:, 0], ref[:, 1], "w--", lw=1.0)
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"position-aware slip map, update {msg.update} (robot {msg.robot}'s copy), "
                 f"{mp.num_samples} samples; loop dashed")
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return True


def fig_instantaneous(score, label: str, path: Path, seconds: float = 12.0) -> None:
    """Issue 15: the true instantaneous slip of one robot over a few seconds of the scored laps,
    with the map's and the instantaneous model's predictions."""
    s = score.series
    t = s["t"]
    sel = (t >= t[0] + 0.5 * (t[-1] - t[0])) & (t <= t[0] + 0.5 * (t[-1] - t[0]) + seconds)
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t[sel], s["truth"][k, sel], "k-", lw=1.2, label="true (ground-truth motion)")
        ax.plot(t[sel], s["map"][k, sel], "-", color="tab:blue", lw=1.0,
                label=f"map, the controller's (r^2 = {score.r2_map[k]:.3f})")
        ax.plot(t[sel], s["model"][k, sel], "--", color="tab:red", lw=1.0,
                label=f"instantaneous model (r^2 = {score.r2_instantaneous[k]:.3f})")
        ax.set_ylabel(OUT_LABELS[k])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("sim time (s)")
    fig.suptitle(f"{label}: robot {int(s['robot'])}, {seconds:g} s of laps {score.laps[0]}-{score.laps[1]} "
                 "(r^2 over all robots and those laps)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def moving_average(y: np.ndarray, n: int) -> np.ndarray:
    if y.size < n or n < 2:
        return y
    k = np.ones(n) / n
    out = np.convolve(y, k, mode="same")
    half = n // 2
    out[:half], out[-half:] = np.nan, np.nan
    return out


def fig_slip_series(runs, labels, colours, robot: int, path: Path) -> list[dict]:
    """Seed Fig. 6: measured (slip_samples) vs predicted (tracking_status compensation) slip."""
    cols = [(r, lab, c) for r, lab, c in zip(runs, labels, colours) if robot in r.robots]
    stats = []
    fig, axes = plt.subplots(3, max(1, len(cols)), figsize=(7.0 * max(1, len(cols)), 8.2), squeeze=False,
                             sharex="col")
    for j, (run, label, colour) in enumerate(cols):
        d = run.robots[robot]
        s, st = d.samples, d.status
        dt = float(run.config.get("control_period", 0.02))
        n_avg = max(3, int(round(0.5 / dt)) | 1)
        row_stats = {"label": label, "robot": robot}
        for k, (name, ylabel) in enumerate(zip(OUT_NAMES, OUT_LABELS)):
            ax = axes[k, j]
            acc = s["accepted"].astype(bool) if s["t"].size else np.zeros(0, bool)
            if s["t"].size:
                ax.plot(s["t"], s[name], "-", color="0.75", lw=0.4, label="measured (eq. 11-16)")
                ax.plot(s["t"][acc], moving_average(s[name][acc], n_avg), "-", color="0.3", lw=0.8,
                        label="measured, 0.5 s mean")
            if st["t"].size:
                ax.plot(st["t"], st[name], "-", color=colour, lw=1.2, label=f"predicted ({label})")
            shown = np.r_[s[name][acc] if s["t"].size else [], st[name] if st["t"].size else []]
            shown = shown[np.isfinite(shown)]
            if shown.size:
                lo, hi = np.percentile(shown, [0.5, 99.5])
                pad = 0.15 * (hi - lo + 1e-6)
                ax.set_ylim(lo - pad, hi + pad)
            if s["t"].size and st["t"].size:
                # compare where the model is in use (after the first model, or everywhere for exp.),
                # on the samples the estimator accepted (no start-up or transient kicks)
                common, i_s, i_p = np.intersect1d(np.round(s["t"], 6), np.round(st["t"], 6), return_indices=True)
                use = acc[i_s].copy()
                if run.strategy in ("irls", "irls_position"):
                    use &= st["model_round"][i_p] > 0
                if np.count_nonzero(use) > 2:
                    m = s[name][i_s][use]
                    p = st[name][i_p][use]
                    row_stats[name] = {"rmse": float(np.sqrt(np.mean((m - p) ** 2))),
                                       "rms_measured": float(np.sqrt(np.mean(m ** 2))),
                                       "corr": float(np.corrcoef(m, p)[0, 1]) if np.std(p) > 0 else float("nan"),
                                       "n": int(use.sum())}
            laps = ra.lap_of(run, st["t"] if st["t"].size else s["t"])
            tt = st["t"] if st["t"].size else s["t"]
            for b in np.flatnonzero(np.diff(laps) != 0):
                ax.axvline(tt[b + 1], color="k", ls=":", lw=0.8)
            if st["t"].size and np.any(st["model_round"] > 0):
                for b in np.flatnonzero(np.diff(st["model_round"]) != 0):
                    ax.axvline(st["t"][b + 1], color=colour, ls="-", lw=0.5, alpha=0.35)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.25)
            if k == 0:
                ax.set_title(f"{label}, robot {robot}")
                ax.legend(fontsize=7, loc="upper right", ncol=3)
        axes[2, j].set_xlabel("sim time (s)   (dotted: lap boundaries; thin: new global model)")
        stats.append(row_stats)
    fig.suptitle("Measured vs predicted slip over time (seed Fig. 6)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return stats


def fig_regression(scores, path: Path) -> None:
    """Seed Fig. 7: ground truth vs predicted at the covered grid nodes."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    markers = ["o", "s", "^", "x"]
    show = [scores[0]] + [s for s in scores[1:] if s.spec.mode == "seed"]
    for k, ax in enumerate(axes):
        lo = min(float(np.min(s.grid_truth[:, k])) for s in show)
        hi = max(float(np.max(s.grid_truth[:, k])) for s in show)
        for i, s in enumerate(show):
            ax.plot(s.grid_truth[:, k], s.grid_pred[:, k], markers[i % 4], ms=4, alpha=0.75,
                    mfc="none" if i else None, label=f"{s.spec.name}: r^2 = {s.r2_grid[k]:.3f}")
        pad = 0.05 * (hi - lo + 1e-9)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "k-", lw=0.8)
        ax.set_xlabel(f"ground truth {OUT_LABELS[k]}")
        ax.set_ylabel(f"predicted {OUT_LABELS[k]}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("True vs predicted slip on the covered wheel-speed grid (seed Fig. 7)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig_surfaces(surface, covered, score, data, path: Path) -> None:
    """Seed Fig. 8: fitted vs ground-truth surfaces over the covered wheel speeds."""
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)

    WL, WR = np.asarray(surface["wheel_l"]), np.asarray(surface["wheel_r"])
    truth = ra.surface_truth(surface)
    pred = ra.predict(score.spec.features, score.theta, WL.ravel(), WR.ravel()).reshape(truth.shape)
    fig = plt.figure(figsize=(17, 5.6))
    rng = np.random.default_rng(0)
    pick = rng.choice(len(data), size=min(len(data), 1500), replace=False)
    for k in range(3):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        t = np.where(covered, truth[..., k], np.nan)
        p = np.where(covered, pred[..., k], np.nan)
        ax.plot_wireframe(WL, WR, t, color="k", lw=0.8, label="ground truth (noise-free)")
        ax.plot_surface(WL, WR, p, cmap="viridis", alpha=0.55, linewidth=0, antialiased=True)
        ax.scatter(data.wheel_l[pick], data.wheel_r[pick], data.Y[pick, k], s=1, c="tab:red", alpha=0.15,
                   label="samples")
        ax.plot([], [], color="tab:olive", lw=6, alpha=0.55, label=f"fit: {score.spec.name}")
        ax.set_xlabel("wheel_l (rad/s)")
        ax.set_ylabel("wheel_r (rad/s)")
        ax.set_zlabel(OUT_LABELS[k])
        zlo, zhi = np.nanmin(np.r_[t.ravel(), p.ravel()]), np.nanmax(np.r_[t.ravel(), p.ravel()])
        pad = 0.25 * (zhi - zlo + 1e-9)
        ax.set_zlim(zlo - pad, zhi + pad)
        ax.set_title(f"{OUT_NAMES[k]}: r^2 = {score.r2_grid[k]:.3f}")
        ax.view_init(elev=24, azim=-128)
        if k == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Fitted vs ground-truth slip surfaces at mu = {data.mu:g}, covered grid nodes only (seed Fig. 8)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig_consensus(items, path: Path) -> None:
    """Distance of every robot's global model to the centralised fit, and the bytes on the ring."""
    fig, axes = plt.subplots(len(items), 2, figsize=(13, 4.3 * len(items)), squeeze=False)
    for (label, run, rows), (ax0, ax1) in zip(items, axes):
        keys = sorted({(r.update, r.irls_iteration) for r in rows})
        index = {k: i for i, k in enumerate(keys)}
        fleet = tuple(sorted(run.robots))
        for j, robot in enumerate(sorted({r.robot for r in rows})):
            mine = [r for r in rows if r.robot == robot]
            x = np.array([index[(r.update, r.irls_iteration)] + 0.08 * (j - 2) for r in mine])
            y = np.array([max(r.distance, 1e-17) if math.isfinite(r.distance) else np.nan for r in mine])
            line, = ax0.semilogy(x, y, "o", ms=3.5, label=f"robot {robot}")
            part = np.array([bool(r.contributors) and r.contributors != fleet for r in mine])
            if np.any(part):
                ax0.semilogy(x[part], y[part], "x", ms=8, color=line.get_color(),
                             label=f"robot {robot}: not all robots contributed")
        starts = [b for b, (u, it) in enumerate(keys) if b == 0 or keys[b - 1][0] != u]
        for b in starts[1:]:
            ax0.axvline(b - 0.5, color="0.7", lw=0.6)
        step = max(1, len(starts) // 12)
        ax0.set_xticks([starts[i] for i in range(0, len(starts), step)])
        ax0.set_xticklabels([f"u{keys[starts[i]][0]}" for i in range(0, len(starts), step)])
        ax0.axhline(CONSENSUS_TOL, color="k", ls=":", lw=0.8, label=f"{CONSENSUS_TOL:g}")
        ax0.set_xlabel("estimator update (u) and its IRLS rounds, in order; grey lines separate updates")
        ax0.set_ylabel("||theta_i - theta_central|| / ||theta_central||")
        ax0.set_title(f"{label}: global model vs centralised fit (max over patches)")
        ax0.grid(alpha=0.3, which="both")
        ax0.legend(fontsize=7, ncol=3)
        for robot, d in sorted(run.robots.items()):
            c = d.consensus
            if c["t"].size:
                ax1.plot(np.arange(1, c["t"].size + 1), c["bytes_sent"] / 1e6, "-", lw=1.2, label=f"robot {robot} sent")
        ax1.set_xlabel("consensus_status message (one per completed or failed round)")
        ax1.set_ylabel("cumulative bytes sent (MB)")
        ax1.set_title(f"{label}: bytes on the ring")
        ax1.grid(alpha=0.3)
        ax1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Regression data
# ---------------------------------------------------------------------------------------------
def regression_data(args, runs: list[RunData], out: Path):
    """Uniform-friction data: --uniform-run, else a uniform run among RUNS, else simulated (cached)."""
    if args.uniform_run:
        urun = load_run(args.uniform_run, progress=None if args.quiet else print)
        return ra.regression_data_from_run(urun)
    for run in runs:
        if ra.uniform_mu(run) is not None:
            return ra.regression_data_from_run(run)
    cfg = runs[0].config
    key = json.dumps({k: cfg.get(k) for k in ("trajectory", "control_period", "physics_dt", "noise", "seed")}
                     | {"est": {k: cfg.get("estimator", {}).get(k) for k in ("warmup_time", "max_wheel_accel")}},
                     sort_keys=True)
    digest = hashlib.sha1(key.encode()).hexdigest()[:8]
    path = out / f"uniform_mu{args.mu:g}_{args.uniform_robots}x{args.uniform_laps:g}_{digest}.npz"
    if path.is_file():
        try:
            data = ra.RegressionData.load(path)
            data.source += f" [cached in {path.name}]"
            return data
        except (OSError, KeyError, ValueError):
            pass
    t0 = time.monotonic()
    data = ra.generate_regression_data(cfg, args.mu, args.uniform_robots, args.uniform_laps,
                                       progress=None if args.quiet else print)
    log(args, f"  simulated {len(data)} accepted samples in {time.monotonic() - t0:.0f} s -> {path.name}")
    data.save(path)
    return data


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------
def fmt(v, digits=4) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def run_table(runs, labels) -> list[str]:
    lines = ["| run | strategy | robots | laps | seed | sim time (s) | real-time factor | bag messages read |",
             "|---|---|---|---|---|---|---|---|"]
    for run, label in zip(runs, labels):
        s = run.summary
        lines.append(f"| `{run.run_dir}` | {label} | {run.config['robots']} | {run.config['laps']} | "
                     f"{run.config['seed']} | {fmt(s.get('sim_time_s'), 1)} | {fmt(s.get('real_time_factor'), 2)} | "
                     f"{sum(run.topic_counts.values())} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    global DPI
    DPI = max(30, int(args.dpi))
    run_dirs = [Path(r) for r in args.runs]
    for r in run_dirs:
        if not (r / "fleet.yaml").is_file():
            print(f"analyze: {r} is not a run directory (no fleet.yaml)", file=sys.stderr)
            return 2
        if not bag_path(r).is_dir():
            print(f"analyze: {r} has no bag (was it run with --no-record, or without the recorder?)",
                  file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else default_out(run_dirs)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    progress = None if args.quiet else print

    runs = []
    for r in run_dirs:
        log(args, f"analyze: reading {r}")
        try:
            runs.append(load_run(r, progress=progress))
        except (OSError, ValueError, KeyError, ReaderError, AnyReaderError, SerdeError) as exc:
            print(f"analyze: cannot read {r}: {exc}", file=sys.stderr)
            return 2
        if not runs[-1].robots:
            print(f"analyze: the bag of {r} holds none of the robots' topics", file=sys.stderr)
            return 2
    labels = labels_for(runs)
    strategies = [r.strategy for r in runs]
    colours = [colour_for(lab, s, i) for i, (lab, s) in enumerate(zip(labels, strategies))]
    result: dict = {"runs": [str(r.run_dir) for r in runs], "labels": labels, "out": str(out)}
    report = ["# Fleet run analysis", "",
              f"Generated by `scripts/analyze.py {' '.join(args.runs)}`"
              + (f" (output `{out}`)" if args.out else "") + ".", "", "## Runs", ""]
    report += run_table(runs, labels)

    # ---- Fig. 5: per-lap tracking error ----------------------------------------------------------
    tables, live = [], []
    for run in runs:
        errors = ra.lap_errors(run)
        rows = errors.rows()
        tables.append(rows)
        live.append(ra.live_table_difference(run, rows))
    result["tracking"] = {lab: rows for lab, rows in zip(labels, tables)}
    fig_tracking(tables, labels, colours, strategies, [float(r.config["laps"]) for r in runs],
                 out / "fig5_tracking_error.png")
    report += ["", "## Tracking error per lap (seed Fig. 5)", "",
               "Mean over robots of each robot's lap mean of |e_xy| (m) and |e_theta| (rad), from the "
               "recorded `ground_truth` poses against the reference (`tracking_table.LapErrors`, the "
               "orchestrator's own table). Lap k holds the times whose reference is in its k-th traversal, "
               "so lap 1 includes the start-up ramp.", "",
               format_table(dict(zip(labels, tables))), ""]
    course = format_course_table(dict(zip(labels, tables)))
    if course:
        report += ["Course error per lap: mean |e_theta + alpha| (rad) with the true side slip alpha = "
                   "atan2(v, u) of the recorded body twist, the direction the robot moves in against the "
                   "path's (the heading term of the seed's Lyapunov function, eq. 7). A controller that "
                   "compensates side slip steers this to zero and lets the body heading differ from the "
                   "path's by -alpha, so |e_theta| alone under-rates a good side-slip estimate.", "",
                   course, ""]
    for run, label in zip(runs, labels):
        if float(run.config["laps"]) < run.laps:
            report.append(f"- {label}: {run.config['laps']} laps, so lap {run.laps} is partial.")
    for label, d in zip(labels, live):
        report.append(f"- {label}: " + ("no live `tracking_errors.json` to compare" if d is None else
                                         f"largest difference to the live `tracking_errors.json`: {d:.2e}"))
    report += ["", "The seed's values (model.md section 10, 5 robots, 50 s laps):", "",
               "| lap | baseline xy | EXP xy | IRLS xy | baseline theta | EXP theta | IRLS theta |",
               "|---|---|---|---|---|---|---|"]
    for k in range(5):
        report.append(f"| {k + 1} | " + " | ".join(f"{SEED_FIG5[s][0][k]:.3f}" for s in SEED_STRATEGIES)
                      + " | " + " | ".join(f"{SEED_FIG5[s][1][k]:.4f}" for s in SEED_STRATEGIES) + " |")
    report += ["", "![Fig. 5](fig5_tracking_error.png)", ""]

    # ---- issue 15: the position-aware map over x, y next to the true friction ----------------------
    for run, label in zip(runs, labels):
        name = f"position_map_{label}.png".replace("/", "_").replace(" ", "_")
        if fig_position_map(run, out / name):
            report += [f"Position-aware slip map of {label} (slip at wheels {TURN} rad/s over x, y, next to the "
                       "true friction):", "", f"![position map]({name})", ""]

    # ---- issue 15: the fleet's models against the instantaneous slip ------------------------------
    scored = [(run, label, ra.instantaneous_r2(run)) for run, label in zip(runs, labels)]
    scored = [(run, label, sc) for run, label, sc in scored if sc is not None]
    if scored:
        report += ["## Models against the instantaneous slip (issue 15)", "",
                   "r^2 of the models each robot's consensus had published before each step of laps "
                   f"{scored[0][2].laps[0]}-{scored[0][2].laps[1]}, against the slip of the recorded ground-truth "
                   "motion at the step's encoder wheel speeds (seed eq. 11-16), all robots pooled. The map is what "
                   "the controller uses (the closed-loop slip expected at a wheel speed and place); the model of "
                   "the instantaneous slip adds the wheel-speed history terms and is solved from the same sums "
                   "(`slip_estimator.instantaneous`).", "",
                   "| run | map: beta_l | beta_r | alpha | instantaneous model: beta_l | beta_r | alpha | steps |",
                   "|---|---|---|---|---|---|---|---|"]
        result["instantaneous_r2"] = {}
        for run, label, sc in scored:
            report.append(f"| {label} | " + " | ".join(f"{v:.3f}" for v in sc.r2_map) + " | "
                          + " | ".join(f"{v:.3f}" for v in sc.r2_instantaneous) + f" | {sc.samples} |")
            result["instantaneous_r2"][label] = {"map": sc.r2_map.tolist(),
                                                 "instantaneous": sc.r2_instantaneous.tolist(),
                                                 "samples": sc.samples, "laps": list(sc.laps)}
        for run, label, sc in scored:
            met = bool(np.all(sc.r2_instantaneous >= R2_TARGET))
            name = f"instantaneous_slip_{label}.png".replace("/", "_").replace(" ", "_")
            fig_instantaneous(sc, label, out / name)
            report += ["", f"{label}: the model of the instantaneous slip against the target r^2 >= {R2_TARGET}: "
                       + ("**met** for all three slips." if met else "**not met** (" + ", ".join(
                           f"{n} {v:.3f}" for n, v in zip(OUT_NAMES, sc.r2_instantaneous) if v < R2_TARGET) + ")."),
                       "", f"![instantaneous slip]({name})"]
        report.append("")

    # ---- Fig. 4: trajectories --------------------------------------------------------------------
    max_laps = max(r.laps for r in runs)
    laps_shown = [1] if max_laps == 1 else [1, min(5, max_laps)]
    fig_trajectories(runs, labels, colours, laps_shown, out / "fig4_trajectories.png")
    report += ["## Desired vs actual trajectories (seed Fig. 4)", "",
               f"Laps {' and '.join(str(lap) for lap in laps_shown)}: the friction map (shades of green, mu "
               "written in each patch), the via points, the reference loop and every robot's true path "
               "(`ground_truth`) during that lap, one colour per run.", "",
               "![Fig. 4](fig4_trajectories.png)", ""]

    # ---- Fig. 6: slip time series ----------------------------------------------------------------
    stats = fig_slip_series(runs, labels, colours, args.robot, out / "fig6_slip_time_series.png")
    result["slip_series"] = stats
    report += ["## Measured vs predicted slip (seed Fig. 6)", "",
               f"Robot {args.robot}: the slip measured from the sensors (`slip_samples`, seed eq. 11-16; "
               "raw and a 0.5 s running mean) and the slip the controller predicted and compensated "
               "(`tracking_status` `*_compensation`, evaluated at the feed-forward wheel speeds). Below: "
               "RMS of measured - predicted and the correlation, over the accepted samples of the steps where "
               "a model was in use (IRLS: after the first global model).", "",
               "| run | output | RMS(measured - predicted) | RMS(measured) | correlation | steps |",
               "|---|---|---|---|---|---|"]
    for st in stats:
        for name in OUT_NAMES:
            if name in st:
                v = st[name]
                report.append(f"| {st['label']} | {name} | {v['rmse']:.4f} | {v['rms_measured']:.4f} | "
                              f"{fmt(v['corr'], 3)} | {v['n']} |")
    report += ["", "![Fig. 6](fig6_slip_time_series.png)", ""]

    # ---- Fig. 7-8, Table III: regression quality ---------------------------------------------------
    if not args.no_regression:
        log(args, "analyze: regression quality (Table III)")
        data = regression_data(args, runs, out)
        gl, gr = ra.coverage_grid(data.wheel_l, data.wheel_r, args.gt_grid)
        surface, gt_path, cached = ra.ground_truth_surface(out, data.mu, gl, gr, args.gt_settle, progress)
        covered = ra.covered_nodes(data.wheel_l, data.wheel_r, gl, gr, args.min_cell_samples)
        if covered.sum() < 3:
            log(args, f"  only {int(covered.sum())} grid nodes hold {args.min_cell_samples} samples; "
                      "scoring every node of the grid instead")
            covered = np.ones_like(covered, dtype=bool)
        rounds = int(runs[0].estimator_param("irls_rounds", 8))
        scores = []
        for spec in ra.default_fit_specs(rounds):
            try:
                scores.append(ra.score_fit(data, spec, surface, covered))
            except ValueError as exc:
                log(args, f"  {exc}")
        if not scores:
            raise SystemExit("analyze: no regression fit was well-posed")
        clean = ra.noise_free_data(data)
        clean_score = ra.score_fit(clean, scores[0].spec, surface, covered) if clean is not None else None
        fig_regression(scores, out / "fig7_regression.png")
        fig_surfaces(surface, covered, scores[0], data, out / "fig8_surfaces.png")
        result["regression"] = {
            "source": data.source, "samples": len(data), "mu": data.mu,
            "grid_wheel_l": [float(gl[0]), float(gl[-1])], "grid_wheel_r": [float(gr[0]), float(gr[-1])],
            "grid": args.gt_grid, "covered_nodes": int(covered.sum()), "ground_truth_cache": str(gt_path),
            "fits": {s.spec.name: {"r2_grid": s.r2_grid.tolist(), "r2_data": s.r2_data.tolist()} for s in scores},
            "noise_free_fit": None if clean_score is None else {"r2_grid": clean_score.r2_grid.tolist(),
                                                                "r2_data": clean_score.r2_data.tolist()}}
        ours = scores[0]
        met = bool(np.all(ours.r2_grid >= R2_TARGET))
        report += ["## Regression quality (seed Fig. 7-8, Table III)", "",
                   f"Data: {data.source}; {len(data)} samples at uniform mu = {data.mu:g}, the estimator's "
                   "acceptance rules applied (warm-up, wheel range, transients), all patches pooled (seed: "
                   "\"aggregated\").",
                   f"Ground truth: `slip_sim.ground_truth.slip_surface(mu = {data.mu:g})`, noise-free "
                   f"steady state, on a {args.gt_grid} x {args.gt_grid} grid spanning the data's wheel speeds "
                   f"(wheel_l {gl[0]:.2f}..{gl[-1]:.2f}, wheel_r {gr[0]:.2f}..{gr[-1]:.2f} rad/s; "
                   f"{'cached' if cached else 'computed, cached'} in `{gt_path.name}`; "
                   "largest slip change over the last "
                   f"0.5 s of the settling: {float(np.max(surface['settle_change'])):.1e}).",
                   f"Scored on the {int(covered.sum())} grid nodes whose cell holds at least "
                   f"{args.min_cell_samples} samples (the wheel speeds the data cover: the closed-loop data lie "
                   "on a curved band, and a box or hull around it would score extrapolation), and, as a second "
                   "view, at the samples themselves (ground truth interpolated there, so regions count as often "
                   "as the robots drive them).", "",
                   "| fit | r^2 beta_l | r^2 beta_r | r^2 alpha | at samples: beta_l | beta_r | alpha |",
                   "|---|---|---|---|---|---|---|"]
        for s in scores:
            report.append(f"| {s.spec.name} | " + " | ".join(f"{v:.3f}" for v in s.r2_grid) + " | "
                          + " | ".join(f"{v:.3f}" for v in s.r2_data) + " |")
        report.append("| seed Table III | " + " | ".join(f"{v:.2f}" for v in SEED_TABLE3) + " | | | |")
        if clean_score is not None:
            report.append(f"| {clean_score.spec.name} on the noise-free slips (diagnostic) | "
                          + " | ".join(f"{v:.3f}" for v in clean_score.r2_grid) + " | "
                          + " | ".join(f"{v:.3f}" for v in clean_score.r2_data) + " |")
        report += ["", f"Target r^2 >= {R2_TARGET} on each output (covered grid, ours): "
                   + ("**met**." if met else "**not met** ("
                      + ", ".join(f"{n} {v:.3f}" for n, v in zip(OUT_NAMES, ours.r2_grid) if v < R2_TARGET) + ").")]
        if clean_score is not None:
            report += ["", "The diagnostic row fits the same samples with the simulator's noise-free slips as "
                       "targets (same wheel speeds, same acceptance). Where it is no better than the noisy fit, "
                       "sensor noise is not what limits r^2: the closed-loop slip itself is not the steady-state "
                       "slip of the instantaneous wheel speeds (the commands change faster than the body "
                       "velocity follows), so a wheel-speed regression of such data is biased against the "
                       "steady-state surface whatever its features."]
        report += ["", "![Fig. 7](fig7_regression.png)", "", "![Fig. 8](fig8_surfaces.png)", ""]

    # ---- consensus ---------------------------------------------------------------------------------
    items = []
    report += ["## Consensus: global models vs the centralised fit", ""]
    result["consensus"] = {}
    for run, label in zip(runs, labels):
        if not any(d.models for d in run.robots.values()):
            report.append(f"- {label}: no `slip_model` messages in the bag.")
            continue
        log(args, f"analyze: consensus check of {label}")
        rows = ra.consensus_rows(run, progress)
        items.append((label, run, rows))
        finite = [r.distance for r in rows if math.isfinite(r.distance)]
        mode = run.estimator_param("consensus_mode", "distributed_irls")
        result["consensus"][label] = {
            "mode": mode, "models": len(rows), "max_distance": max(finite) if finite else None,
            "rows": [{"robot": r.robot, "update": r.update, "irls_iteration": r.irls_iteration, "round": r.round,
                      "t": r.t, "distance": r.distance, "validity_mismatch": r.validity_mismatch,
                      "count_mismatch": r.count_mismatch} for r in rows],
            "bytes": ra.bytes_summary(run)}
        report += [f"### {label}", "",
                   f"Each robot's `slip_model` of every (update, IRLS round) against the centralised fit of the "
                   f"pooled accepted `slip_samples` of the contributing robots up to the update's stamp "
                   f"(per patch, each robot's most recent {run.estimator_param('max_samples_per_patch', 5000)}, "
                   f"as the estimator buffers them), "
                   + ("`fleet_irls.centralised_fleet_irls` with the same rounds"
                      if mode != "one_shot" else "the sum of each robot's local IRLS information (one-shot mode)")
                   + f" ({run.estimator_param('irls_rounds', 8)} rounds per update). Distance = max over patches "
                   "of ||theta_i - theta_c|| / ||theta_c||.", "",
                   "A model whose contributors are not the whole fleet is compared with the fit of the robots it "
                   "names, and listed in the last column: such a round is not the fleet's pooled fit, and the "
                   "rounds after it inherit its weights.", "",
                   "| update | round | t (s) | models | max distance | patches with validity mismatch | "
                   "patches with sample-count mismatch | models missing contributors |",
                   "|---|---|---|---|---|---|---|---|"]
        fleet = tuple(sorted(run.robots))
        partial_rounds = []
        for key in sorted({(r.update, r.irls_iteration) for r in rows}):
            grp = [r for r in rows if (r.update, r.irls_iteration) == key]
            dist = [r.distance for r in grp if math.isfinite(r.distance)]
            partial = [f"robot {r.robot}: {list(r.contributors)}" for r in grp
                       if r.contributors and r.contributors != fleet]
            if partial:
                partial_rounds.append((key, partial))
            report.append(f"| {key[0]} | {key[1]} | {grp[0].t:.2f} | {len(grp)} | "
                          f"{(max(dist) if dist else float('nan')):.2e} | "
                          f"{sorted({p for r in grp for p in r.validity_mismatch}) or '-'} | "
                          f"{sorted({p for r in grp for p in r.count_mismatch}) or '-'} | "
                          f"{'; '.join(partial) or '-'} |")
        worst = max(finite) if finite else float("nan")
        result["consensus"][label]["partial_rounds"] = [[list(k), p] for k, p in partial_rounds]
        report += ["", f"Largest distance over all models: {worst:.2e} "
                   + ("(agrees with the centralised fit)" if finite and worst < CONSENSUS_TOL else
                      "(**differs** from the centralised fit)" if finite else "") + "."
                   + (f" {len(partial_rounds)} (update, round) pairs had a model without the whole fleet's "
                      "contributions." if partial_rounds else ""), "",
                   "| robot | rounds completed | messages sent | messages received | bytes sent | bytes received | "
                   "retransmissions | mean round wall time (s) |", "|---|---|---|---|---|---|---|---|"]
        for robot, b in ra.bytes_summary(run).items():
            report.append(f"| {robot} | {b['rounds_completed']} | {b['messages_sent']} | {b['messages_received']} | "
                          f"{b['bytes_sent']} | {b['bytes_received']} | {b['retransmissions']} | "
                          f"{b['mean_round_wall_s']:.3f} |")
        report.append("")
    if items:
        fig_consensus(items, out / "fig9_consensus.png")
        report += ["![consensus](fig9_consensus.png)", ""]

    report += ["## Notes", "",
               "- Everything here is computed from the bags (plus `fleet.yaml` and `params/`); the live tables "
               "of the orchestrator are only compared against.",
               "- Fig. 6 predictions are what the controller compensated, i.e. the model evaluated at the "
               "feed-forward wheel speeds; the measured slip comes from the noisy sensors at the actual wheel "
               "speeds, so the two differ by the sensor noise and by the feedback part of the command.",
               f"- Analysis took {time.monotonic() - t_start:.0f} s."]
    (out / "report.md").write_text("\n".join(report) + "\n")
    (out / "analysis.json").write_text(json.dumps(result, indent=2, default=_json_default))
    log(args, f"analyze: wrote {out / 'report.md'} and figures in {out}")
    return 0


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
