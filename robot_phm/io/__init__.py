"""Interchange: CSV measurement files (and, later, MCAP bags and message conversions)."""
