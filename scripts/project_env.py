"""Enter the project environment from a plain shell (stdlib only: runs before the venv exists).

A user-facing script calls `enter_environment(__file__)` first: on a fresh clone, or when the
workspace is stale, it runs ./scripts/setup.sh, then re-executes the script once inside
scripts/env.sh (the venv's ROS 2 and this workspace's install/), with the same arguments.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARK = "SLIP_FLEET_ENV"


def enter_environment(script: str) -> None:
    if os.environ.get(MARK) == str(ROOT):
        return
    if subprocess.run([str(ROOT / "scripts" / "setup.sh")]).returncode != 0:
        sys.exit(1)
    os.environ[MARK] = str(ROOT)
    os.execvp("bash", ["bash", "-c", 'source "$0/scripts/env.sh" && exec python "$1" "${@:2}"',
                       str(ROOT), str(Path(script).resolve()), *sys.argv[1:]])
