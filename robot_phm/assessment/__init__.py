"""Accuracy of an arm derived from its error model: evaluation sets, deviations, statistics."""
