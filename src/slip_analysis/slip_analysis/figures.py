"""The figures of the analysis (the seed's Fig. 4-8, the consensus figure, the position-aware map and
the instantaneous slip), each drawn from run data into a PNG (matplotlib, Agg; no ROS)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")           # before pyplot: figures are files, no display needed
import matplotlib.pyplot as plt  # noqa: E402

from slip_analysis import metrics as ra  # noqa: E402
from slip_analysis.run_data import RunData  # noqa: E402
from slip_analysis.seed_values import SEED_FIG5, SEED_NAMES  # noqa: E402
from slip_domain.friction_field import friction_image  # noqa: E402
from slip_domain.terrain import TerrainMap  # noqa: E402

DPI = 110                      # the PNGs' resolution (analyze --dpi sets it)
COLOURS = {"none": "tab:red", "exponential": "tab:orange", "irls": "tab:blue", "irls_position": "tab:green"}
EXTRA_COLOURS = ["tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]
OUT_LABELS = ("beta_l (m/s)", "beta_r (m/s)", "alpha (rad)")
OUT_NAMES = ("beta_l", "beta_r", "alpha")
CONSENSUS_TOL = 1e-6    # a global model within this relative distance equals the centralised fit


def labels_for(runs: list[RunData]) -> list[str]:
    names = [r.strategy for r in runs]
    return [n if names.count(n) == 1 else f"{n} ({r.run_dir.name})" for n, r in zip(names, runs)]


def colour_for(label: str, strategy: str, i: int) -> str:
    """The strategy's colour; runs sharing a strategy get distinct extra colours."""
    if label == strategy and strategy in COLOURS:
        return COLOURS[strategy]
    return EXTRA_COLOURS[i % len(EXTRA_COLOURS)]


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
    fr = terrain.friction if patches else friction_image(terrain)[2]    # a smooth field: its image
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


TURN = (4.4, 7.6)   # a fixed turn (wheel_l, wheel_r) (rad/s) for the slip-map figure (research/strategy_study.py)


def fig_position_map(run, path: Path, n: int = 91) -> bool:
    """The learned slip at a fixed turn as a map over x, y (the last final global model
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
    """The true instantaneous slip of one robot over a few seconds of the scored laps,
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
