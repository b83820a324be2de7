#!/usr/bin/env python3
"""The strategies over seeded random scenarios (maps, loops, fleets) in the pure closed loop.

    research/scenario_study.py OUT [--scenarios 30] [--study-seed 0] [--jobs N]
                                   [--strategies none exponential irls irls_position ...]
    research/scenario_study.py OUT --tables-only
    research/scenario_study.py OUT --only 2 5 --strategies irls irls+compbeta   # variants on a few
    research/scenario_study.py OUT --noise-seeds 3 --strategies irls irls:fits=5   # more data, or noise?

Scenario i of the study is ``slip_offline.scenarios.generate(i, study_seed)``: a patch map or a
smooth field, a random drivable loop inside it, 3-5 robots, 6 laps. Every strategy of a scenario
runs side by side in one vehicle batch (``learning_loop.simulate_side_by_side``: each equals its
own run), the scenarios in parallel over ``--jobs`` processes (default: the machine's cores).

Strategies (``name[:key=value,...]``):
  none            no compensation
  exponential     docs/model.md section 8, identified for the scenario: the loop protocol at the
                  scenario loop's speed and turning radii (from the exact steady state:
                  identify_exponential.exact_sweep), at every friction the robots meet
                  within 0.5 m of the loop (patch maps), or at 6 frictions spanning the field's
                  range there (fields; interpolated by the friction under the robot)
  irls            the per-patch estimator, told the patches (a 3 x 3 layout of the extent on a field);
                  options capacity (samples a robot keeps per patch), rounds (reweightings),
                  wheel_degree (of the wheel-speed polynomial), ridge (of the per-patch solve,
                  consensus.patch_ridge; 0: the plain solve) and tolerance (where an update's
                  rounds end, consensus.convergence_tolerance; 0: every round)
  irls_position   the position-aware map, told only the extent; options override
                  position_learning.DEFAULT_SPATIAL (nx, ny, degree, smoothing, ridge, ...) and
                  capacity (samples a robot keeps), rounds and tolerance
  (both)          fits: no fit after that many updates (learning_loop.FrozenLearner), the
                  model of the last one drives the rest of the run (fits=5: the fit at the
                  end of lap 3 drives laps 4-6)
  +compbeta       after a learned strategy: beta evaluated at the wheel speeds the compensated
                  command turns (controller.beta_at_commanded_speeds)
  +comp           after a learned strategy: all three slips evaluated there (with
                  controller.alpha_at_commanded_speeds as well)

Each scenario is cached as OUT/runs/<scenario>.json (per strategy, per robot, per lap: mean xy
and theta error) and skipped when cached, so the study resumes and a new strategy runs only
itself; OUT/scenarios/<scenario>.yaml is the scenario as a fleet config
(``./scripts/fleet.py --config OUT/scenarios/<scenario>.yaml --strategy irls``). At the end it
prints and writes OUT/tables.md and OUT/scenario_study.png: per strategy, the distribution over
the scenarios (median, 90th percentile, worst) of laps 4-6 xy and theta as a ratio to none and to
exponential, and of the regression: how much worse the worst later lap is than the best earlier
lap (lap k against the best of laps 2 to k - 1, for k = 3..6; laps 2 on have a learned model). A
scenario whose uncompensated robots lose the loop (``followable``) is left out and the next index
drawn in its place, so the tables hold ``--scenarios`` followable ones. With ``--noise-seeds K``
every scenario also runs with K - 1 other fleet seeds (start points and sensor noise; not one
left out by its own seed) and each metric is that of the K fleets together; a learner given with
and without ``fits`` gets a table of its later laps against the frozen one's. It measures and
prints; it asserts nothing.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")    # one process per core: no thread pools fighting over them

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from project_env import enter_environment  # noqa: E402  (research/project_env.py: a link to scripts/project_env.py)

if __name__ == "__main__":
    enter_environment(__file__)     # a fresh clone: ./scripts/setup.sh, then into scripts/env.sh

import numpy as np  # noqa: E402

DEFAULT_STRATEGIES = ("none", "exponential", "irls", "irls_position")
LATER_LAPS = (4, 5, 6)
LOST_LOOP = 1.0     # m: a lap's mean xy error above it, without compensation, means the loop is lost
MAX_EXTRA = 30      # scenarios drawn beyond --scenarios to replace those left out
FIELD_IDENTIFY_POINTS = 6
NEAR_LOOP = 0.5     # m either side of the loop: the frictions the robots meet
NOISE_SEED_STRIDE = 10000   # noise seed j of a scenario: its fleet seed + j x this (scenario seeds: 1-9999)
FLOAT_OPTIONS = {"smoothing", "ridge", "smoothing_per_sample", "tolerance", "guard"}
INT_OPTIONS = {"nx", "ny", "degree", "wheel_degree", "capacity", "rounds", "fits"}
TEXT_OPTIONS = {"modulated", "keep"}


# ------------------------------------------------------------------------------ strategies
OPTIONS = {"none": set(), "exponential": set(),
           "irls": {"capacity", "rounds", "wheel_degree", "ridge", "tolerance", "fits", "guard", "keep"},
           "irls_position": FLOAT_OPTIONS | INT_OPTIONS | TEXT_OPTIONS}


MODIFIERS = {"compbeta": "beta", "comp": "all"}    # +modifier: CompensatedInputPredictor's components


def parse_strategy(spec: str) -> tuple[str, dict[str, Any], str]:
    """(name, options, modifier) of ``name[:key=value,...][+compbeta|+comp]``; modifier "" for none."""
    base, plus, mod = spec.partition("+")
    if plus and mod not in MODIFIERS:
        raise ValueError(f"{spec}: the modifiers are {', '.join('+' + m for m in MODIFIERS)}")
    name, _, rest = base.partition(":")
    if name not in DEFAULT_STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; one of {', '.join(DEFAULT_STRATEGIES)}")
    if plus and name in ("none", "exponential"):
        raise ValueError(f"{spec}: +{mod} is for the learned strategies")
    options: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        if key not in OPTIONS[name]:
            raise ValueError(f"{spec}: {name} takes no option {key!r}")
        options[key] = float(value) if key in FLOAT_OPTIONS else int(value) if key in INT_OPTIONS else value
    return name, options, mod


def layout_of(terrain: Any) -> Any:
    from slip_domain.friction_field import patch_layout
    from slip_domain.terrain import TerrainMap

    return terrain if isinstance(terrain, TerrainMap) else patch_layout(terrain, 3, 3)


def identification_frictions(plan: Any) -> list[float]:
    """The frictions the exponential model is identified at (module docstring), for a scenario's plan."""
    from slip_domain.terrain import TerrainMap

    tr, terrain = plan.trajectory, plan.terrain
    ref = tr.sample(tr.ramp_time + np.arange(0.0, tr.lap_time, 0.02))
    # where the robots drive: the loop and a band of NEAR_LOOP either side of it
    off = np.linspace(-NEAR_LOOP, NEAR_LOOP, 5)
    xs = np.asarray(ref.x)[:, None] - np.sin(np.asarray(ref.theta))[:, None] * off
    ys = np.asarray(ref.y)[:, None] + np.cos(np.asarray(ref.theta))[:, None] * off
    mu = np.asarray(terrain.friction_at(xs, ys), dtype=float)
    if isinstance(terrain, TerrainMap):
        return sorted({round(float(m), 6) for m in np.unique(mu)})
    return [round(float(m), 4) for m in np.geomspace(mu.min(), mu.max(), FIELD_IDENTIFY_POINTS)]


