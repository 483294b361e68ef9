"""Planning: a request to a timed trajectory, stage by stage (planner.py calls them in order): decode, project,
avoid obstacles (clearance, starts, sampling), time."""
