import numpy as np
import pytest

from robot_phm.kinematics import load_robot


@pytest.fixture
def ur3():
    return load_robot("ur3")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