def exponential_table(scenario: Any, plan: Any, cache: Path) -> dict[float, Any]:
    from slip_controller.exponential import load_constants, save_constants
    from slip_offline.identify_exponential import identify, loop_operating_point

    if not cache.exists():
        speed, radii = loop_operating_point(plan.trajectory)
        table, _ = identify(identification_frictions(plan), exact=True, speed=speed, radii=radii)
        save_constants(cache, table, {"identification": {"protocol": "loop", "speed": speed, "radii": list(radii)}},
                       header=f"loop protocol (identify_exponential) for {scenario.name}")
    return load_constants(cache)


def build(spec: str, scenario: Any, plan: Any, out: Path) -> Any:
    """What simulate_side_by_side takes for one strategy: predictors or a learner."""
    from slip_controller.predictors import ExponentialPredictor, NoCompensation

    name, options, _ = parse_strategy(spec)
    options.pop("keep", None)       # each robot's rule, not the learner's: guards_for
    if "guard" in options:
        from slip_offline.learning_loop import GuardedLearner

        guard = options.pop("guard")
        inner = ",".join(f"{k}={v}" for k, v in options.items())
        return GuardedLearner(build(name + (f":{inner}" if inner else ""), scenario, plan, out), guard)
    if "fits" in options:
        from slip_offline.learning_loop import FrozenLearner

        fits = options.pop("fits")
        return FrozenLearner(_learner(name, options, scenario, plan), fits)
    n = scenario.robots
    if name == "none":
        return [NoCompensation() for _ in range(n)]
    if name == "exponential":
        table = exponential_table(scenario, plan, out / "exponential" / f"{scenario.name}.yaml")
        return [ExponentialPredictor(plan.terrain, table) for _ in range(n)]
    return _learner(name, options, scenario, plan)


