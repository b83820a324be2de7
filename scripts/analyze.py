#!/usr/bin/env python3
"""Figures and report of recorded fleet runs (the seed's Sec. V: Fig. 4-8, Table III, consensus).

A thin entry point: the program is slip_analysis.analyze (`analyze.py --help`). On a fresh clone it
runs ./scripts/setup.sh first and enters the project environment itself.
"""
from project_env import enter_environment  # stdlib only: scripts/ is this script's own directory

if __name__ == "__main__":
    enter_environment(__file__)
    from slip_analysis.analyze import main
    raise SystemExit(main())
