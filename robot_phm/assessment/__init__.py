"""Accuracy of an arm derived from its error model: evaluation sets, deviations, statistics, the
root cause, the change test against a baseline and the drift trend."""
