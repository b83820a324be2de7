"""Every key of the fleet configuration, from the nodes' own parameter declarations (pure: no rclpy).

A key of fleet.yaml is either
- a node parameter's `config` key (slip_common.params.Param.config), e.g. `controller.k_p` is the
  controller's `k_p`; `control_period` is declared by the world, the simulators and the
  controllers, and one key sets them all; or
- a fleet key below (FLEET_KEYS), which the fleet plan turns into node parameters (the seed, the
  laps, the loop's via points, the terrain, the update times in laps).

`validate()` refuses an unknown key (naming the closest valid one) or a value of the wrong type or
range, in one line, before any process starts. The shipped `config/fleet.yaml` and
`docs/parameters.md` are generated from the same declarations:

    python -m slip_bringup.config_schema --write      # after changing a declaration
    python -m slip_bringup.config_schema --check      # what the test suite checks
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import yaml

from slip_common.params import (
    COMMON,
    DERIVED,
    GROUPS,
    SEED,
    TESTING,
    Param,
    ParameterValidationError,
    closest,
    coerce,
    finite_array,
    positive,
)
from slip_consensus.params import CONSENSUS_PARAMS
from slip_controller.params import CONTROLLER_PARAMS
from slip_controller.trajectory import SEED_VIA_POINTS
from slip_domain.terrain import SEED_FRICTION, TerrainMap
from slip_estimator.params import ESTIMATOR_PARAMS
from slip_recording.recorder_params import RECORDER_PARAMS
from slip_sim.params import SIMULATOR_PARAMS, WORLD_PARAMS
from slip_view.params import VIEWER_PARAMS

# every node kind the fleet starts, and the parameters it declares
NODE_PARAMS: dict[str, tuple[Param, ...]] = {
    "world": WORLD_PARAMS, "recorder": RECORDER_PARAMS, "simulator": SIMULATOR_PARAMS,
    "controller": CONTROLLER_PARAMS, "estimator": ESTIMATOR_PARAMS, "consensus": CONSENSUS_PARAMS,
    "viewer": VIEWER_PARAMS,
}
# parameters the fleet sets that no declaration lists: rclpy's own
ROS_BUILTIN_PARAMS = ("use_sim_time",)


def _via_points(v: Any) -> str | None:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return "must be a list of [x, y] pairs (m)"
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 3 or not np.all(np.isfinite(arr)):
        return "must be a list of at least 3 finite [x, y] pairs (m)"
    return None


def _start_gap(v: Any) -> str | None:
    if v == "auto":
        return None
    ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    return None if ok and 0 < v[0] <= v[1] else "must be auto or [min, max] with 0 < min <= max (s)"


def _friction(v: Any) -> str | None:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return "must be a matrix (list of equal rows) of friction coefficients"
    if arr.ndim != 2 or arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        return "must be a matrix (list of equal rows) of positive friction coefficients"
    return None


def _optional_positive(v: Any) -> str | None:
    if v is None:
        return None
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0
    return None if ok else "must be null or a number > 0"


def _terrain_kind(v: Any) -> str | None:
    from slip_domain.friction_field import TERRAIN_KINDS
    return None if v in TERRAIN_KINDS else f"must be one of {', '.join(TERRAIN_KINDS)}"


def _optional_array(n: int):
    def check(v: Any) -> str | None:
        return None if v is None else finite_array(n)(v)
    return check


def _optional_rows(n: int):
    def check(v: Any) -> str | None:
        if v is None:
            return None
        try:
            arr = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return f"must be null or a list of rows of {n} numbers"
        ok = arr.ndim == 2 and arr.shape[1] == n and np.all(np.isfinite(arr))
        return None if ok else f"must be null or a list of rows of {n} finite numbers"
    return check


def _integer(v: Any) -> str | None:
    return None if isinstance(v, int) and not isinstance(v, bool) else "must be an integer"


_TERRAIN = TerrainMap.seed_default()

# keys the fleet plan turns into node parameters (name = the dotted key; typed by their check)
FLEET_KEYS: tuple[Param, ...] = (
    Param("seed", 13, "Seed of the run: sensor noise, start points, fault injection", _integer, "seed", group=COMMON),
    Param("laps", 5.0, "Laps to drive (-)", positive, "laps", group=COMMON),
    Param("trajectory.via_points", [[float(x), float(y)] for x, y in SEED_VIA_POINTS],
          "Via points of the closed loop, [x, y] each, first not repeated (m)", _via_points,
          "trajectory.via_points", group=COMMON),
    Param("trajectory.start_gap", "auto", "Seeded gaps between the robots' start points on the loop: [min, max] "
          "(s), or auto = the seed's [5, 10] while the robots fit the lap, else scaled to fit", _start_gap,
          "trajectory.start_gap"),
    Param("terrain.kind", "patches", "patches (the seed's map: origin, patch_size, friction), gaussian_bumps "
          "(extent, base, bumps) or bilinear_grid (origin, spacing, friction per node): slip_domain.friction_field",
          _terrain_kind, "terrain.kind", group=COMMON),
    Param("terrain.origin", [float(_TERRAIN.x_min), float(_TERRAIN.y_min)],
          "South-west corner (x_min, y_min) of the patch grid (or of the bilinear grid's nodes) in the map "
          "frame (m)", finite_array(2), "terrain.origin", group=COMMON),
    Param("terrain.patch_size", float(_TERRAIN.patch_size), "Side of a square patch (m)", positive,
          "terrain.patch_size", group=COMMON),
    Param("terrain.friction", [list(row) for row in SEED_FRICTION],
          "Friction coefficient per patch (or per bilinear_grid node), row 0 = southmost band, column 0 = "
          "westmost (seed Table II) (-)", _friction, "terrain.friction", group=COMMON),
    Param("terrain.extent", None, "gaussian_bumps: [x_min, y_min, x_max, y_max], what the robots are told (m)",
          _optional_array(4), "terrain.extent"),
    Param("terrain.base", None, "gaussian_bumps: friction away from the bumps (-)", _optional_positive,
          "terrain.base"),
    Param("terrain.bumps", None, "gaussian_bumps: [x (m), y (m), sigma (m), amplitude (-)] per bump",
          _optional_rows(4), "terrain.bumps"),
    Param("terrain.spacing", None, "bilinear_grid: node spacing (m)", _optional_positive, "terrain.spacing"),
    Param("estimator.first_update_laps", 1.0, "First fit at the end of this lap (seed: 1) (laps)", positive,
          "estimator.first_update_laps", group=COMMON),
    Param("estimator.update_laps", 0.5, "Then a fit every this many laps (seed: 0.5) (laps)", positive,
          "estimator.update_laps", group=COMMON),
    Param("world.step_timeout", None, "Wall seconds a silent node may take before the world goes on without "
          "it; null = estimator.update_timeout + 15 (s)", _optional_positive, "world.step_timeout"),
)
_UNTYPED = {p.name for p in FLEET_KEYS}     # typed by their own check (nested lists, null, 'auto')

# the order of fleet.yaml: top-level keys first, then one section per concern
SECTIONS = ("", "world", "trajectory", "terrain", "vehicle", "noise", "controller", "estimator", "consensus",
            "recorder")
HEADER = """\
# The seed's experiment (report sections IV-V): five MAXXII robots, the 17-point loop of 50 s,
# the Table II friction map, Table I sensor noise, IRLS compensation, 5 laps.
# Every key can be overridden on the command line of scripts/fleet.py: --set estimator.irls_rounds=4.
# GENERATED from the nodes' parameter declarations by `python -m slip_bringup.config_schema --write`:
# to change a default, change its declaration (docs/parameters.md lists where each one lives).
"""


TOP_LEVEL = ("robots", "seed", "laps", "strategy", "control_period", "physics_dt", "realtime", "key_file",
             "insecure")


def schema() -> dict[str, Param]:
    """Every valid dotted key and its declaration (for a key several nodes share, the first)."""
    keys: dict[str, Param] = {key: None for key in TOP_LEVEL}    # type: ignore[misc]  (their order)
    for specs in NODE_PARAMS.values():
        for p in specs:
            if p.config not in (None, DERIVED) and keys.get(p.config) is None:
                keys[p.config] = p
    for p in FLEET_KEYS:
        keys[p.name] = p
    missing = [key for key, spec in keys.items() if spec is None]
    assert not missing, f"TOP_LEVEL names keys nothing declares: {missing}"
    return keys


def declared_by(key: str) -> list[tuple[str, str]]:
    """(node kind, parameter name) of every node parameter a key sets."""
    return [(kind, p.name) for kind, specs in NODE_PARAMS.items() for p in specs if p.config == key]


def _flatten(data: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _flatten(value, dotted + ".")
        else:
            yield dotted, value


def _error(key: str, message: str) -> ParameterValidationError:
    return ParameterValidationError(f"fleet config: {key} {message}")


# keys that were renamed: refused with the new name, since silently ignoring them would change a run
RENAMED = {
    "controller.compensated_inputs": "controller.beta_at_commanded_speeds (true = the old 'beta')",
    "consensus.key_file": "key_file (it keys the models and the estimates too)",
}
# keys that are gone: refused with why, for the same reason
REMOVED = {
    "consensus.weights": "the ring carries one sum and the model solved from it, so every robot holds the "
                         "exact pooled model; the seed's iterated averaging over the collected estimates "
                         "(maximum-degree, Metropolis weights) is in slip_consensus.consensus for study",
    "consensus.consensus_tolerance": "the tolerance of the iterated averaging, which the ring no longer runs "
                                     "(see consensus.weights)",
}


def check_value(key: str, value: Any, keys: dict[str, Param] | None = None) -> Any:
    """The value of one dotted key in its type, or a one-line ParameterValidationError."""
    keys = keys or schema()
    if key in RENAMED:
        raise _error(f"'{key}'", f"was renamed: use {RENAMED[key]}")
    if key in REMOVED:
        raise _error(f"'{key}'", f"was removed: {REMOVED[key]}")
    if key not in keys:
        near = closest(key, keys)
        hint = f" (did you mean '{near}'?)" if near else " (python -m slip_bringup.config_schema lists the keys)"
        raise _error(f"'{key}'", "is not a key" + hint)
    spec = keys[key]
    if key in _UNTYPED:
        reason = spec.check(value) if spec.check else None
        if reason:
            raise _error(key, f"= {value!r} {reason}")
        return value
    try:
        return coerce(spec, value)
    except ParameterValidationError as exc:
        raise _error(key, str(exc)) from None


def validate(data: dict[str, Any]) -> dict[str, Any]:
    """A complete nested config: every key checked, the missing ones at their declared defaults.

    Raises ParameterValidationError (a ValueError) with one line naming the first bad key.
    """
    if not isinstance(data, dict):
        raise ParameterValidationError("fleet config: must be a mapping of keys to values")
    keys = schema()
    flat = {key: spec.default for key, spec in keys.items()}
    for key, value in _flatten(data):
        flat[key] = check_value(key, value, keys)
    if flat["physics_dt"] > flat["control_period"] + 1e-12:
        raise ParameterValidationError(f"fleet config: physics_dt = {flat['physics_dt']} must be <= "
                                       f"control_period = {flat['control_period']}")
    return nest(flat)


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """{"a.b": 1} -> {"a": {"b": 1}}, in the order of SECTIONS."""
    out: dict[str, Any] = {}
    for section in SECTIONS:
        for key, value in flat.items():
            head, _, leaf = key.rpartition(".")
            if head == section:
                node = out
                for part in filter(None, head.split(".")):
                    node = node.setdefault(part, {})
                node[leaf] = value
    return out


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    node = data
    *parents, leaf = key.split(".")
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


# ---- generated files ------------------------------------------------------------------------------

def _flow(value: Any, width: int = 10_000) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=width).strip()
    return text.removesuffix("...").strip()


def _flow_wrapped(value: Any, start: int, width: int = 100) -> str:
    """A flow list of lists broken between its items, continuation lines under its first item."""
    if not (isinstance(value, list) and value and all(isinstance(v, list) for v in value)):
        return _flow(value)
    items = [_flow(v) for v in value]
    lines, line = [], "[" + items[0]
    for item in items[1:]:
        used = len(line) + (0 if lines else start)      # continuation lines hold their indent
        if used + 2 + len(item) + 1 > width:
            lines.append(line + ",")
            line = " " * (start + 1) + item
        else:
            line += ", " + item
    lines.append(line + "]")
    return "\n".join(lines)


def _comment(text: str, indent: str, width: int = 100) -> list[str]:
    words, lines, line = text.split(), [], ""
    for word in words:
        if line and len(indent) + 2 + len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    lines.append(line)
    return [f"{indent}# {ln}" for ln in lines]


def render_yaml() -> str:
    """The shipped fleet.yaml: every key at its declared default, its description as a comment."""
    keys = schema()
    out = [HEADER.rstrip()]
    for section in SECTIONS:
        members = [k for k in keys if k.rpartition(".")[0] == section]
        if not members:
            continue
        indent = "  " if section else ""
        out.append("")
        if section:
            out.append(f"{section}:")
        for key in members:
            spec = keys[key]
            label = f"[{spec.group}] " if spec.group in (SEED, TESTING) else ""
            out.extend(_comment(label + spec.description, indent))
            value = _flow_wrapped(spec.default, len(indent) + len(key.rpartition('.')[2]) + 2)
            out.append(f"{indent}{key.rpartition('.')[2]}: {value}")
    return "\n".join(out) + "\n"


def render_docs() -> str:
    """docs/parameters.md: every fleet key, and every node parameter with where it comes from."""
    keys = schema()
    lines = ["# Parameters", "",
             "Generated by `python -m slip_bringup.config_schema --write` from the declarations; do not edit.",
             "", "## Fleet configuration (`src/slip_bringup/config/fleet.yaml`, `scripts/fleet.py --set KEY=VALUE`)",
             "", "The keys by who changes them: the common ones first; tuning; the switches that reproduce",
             "the seed report's own methods (the `seed_paper` preset sets them); fault injection for tests.",
             "`fleet.yaml` marks the last two groups in its comments."]
    for group in GROUPS:
        members = [key for key, spec in keys.items() if spec.group == group]
        if not members:
            continue
        lines += ["", f"### {group.capitalize()}", "", "| key | default | sets | description |", "|---|---|---|---|"]
        for key in members:
            spec = keys[key]
            sets = ", ".join(f"{kind}.{name}" for kind, name in declared_by(key)) or "the fleet plan"
            lines.append(f"| `{key}` | `{_flow(spec.default)}` | {sets} | {spec.description} |")
    for kind, specs in NODE_PARAMS.items():
        lines += ["", f"## Node `{kind}`", "", "| parameter | default | from the fleet | description |",
                  "|---|---|---|---|"]
        for p in specs:
            source = {None: "node default", DERIVED: "derived by the plan"}.get(p.config, f"`{p.config}`")
            default = _flow(p.default)
            if len(default) > 40:
                default = default[:37] + "..."
            lines.append(f"| `{p.name}` | `{default}` | {source} | {p.description} |")
    return "\n".join(lines) + "\n"


def _targets() -> dict[Path, str]:
    root = Path(__file__).resolve().parents[3]
    return {Path(__file__).resolve().parents[1] / "config" / "fleet.yaml": render_yaml(),
            root / "docs" / "parameters.md": render_docs()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slip_bringup.config_schema",
                                 description="List, check or regenerate the fleet configuration keys.")
    ap.add_argument("--write", action="store_true", help="regenerate config/fleet.yaml and docs/parameters.md")
    ap.add_argument("--check", action="store_true", help="exit 1 when either file is not what --write writes")
    args = ap.parse_args(argv)
    if args.write or args.check:
        stale = []
        for path, text in _targets().items():
            if args.write:
                path.write_text(text)
            elif not path.is_file() or path.read_text() != text:
                stale.append(str(path))
        if stale:
            print(f"out of date (run python -m slip_bringup.config_schema --write): {', '.join(stale)}",
                  file=sys.stderr)
            return 1
        return 0
    for key, spec in schema().items():
        print(f"{key} = {_flow(spec.default)}    # {spec.description}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
