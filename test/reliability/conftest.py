"""Reliability fixtures: ``est``, a real RiskEstimatorNode in this process (one per test
module, on a domain of its own from the run's pool) whose callbacks the bad-input and
property tests call directly."""
from __future__ import annotations

from typing import Iterator

import pytest


@pytest.fixture(scope="module")
def est(ros_domains) -> Iterator:
    # imported here: bad_input_support imports rclpy, which the test modules skip without
    from bad_input_support import InProcessEstimator
    with ros_domains.lease() as domain:
        e = InProcessEstimator(domain)
        try:
            yield e
        finally:
            e.close()
