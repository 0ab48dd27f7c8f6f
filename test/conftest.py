"""Shared fixtures. Every test process stays on localhost for DDS discovery."""
from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "42")

from density_planner_ros.core.model.config import load_system_config  # noqa: E402


@pytest.fixture(scope="session", params=["car", "hovercraft"])
def system_name(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def car_config():
    return load_system_config("car")


@pytest.fixture(scope="session")
def hover_config():
    return load_system_config("hovercraft")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
