"""The defaults that several layers share, each defined here once.

The estimators' constructors, Algorithm 1, the executives, the nodes' parameters, the
offline evaluation, the bag evaluation and the command line all start from these; a test
(test/test_node_parameters.py) fails when one of them is written out again as a literal.
No imports: every floor may import this module.
"""
from __future__ import annotations

#: initial samples an estimator pushes through the flow per estimate
DEFAULT_SAMPLES = 1000
#: the fewest and the most samples an estimate may be asked for (the nodes' ``samples``
#: range, the command line's ``--samples`` check)
MIN_SAMPLES = 10
MAX_SAMPLES = 10_000_000
#: plan risk threshold gamma: a plan is safe when the upper bound of its Eq. 3 risk is at
#: most this
DEFAULT_THRESHOLD = 1e-4
