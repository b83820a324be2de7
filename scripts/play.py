#!/usr/bin/env python3
"""Play a recorded bag back into a live ROS graph, like `ros2 bag play --clock`.

A thin entry point: the program is slip_recording.play (`play.py --help`). On a fresh clone it
runs ./scripts/setup.sh first and enters the project environment itself.
"""
from project_env import enter_environment  # stdlib only: scripts/ is this script's own directory

if __name__ == "__main__":
    enter_environment(__file__)
    from slip_recording.play import main
    raise SystemExit(main())
