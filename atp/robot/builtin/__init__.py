"""The built-in robots' URDFs (lwr4, written by lwr4_urdf.py)."""
