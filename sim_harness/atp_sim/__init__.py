"""atp_sim: the PyBullet simulated arm (teaching demonstrations; later a Zenoh controller)."""
