"""bflightning: the torch twin of bfref, the planner network and the Lightning trainer."""
