import numpy as np
import pytest

from atp.robot.kinematics import get_robot

PAPER_DEMOS = "model_store/demos/paper_grasps_lwr4.npz"


@pytest.fixture(scope="session")
def lwr4():
    return get_robot("lwr4")


@pytest.fixture(scope="session")
def iiwa():
    return get_robot("iiwa")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
