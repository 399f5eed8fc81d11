"""Fixtures of the vision tests: the Sec 11 camera and target, pose sampling."""

from __future__ import annotations

import pytest

from smvs_cli.config import CameraConfig, TargetConfig, load_camera, load_target


@pytest.fixture(scope="session")
def cam() -> CameraConfig:
    return load_camera("webcam")


@pytest.fixture(scope="session")
def tgt() -> TargetConfig:
    return load_target("screen_square")
