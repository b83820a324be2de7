"""slip_consensus package."""
