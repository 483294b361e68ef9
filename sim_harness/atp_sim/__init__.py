"""atp_sim: the PyBullet simulated arm as a Zenoh controller (execute, state, stop, reset, render),
teaching demonstrations on it, and pictures of plans and executions. See docs/sim.md."""
