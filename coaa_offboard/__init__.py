"""coaa-offboard: COAA* obstacle avoidance and navigation for PX4 multirotors."""

__version__ = "0.1.0"
