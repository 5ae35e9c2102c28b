"""Shared fixtures."""

from __future__ import annotations

import pytest

from robot import model as robot_model


@pytest.fixture(scope="session")
def robot() -> robot_model.RobotModel:
    return robot_model.load()


@pytest.fixture(scope="session")
def planar() -> robot_model.RobotModel:
    return robot_model.planar_model()
