"""Interchange with the outside: YAML configuration and CSV measurement files, MCAP bags, ROS
message conversions (the only place below nodes/ that knows message classes), the graph's topic
names, and process plumbing (quiet C-level output, a child that dies with its parent)."""
