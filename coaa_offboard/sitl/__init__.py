"""``coaa-sitl``: fly a mission on the user's PX4 SITL (SIH) build, judged by its ground truth."""
