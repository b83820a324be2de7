#!/usr/bin/env python3
"""Run the slip fleet: world + 4 nodes per robot, each its own OS process, without ros2 launch.

A thin entry point: the program is slip_bringup.orchestrator (`fleet.py --help`). On a fresh clone it
runs ./scripts/setup.sh first and enters the project environment itself.
"""
from project_env import enter_environment  # stdlib only: scripts/ is this script's own directory

if __name__ == "__main__":
    enter_environment(__file__)
    from slip_bringup.orchestrator import main
    raise SystemExit(main())
