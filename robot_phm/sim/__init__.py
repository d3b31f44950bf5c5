"""Simulation: synthetic measurement sets from a chosen truth."""
