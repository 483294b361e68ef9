"""The robot: URDF parsing, kinematics (numpy, compiled, torch), inverse kinematics, the arm as spheres,
the views its motions are drawn in, and the built-in arms."""
