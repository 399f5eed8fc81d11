import numpy as np
import pytest

from smvs_cli.config import load_robot
from smvs_cli.core.robot import RobotModel


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel.from_config(load_robot())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20181)
