"""A plain `colcon build` (no --symlink-install) gives a workspace that runs away from the checkout:
the fleet starts its nodes from the install prefix, finds its shipped configs, terrain and tables
through the share directories, and the analysis and the identification run on what it wrote."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATH_LISTS = ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH", "PATH",
              "LD_LIBRARY_PATH")


def _outside_checkout(entry: str) -> bool:
    """Keep what the checkout's own workspace does not provide (the messages come from its install:
    they are built by CMake, and this test is about the Python packages)."""
    path = Path(entry)
    if not path.is_absolute() or not path.is_relative_to(ROOT):
        return True
    return path.is_relative_to(ROOT / ".venv") or path.is_relative_to(ROOT / "install" / "slip_msgs")


def _environment(prefix: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "SLIP_ROOT"}
    for key in PATH_LISTS:
        kept = [e for e in env.get(key, "").split(os.pathsep) if e and _outside_checkout(e)]
        env[key] = os.pathsep.join(kept)
    site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
    packages = sorted(p for p in prefix.iterdir() if (p / "share" / "ament_index").is_dir())
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([*map(str, packages), env["AMENT_PREFIX_PATH"]])
    env["PYTHONPATH"] = os.pathsep.join([*(str(p / site) for p in packages), env["PYTHONPATH"]])
    env["PATH"] = os.pathsep.join([*(str(p / "bin") for p in packages), env["PATH"]])
    return env


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{' '.join(cmd)} -> {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def plain_install(tmp_path_factory) -> Path:
    colcon = shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon is not on PATH: enter the environment with `source scripts/env.sh`")
    base = tmp_path_factory.mktemp("plain")
    _run([colcon, "build", "--base-paths", str(ROOT / "src"), "--packages-skip", "slip_msgs",
          "--build-base", str(base / "build"), "--install-base", str(base / "install"),
          "--event-handlers", "console_direct-", "console_stderr-"], cwd=base, env=dict(os.environ), timeout=300)
    return base / "install"


def test_plain_install_copies_the_packages(plain_install):
    env = _environment(plain_install)
    out = _run([sys.executable, "-c", "import slip_bringup, slip_domain; print(slip_bringup.__file__); "
                "print(slip_domain.__file__)"], cwd=plain_install, env=env, timeout=60).stdout.split()
    for module in out:
        assert Path(module).is_relative_to(plain_install) and not Path(module).resolve().is_relative_to(ROOT), out


def test_a_fleet_runs_from_the_plain_install_outside_the_checkout(plain_install, tmp_path):
    env = _environment(plain_install)
    user = tmp_path / "user"
    user.mkdir()
    fleet = str(plain_install / "slip_bringup" / "lib" / "slip_bringup" / "fleet")
    # the shipped presets are found in the share directory
    listing = subprocess.run([fleet, "--config", "no_such_preset", "--robots", "1"], cwd=user, env=env,
                             capture_output=True, text=True, timeout=60)
    assert listing.returncode != 0 and "seed_paper" in listing.stderr and "smooth_field" in listing.stderr, \
        listing.stderr
    _run([fleet, "--robots", "1", "--laps", "0.03", "--seed", "3", "--quiet", "--config", "seed_paper"],
         cwd=user, env=env, timeout=300)
    run = user / "runs" / "irls"         # the default run directory: here, not in any checkout
    assert (run / "bag" / "metadata.yaml").is_file(), sorted(p.name for p in run.iterdir())
    summary = json.loads((run / "run.json").read_text())
    assert summary["completed"] is True and summary["exit_status"] == 0, summary
    assert (run / "tracking_errors.json").is_file()

    _run([str(plain_install / "slip_analysis" / "lib" / "slip_analysis" / "analyze"), str(run),
          "--no-regression", "--quiet"], cwd=user, env=env, timeout=300)
    analysis = json.loads((run / "analysis.json").read_text())
    assert analysis, "analysis.json is empty"
    assert (run / "report.md").is_file()


def test_the_identification_runs_from_the_plain_install(plain_install, tmp_path):
    env = _environment(plain_install)
    _run([str(plain_install / "slip_offline" / "lib" / "slip_offline" / "identify_exponential"),
          "--config", "fleet", "--mu", "0.1", "--segment-time", "2", "--average-last", "1"],
         cwd=tmp_path, env=env, timeout=300)
    table = (tmp_path / "exponential_constants_seed.yaml").read_text()
    assert "0.1" in table and "C1" in table
