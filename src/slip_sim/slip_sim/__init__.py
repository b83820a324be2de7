"""slip_sim package."""
