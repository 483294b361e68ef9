"""Named tolerances, limits and defaults, with their units. Tests import these rather than repeat numbers."""

import math

# --- the paper's experiment -------------------------------------------------------------------
# Only the paper's experiment (its demonstrations, benchmarks, the bundled model) uses these: a model's
# own task (home posture, goal region) comes from its demonstrations and lives in its manifest.
NUM_WAYPOINTS = 50                     # T, the paper's; `atp-train --waypoints` chooses a model's own
PAPER_GOAL_M = (0.0, -0.7, 0.2)        # x_g, base frame, metres
# Workspace box of goals that both robots reach with a top-down grasp (DESIGN.md), metres: the paper
# experiment's evaluation box, and the goal region of models stored before regions existed.
PAPER_WORKSPACE_BOX_M = ((-0.15, 0.15), (-0.75, -0.55), (0.05, 0.35))
LEGACY_WORKSPACE_MARGIN_M = 0.25       # such models plan this far outside the box

# --- a model's goal region (atp/learn/region.py) -------------------------------------------------------
GOAL_REGION_PERCENTILES = (2.5, 97.5)  # per axis, of the augmented training goals: the region's box
GOAL_REGION_MARGIN_M = 0.10            # a goal may lie this far from the nearest training goal
GOAL_REGION_POINTS = 512               # training goals kept in the manifest for that test

# --- kinematics --------------------------------------------------------------------------------
FK_AGREEMENT_TOL_M = 1e-6              # our FK / Jacobian vs PyBullet
JOINT_LIMIT_MARGIN_RAD = 1e-3          # projection keeps this far inside the limits

# --- demonstrations ----------------------------------------------------------------------------
DEMO_LIMIT_SLACK_RAD = 1e-6            # a demo value this far past a limit is still accepted
# Demonstrations share a start (the model's home) when every joint of every first waypoint is this
# close to their mean; otherwise `atp-train --home` must say where plans start.
DEMO_START_TOLERANCE_RAD = 0.02
MIN_DEMO_WAYPOINTS = 2
MAX_WAYPOINTS = 1000                   # upper bound of a model's T

# --- augmentation defaults ---------------------------------------------------------------------
DEFAULT_NUM_SAMPLES = 4000
# sqrt of the diagonal of Sigma_g, per joint (rad), for 7-joint arms: wider on the reaching joints 1, 2 and 4
# so the goals of the samples cover the workspace box around the demonstrations' goal (5-95% of y:
# -0.77..-0.55 m on lwr4). Arms with another number of joints get GENERIC_GOAL_STD_RAD on every joint.
DEFAULT_GOAL_STD_RAD = (0.15, 0.15, 0.1, 0.25, 0.1, 0.1, 0.1)
GENERIC_GOAL_STD_RAD = 0.15
DEFAULT_STOMP_VARIANCE_RAD2 = 0.01     # `a`: variance of the smooth noise, covariance scaled to max 1

# --- joint VAE (paper / joint-vae settings) ----------------------------------------------------
LATENT_CONTINUOUS = 5                  # Z
LATENT_DISCRETE = 4                    # K
ENCODER_HIDDEN = (300, 200)
DECODER_HIDDEN = (200, 300)
GUMBEL_TEMPERATURE = 0.67
PAPER_EPOCHS = 250
PAPER_BATCH = 100
CAPACITY_DISCRETE_MAX_NATS = math.log(LATENT_DISCRETE)

# --- projection --------------------------------------------------------------------------------
GOAL_TOLERANCE_M = 1e-4                # 0.1 mm
VIA_POINT_TOLERANCE_M = 1e-3
VIA_JOINT_TOLERANCE_RAD = 1e-3