def _learner(name: str, options: dict[str, Any], scenario: Any, plan: Any) -> Any:
    """The learner of ``irls`` or ``irls_position`` with parsed ``options`` (consumed)."""
    from slip_offline.learning_loop import PatchFleetLearner
    from slip_offline.position_learning import PositionFleetLearner, default_features

    n = scenario.robots
    if name == "irls":
        from slip_estimator.features import FeatureMap

        kw: dict[str, Any] = {"max_samples_per_patch": options.pop("capacity")} if "capacity" in options else {}
        if "wheel_degree" in options:
            kw["feature_map"] = FeatureMap.full(options.pop("wheel_degree"), (0.0, 11.0))
        return PatchFleetLearner(layout_of(plan.terrain), n, **kw, **options)
    learner_kw = {k: options.pop(k) for k in ("capacity", "rounds", "tolerance") if k in options}
    return PositionFleetLearner(scenario.extent, n, features=default_features(scenario.extent, **options),
                                measure_bytes=False, **learner_kw)


def wraps_for(specs: list[str]) -> dict[str, Any]:
    """The +compbeta and +comp strategies' wraps: beta (the controller's
    beta_at_commanded_speeds), or all three slips, evaluated at the wheel speeds the compensated
    command turns."""
    from slip_controller.compensated_inputs import CompensatedInputPredictor
    from slip_sim.vehicle import VehicleParams

    r = VehicleParams().sprocket_radius
    wraps = {}
    for s in specs:
        mod = parse_strategy(s)[2]
        if mod:
            wraps[s] = (lambda p, components=MODIFIERS[mod]: CompensatedInputPredictor(p, r, 2, components=components))
    return wraps


def guards_for(specs: list[str]) -> dict[str, Any]:
    """The ``keep=T`` strategies' robot rule: the controller's keep_better_model with
    model_guard_tolerance T, or none with ``keep=off``; the others have the plan's (the default)."""
    from slip_offline.learning_loop import guard_tolerance

    return {s: guard_tolerance(keep) for s in specs if (keep := parse_strategy(s)[1].get("keep")) is not None}


