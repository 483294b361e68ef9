"""atp core: Autoencoder Trajectory Primitives as a library (no networking).

Notation used throughout the math modules:
    B  batch size
    T  waypoints of a trajectory (50 in the paper)
    D  joints of the arm (7)
    Z  continuous latent dimensions (5)
    K  discrete latent categories (4)
    P  Cartesian position dimensions (3)
"""

__version__ = "0.1.0"
