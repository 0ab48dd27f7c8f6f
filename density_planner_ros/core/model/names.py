"""The names the command line offers as choices, without importing what they name.

Flow models, network architectures and estimators live in modules that import torch and
scipy (about 1.6 s); ``density-planner param get`` or ``topic echo`` should not pay for
them. Each registry checks at import that it matches its names here.
"""
from __future__ import annotations

#: flow models (core.density.flow.make_flow)
FLOWS = ("network", "paper-network", "exact")
#: network architectures (core.density.network)
ARCHITECTURES = ("time", "trajectory")
#: risk estimators (core.risk.ESTIMATORS), in the order the help lists them
ESTIMATOR_NAMES = ("barycentric", "barycentric_joint", "nearest", "monte_carlo", "importance", "reach")
DEFAULT_ESTIMATOR = "importance"


def checkpoint_file(system: str, arch: str = "trajectory") -> str:
    """Shipped checkpoint names: models/<system>.pt is the paper's (e0, d, u, t) network,
    models/<system>_trajectory.pt the all-steps network."""
    return f"{system}.pt" if arch == "time" else f"{system}_{arch}.pt"