def run_scenario(job: tuple[Path, int, int, list[str], int]) -> dict[str, Any]:
    """Run the strategies of one scenario not cached yet, for each of its noise seeds; returns
    its cached record (the scenario's own seed under "strategies", seed j >= 1 under
    "noise_seeds"/str(j))."""
    from slip_offline.closed_loop import per_lap_mean_errors
    from slip_offline.learning_loop import plan_from_config, simulate_side_by_side
    from slip_offline.scenarios import generate

    out, index, study_seed, strategies, noise_seeds = job
    scenario = generate(index, study_seed)
    path = out / "runs" / f"{scenario.name}.json"
    record = json.loads(path.read_text()) if path.exists() else {
        "scenario": scenario.name, "describe": scenario.describe(), "kind": scenario.kind,
        "robots": scenario.robots, "lap_time": scenario.lap_time, "strategies": {}}
    (out / "scenarios" / f"{scenario.name}.yaml").write_text(scenario.to_yaml())
    ran = 0.0
    for j in range(noise_seeds):
        if j and "none" in record["strategies"] and not followable(record):
            break                 # left out of the study: no other fleet seed of it is needed
        runs_j = record["strategies"] if j == 0 else record.setdefault("noise_seeds", {}).setdefault(str(j), {})
        todo = [s for s in strategies if s not in runs_j]
        if not todo:
            continue
        cfg = scenario.config()
        cfg["seed"] = scenario.seed + NOISE_SEED_STRIDE * j      # another draw of start points and noise
        plan = plan_from_config(cfg)
        t0, c0 = time.perf_counter(), time.process_time()
        built = {s: build(s, scenario, plan, out) for s in todo}
        t_identify = time.perf_counter() - t0
        runs = simulate_side_by_side(plan, built, wraps=wraps_for(todo), guards=guards_for(todo),
                                     snapshot=(lambda lr: lr.scoring_function()) if j == 0 else None)
        for s, run in runs.items():
            laps = np.array([per_lap_mean_errors(r) for r in run.results])     # (robots, laps, 2)
            runs_j[s] = {"xy": laps[:, :, 0].tolist(), "theta": laps[:, :, 1].tolist(),
                         "updates": len(run.updates)}
            if j == 0:
                runs_j[s]["model_rms"] = model_errors(run)
        record.setdefault("timing", []).append({"strategies": todo, "noise_seed": j,
                                                "wall_s": round(time.perf_counter() - t0, 1),
                                                "cpu_s": round(time.process_time() - c0, 1),
                                                "identify_s": round(t_identify, 1)})
        ran += time.perf_counter() - t0
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(record))
        tmp.replace(path)
    return dict(record, ran_s=ran)      # ran_s: this call's wall time (not cached)


def pooled(record: dict[str, Any], strategies: list[str], noise_seeds: int) -> dict[str, Any] | None:
    """The record with each strategy's robots of noise seeds 0..noise_seeds-1 side by side (as one
    larger fleet: the metrics then average over the seeds), or None if a seed is missing."""
    if noise_seeds == 1:
        return record if all(s in record["strategies"] for s in strategies) else None
    seeds = [record["strategies"], *(record.get("noise_seeds", {}).get(str(j), {}) for j in range(1, noise_seeds))]
    if not all(s in runs for runs in seeds for s in strategies):
        return None
    merged = {s: {k: [row for runs in seeds for row in runs[s][k]] for k in ("xy", "theta")} for s in strategies}
    for s in strategies:
        merged[s]["model_rms"] = record["strategies"][s].get("model_rms", [])
    return dict(record, strategies=merged)


def model_errors(run: Any) -> list[list[float]]:
    """Per update of a learned strategy: [step, rms of beta_l, beta_r, alpha against the true slip
    at the measured wheel speeds, the same at the feedforward wheel speeds, the same at the
    commanded wheel speeds], the model of that update evaluated on every robot's last lap
    (measured position; the true slip is that of the state the robot was in). The first three say
    how well the model fits where it learned, the next three how well it serves where the
    controller asks it by default (seed eq. 19, at w_ff), the last three where the wheels were
    told to turn."""
    if not run.updates:
        return []
    last = [(r.lap == r.lap.max()) for r in run.results]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(r, name)[w] for r, w in zip(run.results, last)])

    x, y = cat("meas_x"), cat("meas_y")
    truth = np.stack([cat("true_beta_l"), cat("true_beta_r"), cat("true_alpha")])
    points = [(cat(f"{kind}_wheel_l"), cat(f"{kind}_wheel_r")) for kind in ("meas", "ff", "cmd")]
    out = []
    for u in run.updates:
        f = u.learner_state
        row = [int(u.step)]
        for wheels in points:
            row += [float(v) for v in np.sqrt(np.mean((f(*wheels, x, y) - truth) ** 2, axis=1))]
        out.append(row)
    return out


# ------------------------------------------------------------------------------ metrics
def lap_means(record: dict[str, Any], strategy: str, what: str) -> np.ndarray:
    """Per lap, the fleet's mean (over robots) of the per-lap mean error."""
    return np.nanmean(np.array(record["strategies"][strategy][what]), axis=0)


def later(record: dict[str, Any], strategy: str, what: str) -> float:
    laps = lap_means(record, strategy, what)
    return float(np.mean(laps[[k - 1 for k in LATER_LAPS]]))


