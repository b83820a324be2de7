#!/usr/bin/env python3
"""Run the seed's comparison: the same fleet under the three slip strategies, then the analysis.

A thin entry point: the program is slip_analysis.compare (`compare.py --help`). On a fresh clone it
runs ./scripts/setup.sh first and enters the project environment itself.
"""
from project_env import enter_environment  # stdlib only: scripts/ is this script's own directory

if __name__ == "__main__":
    enter_environment(__file__)
    from slip_analysis.compare import main
    raise SystemExit(main())
