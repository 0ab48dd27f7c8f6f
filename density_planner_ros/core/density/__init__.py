"""The state density of the closed loop (paper Sec. 2.2, 4): the learned flow map and
density network, its Liouville-labelled data, training, calibration against the true
loop, and the flow models (network or exact) the estimators push samples through."""