def followable(record: dict[str, Any]) -> bool:
    """Whether the uncompensated fleet follows the scenario's loop: no lap's mean xy error above
    LOST_LOOP. A loop whose robots spin off it without compensation has no baseline to compare
    with; the kinematic checks of the generator do not see the friction's jumps that cause it."""
    return bool(np.nanmax(lap_means(record, "none", "xy")) <= LOST_LOOP)


def regression(laps: np.ndarray) -> float:
    """How much worse (fraction) the worst lap k >= 3 is than the best of laps 2..k-1; 0 if none."""
    worst = 0.0
    for k in range(3, laps.size + 1):
        best = float(np.min(laps[1:k - 1]))
        worst = max(worst, float(laps[k - 1]) / best - 1.0)
    return worst


def summary(records: list[dict[str, Any]], strategies: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """Per strategy, per metric: the value in each scenario (scenarios in the order given)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for s in strategies:
        m: dict[str, list[float]] = {k: [] for k in ("xy", "theta", "xy/none", "xy/exp", "theta/none",
                                                       "theta/exp", "regression xy", "regression theta")}
        for rec in records:
            xy, th = later(rec, s, "xy"), later(rec, s, "theta")
            m["xy"].append(xy)
            m["theta"].append(th)
            m["xy/none"].append(xy / later(rec, "none", "xy"))
            m["theta/none"].append(th / later(rec, "none", "theta"))
            has_exp = "exponential" in rec["strategies"]
            m["xy/exp"].append(xy / later(rec, "exponential", "xy") if has_exp else np.nan)
            m["theta/exp"].append(th / later(rec, "exponential", "theta") if has_exp else np.nan)
            m["regression xy"].append(regression(lap_means(rec, s, "xy")))
            m["regression theta"].append(regression(lap_means(rec, s, "theta")))
        out[s] = {k: np.array(v) for k, v in m.items()}
    return out


def tables(records: list[dict[str, Any]], strategies: list[str]) -> str:
    stats = summary(records, strategies)
    n = len(records)
    kinds = {k: sum(r["kind"] == k for r in records) for k in ("patches", "gaussian_bumps")}
    lines = [f"{n} scenarios ({kinds['patches']} patch maps, {kinds['gaussian_bumps']} smooth fields); "
             f"laps {LATER_LAPS[0]}-{LATER_LAPS[-1]}, mean over robots and laps; median / 90th percentile / worst "
             "over the scenarios", "",
             "| strategy | xy / none | xy / exponential | theta / none | theta / exponential | regression xy | "
             "regression theta |", "|---|---|---|---|---|---|---|"]

    def dist(v: np.ndarray, pct: bool = False) -> str:
        if np.all(np.isnan(v)):
            return "-"
        q = (np.nanmedian(v), np.nanpercentile(v, 90), np.nanmax(v))
        return " / ".join(f"{100 * x:.1f} %" if pct else f"{x:.3f}" for x in q)

    for s in strategies:
        m = stats[s]
        lines.append(f"| {s} | {dist(m['xy/none'])} | {dist(m['xy/exp'])} | {dist(m['theta/none'])} | "
                     f"{dist(m['theta/exp'])} | {dist(m['regression xy'], True)} | "
                     f"{dist(m['regression theta'], True)} |")
    lines += ["", "Targets: share of the scenarios where laps 4-6 xy <= 0.3x none and <= 0.7x exponential; "
              "below both in every scenario; regression xy <= 5 %", "",
              "| strategy | xy <= 0.3x none and <= 0.7x exp. | below none and exp. | regression xy <= 5 % | "
              "regression theta <= 5 % |", "|---|---|---|---|---|"]
    for s in (s for s in strategies if s not in ("none", "exponential")):
        m = stats[s]
        good = np.mean((m["xy/none"] <= 0.3) & (m["xy/exp"] <= 0.7))
        below = int(np.sum((m["xy/none"] < 1.0) & (m["xy/exp"] < 1.0)))
        reg_xy, reg_th = (100 * np.mean(m[k] <= 0.05) for k in ("regression xy", "regression theta"))
        lines.append(f"| {s} | {100 * good:.0f} % | {below} of {n} | {reg_xy:.0f} % | {reg_th:.0f} % |")
    worst = {s: records[int(np.nanargmax(stats[s]["regression xy"]))]["scenario"] for s in strategies}
    lines += ["", "Largest regression xy: " + ", ".join(f"{s} {worst[s]}" for s in strategies)]
    pairs = [(learning, s) for s in strategies if (learning := unfrozen(s, strategies)) is not None]
    if pairs:
        lines += ["", "Does more data make it worse? Laps 4-6 xy of a learner over the same learner frozen "
                  "(no fit after the fits-th update); and the frozen one's laps 5 and 6 (one model when its last "
                  "fit is before lap 5: fits <= 7 with the default schedule): |lap 6 / lap 5 - 1|", "",
                  "| learner | frozen | learning / frozen: median / 10th / 90th percentile / worst | "
                  "worse than frozen by > 5 % | frozen lap 6 against lap 5: median / 90th percentile / worst | "
                  "frozen regression xy <= 5 % |", "|---|---|---|---|---|---|"]
        for learning, frozen in pairs:
            ratio = np.array([later(r, learning, "xy") / later(r, frozen, "xy") for r in records])
            last_two = np.array([abs(float(laps[-1] / laps[-2]) - 1.0)
                                 for laps in (lap_means(r, frozen, "xy") for r in records)])
            q = (np.median(ratio), np.percentile(ratio, 10), np.percentile(ratio, 90), np.max(ratio))
            lines.append(f"| {learning} | {frozen} | {' / '.join(f'{x:.3f}' for x in q)} | "
                         f"{100 * np.mean(ratio > 1.05):.0f} % | {dist(last_two, True)} | "
                         f"{100 * np.mean(stats[frozen]['regression xy'] <= 0.05):.0f} % |")
    return "\n".join(lines) + "\n"


def unfrozen(spec: str, strategies: list[str]) -> str | None:
    """The strategy of ``strategies`` that is ``spec`` without its fits option (the learning twin
    of a frozen learner), else None; compared parsed, so smoothing=30 and smoothing=30.0 match."""
    name, options, mod = parse_strategy(spec)
    if options.pop("fits", None) is None:
        return None
    return next((s for s in strategies if parse_strategy(s) == (name, options, mod)), None)


def model_error_tables(records: list[dict[str, Any]], strategies: list[str]) -> str:
    lines = []
    for rec in records:
        for s in strategies:
            rows = rec["strategies"][s].get("model_rms")
            if not rows:
                continue
            points = ("measured", "feedforward", "commanded")[:(len(rows[0]) - 1) // 3]   # older caches: two
            lines += [f"{rec['scenario']} {s}: rms against the true slip on the last lap (rad, m/s)", "",
                      "| update step | " + " | ".join(f"{p}: beta_l | beta_r | alpha" for p in points) + " |",
                      "|---|" + "---|---|---|" * len(points)]
            lines += ["| " + " | ".join([str(int(r[0]))] + [f"{v:.4f}" for v in r[1:]]) + " |" for r in rows]
            lines.append("")
    return "\n".join(lines)


def figure(path: Path, records: list[dict[str, Any]], strategies: list[str]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = summary(records, strategies)
    learned = [s for s in strategies if s not in ("none", "exponential")]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.5))
    panels = (("xy/none", "laps 4-6 xy / none", 0.3), ("xy/exp", "laps 4-6 xy / exponential", 0.7),
              ("regression xy", "regression xy (worst later lap / best earlier lap - 1)", 0.05))
    rng = np.random.default_rng(0)
    for ax, (key, title, target) in zip(axes, panels):
        shown = [s for s in (learned if key != "xy/none" else [s for s in strategies if s != "none"])
                 if not np.all(np.isnan(stats[s][key]))]
        for j, s in enumerate(shown):
            v = stats[s][key]
            ax.scatter(j + rng.uniform(-0.15, 0.15, v.size), v, s=14, alpha=0.7)
            ax.hlines([np.nanmedian(v)], j - 0.3, j + 0.3, color="k")
        ax.axhline(target, color="tab:red", ls="--", lw=1, label=f"target {target:g}")
        ax.set_xticks(range(len(shown)), shown, rotation=15)
        ax.set_title(title, fontsize=10)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{len(records)} random scenarios, pure closed loop (bar: median)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--scenarios", type=int, default=30, help="how many (scenarios 0..N-1 of the study)")
    ap.add_argument("--only", type=int, nargs="+", metavar="INDEX",
                    help="run and tabulate only these scenarios (e.g. to try a variant on a few)")
    ap.add_argument("--study-seed", type=int, default=0, help="which study's scenarios")
    ap.add_argument("--strategies", nargs="+", default=list(DEFAULT_STRATEGIES),
                    help="name[:key=value,...] (module docstring); none is always run")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes (default: the cores)")
    ap.add_argument("--noise-seeds", type=int, default=1, metavar="K",
                    help="run every scenario with K fleet seeds (its own, then + 10000 j: other start points "
                         "and sensor noise, the same map, loop and robots) and average the metrics over them: "
                         "lap-to-lap differences from one draw of the noise shrink, a learner that gets worse "
                         "with more data stays")
    ap.add_argument("--tables-only", action="store_true", help="tables and figure from the cached runs only")
    ap.add_argument("--model-errors", action="store_true",
                    help="also print, per scenario and learned strategy, each update's model error against the "
                         "true slip at the measured and at the feedforward wheel speeds (model_errors)")
    args = ap.parse_args(argv)
    strategies = list(dict.fromkeys(["none", *args.strategies]))
    try:
        for s in strategies:
            parse_strategy(s)
    except ValueError as exc:
        ap.error(str(exc))
    if args.noise_seeds < 1:
        ap.error(f"--noise-seeds must be >= 1, got {args.noise_seeds}")
    for sub in ("runs", "scenarios", "exponential"):
        (args.out / sub).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    records: list[dict[str, Any]] = []
    if args.tables_only:
        from slip_offline.scenarios import generate
        for i in sorted(set(args.only)) if args.only else range(args.scenarios + MAX_EXTRA):
            path = args.out / "runs" / f"{generate(i, args.study_seed).name}.json"
            if path.exists():
                records.append(json.loads(path.read_text()))
    else:
        import multiprocessing as mp

        # scenarios 0, 1, ... until `--scenarios` of them are followable (or --only's)
        wanted = len(set(args.only)) if args.only else args.scenarios
        pending = sorted(set(args.only)) if args.only else list(range(args.scenarios))
        following, nxt = 0, (max(pending) + 1 if pending else 0)
        with mp.get_context("spawn").Pool(max(1, args.jobs)) as pool:
            while pending:
                jobs = [(args.out, i, args.study_seed, strategies, args.noise_seeds) for i in pending]
                pending = []
                for rec in pool.imap_unordered(run_scenario, jobs):
                    records.append(rec)
                    following += followable(rec)
                    print(f"[{len(records)}] {rec['describe']}: {rec['ran_s']:.0f} s "
                          f"({time.perf_counter() - t0:.0f} s since start)"
                          + ("" if followable(rec) else "; the uncompensated robots lose the loop: left out"),
                          flush=True)
                if not args.only and following < wanted and nxt < args.scenarios + MAX_EXTRA:
                    pending = list(range(nxt, min(nxt + wanted - following, args.scenarios + MAX_EXTRA)))
                    nxt = pending[-1] + 1
    # left out by the scenario's own fleet seed, as when it ran (its other seeds are not run)
    lost = sorted(r["scenario"] for r in records if "none" in r["strategies"] and not followable(r))
    records = [p for p in (pooled(r, strategies, args.noise_seeds) for r in records
                           if r["scenario"] not in lost) if p is not None]
    if args.tables_only and not args.only:
        records = sorted(records, key=lambda r: r["scenario"])[:args.scenarios]
    if not records:
        print("no scenario has every strategy yet", file=sys.stderr)
        return 1
    records.sort(key=lambda r: r["scenario"])
    text = tables(records, strategies)
    if lost:
        text += (f"\nLeft out, the uncompensated robots losing the loop (a lap's mean xy error above "
                 f"{LOST_LOOP:g} m): {', '.join(lost)}\n")
    print(text)
    if args.model_errors:
        print(model_error_tables(records, strategies))
    (args.out / "tables.md").write_text(text)
    figure(args.out / "scenario_study.png", records, strategies)
    print(f"wrote {args.out / 'tables.md'} and {args.out / 'scenario_study.png'} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
