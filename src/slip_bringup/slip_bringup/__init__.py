"""Bringup of the slip fleet: its configuration and schema, the orchestrator that starts one process
per node (and one part per host), the monitor and its per-lap table, and the in-process fleet."""
