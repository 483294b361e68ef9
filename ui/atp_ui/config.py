"""Every range, rate, colour and tolerance of the page, named, with units."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_HOST = "127.0.0.1"              # loopback by default: pass --host 0.0.0.0 to serve other machines
DEFAULT_PORT = 8080

Z_SLIDER_RANGE = 3.0                    # each z channel slider spans [-3, 3] (the prior is N(0, 1))
Z_SLIDER_STEP = 0.05
SWEEP_VALUES = (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)    # one stream query of these values of one channel
# A channel whose KL (nats) at the end of training exceeds this carries information; the same threshold
# as atp.learn.evaluation.INFORMATIVE_KL_NATS (the page cannot import atp; tests check the two agree).
INFORMATIVE_KL_NATS = 0.5
# Old manifests carry no goal region: the paper's workspace box, base frame, metres (the same numbers as
# atp.constants' workspace box; tests check the two agree).
PAPER_WORKSPACE_BOX_M = ((-0.15, 0.15), (-0.75, -0.55), (0.05, 0.35))
GOAL_STEP_M = 0.005                     # the goal number fields' step
PLAYBACK_HZ = 30.0                      # arm animation updates per second while "play" is on
START_TOLERANCE_RAD = 0.05              # the simulator refuses a plan whose start is farther from the arm
PLAN_TIMEOUT_S = 5.0                    # one plan query; the page shows the error when it runs out
EXECUTE_TIMEOUT_MARGIN_S = 30.0

COLOR_PLAN = (30, 110, 255)
COLOR_SWEEP = (120, 170, 255)
COLOR_DEMO_BY_CODE = ((230, 120, 40), (40, 170, 90), (170, 70, 200), (200, 60, 60), (60, 160, 190))
COLOR_EXECUTED = (20, 200, 60)
COLOR_REGION = (150, 150, 150)
COLOR_OBSTACLE = (220, 60, 60)
COLOR_ARM_DEFAULT = (200, 200, 200)     # a visual without a colour of its own
# Drawn for a browser without a GPU too (software WebGL shades every pixel on the CPU): lines a constant
# width in screen pixels (one pass; world-unit lines draw a second, blended pass and shade each pixel with
# a ray-line test), the arm in viser's toon material (no image-based lighting), no environment map.
PATH_THICKNESS_PX = 3.0                 # the executed path
PATH_HALF_WIDTH_M = 0.003               # the plan's hand path: a band 6 mm wide (atp_ui.ribbon)
GHOST_HALF_WIDTH_M = 0.001              # demonstration and sweep ghosts: bands 2 mm wide
REGION_THICKNESS_PX = 1.0
ARM_MATERIAL = "toon3"
GRID_HALF_SIZE_M = 1.0                  # the floor grid: 2 m x 2 m around the base, a line every 0.1 m,
GRID_CELL_M = 0.1                       # darker every 0.5 m
GRID_SECTION_M = 0.5
GRID_THICKNESS_PX = 1.0
COLOR_GRID_CELL = (215, 215, 215)
COLOR_GRID_SECTION = (160, 160, 160)
DISPLAY_MAX_FACES = 2000                # a visual mesh above this is drawn from a decimated copy


@dataclass(frozen=True)
class UiConfig:
    """host/port: where the page is served; prefix: the atp key prefix; plan_timeout_s: one plan query."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    prefix: str = "atp"
    plan_timeout_s: float = PLAN_TIMEOUT_S
