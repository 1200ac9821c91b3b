"""Grasp methods on a viewed cloud: the proposer interface, the S4G detector, Algorithm 1's selection,
the label oracle and the baselines."""
