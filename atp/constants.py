"""Named tolerances, limits and defaults, with their units. Tests import these rather than repeat numbers."""

import math

# --- the paper's experiment -------------------------------------------------------------------
NUM_WAYPOINTS = 50                     # T
PAPER_GOAL_M = (0.0, -0.7, 0.2)        # x_g, base frame, metres
# Workspace box of goals that both robots reach with a top-down grasp (DESIGN.md), metres.
WORKSPACE_BOX_M = ((-0.15, 0.15), (-0.75, -0.55), (0.05, 0.35))

# --- kinematics --------------------------------------------------------------------------------
FK_AGREEMENT_TOL_M = 1e-6              # our FK / Jacobian vs PyBullet
JOINT_LIMIT_MARGIN_RAD = 1e-3          # projection keeps this far inside the limits

# --- demonstrations ----------------------------------------------------------------------------
DEMO_LIMIT_SLACK_RAD = 1e-6            # a demo value this far past a limit is still accepted

# --- augmentation defaults ---------------------------------------------------------------------
DEFAULT_NUM_SAMPLES = 4000
# sqrt of the diagonal of Sigma_g, per joint (rad): wider on the reaching joints 1, 2 and 4 so the goals of
# the samples cover the workspace box around the demonstrations' goal (5-95% of y: -0.77..-0.55 m on lwr4).
DEFAULT_GOAL_STD_RAD = (0.15, 0.15, 0.1, 0.25, 0.1, 0.1, 0.1)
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
