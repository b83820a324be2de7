"""slip_controller package."""
