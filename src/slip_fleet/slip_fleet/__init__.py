"""Bringup of the slip fleet: configuration and plan, orchestrator, in-process fleet, monitor,
recorder, bag reading and run analysis."""
